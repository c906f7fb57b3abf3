//! Folding an eval-mode BatchNorm into the convolution before it.

use std::prelude::v1::*;

/// For conv weights \[cout\]\[k\] (no bias) followed by BatchNorm(gamma, beta, running mean and
/// var, eps): the weights and bias of the single conv computing the same function.
pub fn fold_batchnorm(
    w: &[f32],
    cout: usize,
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    var: &[f32],
    eps: f32,
) -> (Vec<f32>, Vec<f32>) {
    let k = w.len() / cout;
    let mut wf = Vec::with_capacity(w.len());
    let mut bf = Vec::with_capacity(cout);
    for c in 0..cout {
        let g = gamma[c] as f64 / libm::sqrt(var[c] as f64 + eps as f64);
        wf.extend(w[c * k..(c + 1) * k].iter().map(|&v| (v as f64 * g) as f32));
        bf.push((beta[c] as f64 - mean[c] as f64 * g) as f32);
    }
    (wf, bf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folded_conv_equals_conv_then_batchnorm() {
        // One output channel, k = 3: x . w then BN, against x . w' + b'.
        let (w, x) = ([0.5f32, -1.0, 2.0], [1.0f32, 2.0, -0.5]);
        let (g, b, m, v, eps) = (1.5f32, 0.25f32, 0.3f32, 4.0f32, 1e-5f32);
        let (wf, bf) = fold_batchnorm(&w, 1, &[g], &[b], &[m], &[v], eps);
        let conv: f32 = w.iter().zip(&x).map(|(a, b)| a * b).sum();
        let bn = (conv - m) / (v + eps).sqrt() * g + b;
        let folded: f32 = wf.iter().zip(&x).map(|(a, b)| a * b).sum::<f32>() + bf[0];
        assert!((bn - folded).abs() < 1e-6, "{bn} vs {folded}");
    }
}
