//! Fast batch normalisation over NCHW tensors, parallel over channels (reductions) and over
//! planes (element-wise parts). Same contract as the `reference::batchnorm_*` functions.
//! Reductions use 8 f64 lanes in a fixed order, so they are both accurate and deterministic.

use super::{pointwise, ElemGrad};
use crate::kernels::par;
use std::prelude::v1::*;

/// (sum x, sum x^2) in f64 with 8 independent lanes.
fn sum_sumsq(v: &[f32]) -> (f64, f64) {
    let (mut s, mut q) = ([0.0f64; 8], [0.0f64; 8]);
    let mut it = v.chunks_exact(8);
    for c in &mut it {
        for i in 0..8 {
            let x = c[i] as f64;
            s[i] += x;
            q[i] += x * x;
        }
    }
    let (mut ts, mut tq) = (0.0, 0.0);
    for &x in it.remainder() {
        ts += x as f64;
        tq += x as f64 * x as f64;
    }
    (ts + s.iter().sum::<f64>(), tq + q.iter().sum::<f64>())
}

/// (sum dy, sum dy * x) in f64 with 8 independent lanes.
fn sum_dot(dy: &[f32], x: &[f32]) -> (f64, f64) {
    let (mut s, mut d) = ([0.0f64; 8], [0.0f64; 8]);
    let mut ig = dy.chunks_exact(8);
    let mut ix = x.chunks_exact(8);
    for (g, v) in (&mut ig).zip(&mut ix) {
        for i in 0..8 {
            s[i] += g[i] as f64;
            d[i] += g[i] as f64 * v[i] as f64;
        }
    }
    let (mut ts, mut td) = (0.0, 0.0);
    for (&g, &v) in ig.remainder().iter().zip(ix.remainder()) {
        ts += g as f64;
        td += g as f64 * v as f64;
    }
    (ts + s.iter().sum::<f64>(), td + d.iter().sum::<f64>())
}

/// Per-channel mean and biased variance over (N, H, W).
pub fn batch_stats(n: usize, c: usize, hw: usize, x: &[f32], mean: &mut [f32], var: &mut [f32]) {
    let count = (n * hw) as f64;
    let stats = par::map_range(c, |ch| {
        let (mut s, mut q) = (0.0f64, 0.0f64);
        for smp in 0..n {
            let (a, b) = sum_sumsq(&x[(smp * c + ch) * hw..][..hw]);
            s += a;
            q += b;
        }
        let mu = s / count;
        (mu, (q / count - mu * mu).max(0.0))
    });
    for (ch, (mu, v)) in stats.into_iter().enumerate() {
        mean[ch] = mu as f32;
        var[ch] = v as f32;
    }
}

/// y = x * scale\[c\] + shift\[c\] with scale = gamma / sqrt(var + eps), shift = beta - mean * scale.
#[allow(clippy::too_many_arguments)]
pub fn batchnorm_apply(
    n: usize,
    c: usize,
    hw: usize,
    x: &[f32],
    mean: &[f32],
    var: &[f32],
    gamma: &[f32],
    beta: &[f32],
    eps: f32,
    y: &mut [f32],
) {
    let _ = n;
    let (scale, shift) = affine(c, mean, var, gamma, beta, eps);
    par::for_each_chunk_mut(y, hw, |plane, yp| {
        let ch = plane % c;
        let (a, b) = (scale[ch], shift[ch]);
        for (o, &v) in yp.iter_mut().zip(&x[plane * hw..(plane + 1) * hw]) {
            *o = v * a + b;
        }
    });
}

fn affine(c: usize, mean: &[f32], var: &[f32], gamma: &[f32], beta: &[f32], eps: f32) -> (Vec<f32>, Vec<f32>) {
    let mut scale = vec![0.0f32; c];
    let mut shift = vec![0.0f32; c];
    for ch in 0..c {
        let inv = 1.0 / libm::sqrt(var[ch] as f64 + eps as f64);
        let a = gamma[ch] as f64 * inv;
        scale[ch] = a as f32;
        shift[ch] = (beta[ch] as f64 - mean[ch] as f64 * a) as f32;
    }
    (scale, shift)
}

/// Backward of batch norm: dx = k1 dy + k2 x + k3 per channel (see `backward_coefficients`),
/// stored as `grad`'s mode says (accumulated, overwritten or over dy in place); dgamma += sum dy
/// xhat, dbeta += sum dy. `training`: the statistics were the batch's and depend on x
/// (`reference::batchnorm_train_backward`); otherwise they are constants
/// (`reference::batchnorm_eval_backward`).
#[allow(clippy::too_many_arguments)]
pub fn batchnorm_backward(
    training: bool,
    n: usize,
    c: usize,
    hw: usize,
    x: &[f32],
    mean: &[f32],
    var: &[f32],
    gamma: &[f32],
    eps: f32,
    grad: ElemGrad<'_, [f32]>,
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) {
    let dy: &[f32] = match &grad {
        ElemGrad::Apart { dy, .. } => dy,
        ElemGrad::InPlace(g) => g,
    };
    let coef = backward_coefficients(training, n, c, hw, x, mean, var, gamma, eps, dy, dgamma, dbeta);
    pointwise::map_with(grad, x, hw, |plane, g, v| {
        let (k1, k2, k3) = coef[plane % c];
        k1 * g + k2 * v + k3
    });
}

/// Per channel (k1, k2, k3) with dx = k1 dy + k2 x + k3, accumulating dgamma and dbeta.
/// Training mode: k1 = gamma inv, k2 = -k1 inv sdyx / count, k3 = -k1 sdy / count - k2 mean,
/// where sdy = sum dy and sdyx = sum dy xhat = inv (sum dy x - mean sdy). Eval mode: k2 = k3 = 0.
#[allow(clippy::too_many_arguments)]
fn backward_coefficients(
    training: bool,
    n: usize,
    c: usize,
    hw: usize,
    x: &[f32],
    mean: &[f32],
    var: &[f32],
    gamma: &[f32],
    eps: f32,
    dy: &[f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) -> Vec<(f32, f32, f32)> {
    let count = (n * hw) as f64;
    let sums = par::map_range(c, |ch| {
        let (mut sdy, mut sdydx) = (0.0f64, 0.0f64);
        for smp in 0..n {
            let o = (smp * c + ch) * hw;
            let (a, b) = sum_dot(&dy[o..o + hw], &x[o..o + hw]);
            sdy += a;
            sdydx += b;
        }
        let inv = 1.0 / libm::sqrt(var[ch] as f64 + eps as f64);
        (sdy, inv * (sdydx - mean[ch] as f64 * sdy), inv)
    });
    let mut coef = vec![(0.0f32, 0.0f32, 0.0f32); c];
    for (ch, &(sdy, sdyx, inv)) in sums.iter().enumerate() {
        dbeta[ch] += sdy as f32;
        dgamma[ch] += sdyx as f32;
        let k1 = gamma[ch] as f64 * inv;
        if training {
            let k2 = -k1 * inv * sdyx / count;
            let k3 = -k1 * sdy / count - k2 * mean[ch] as f64;
            coef[ch] = (k1 as f32, k2 as f32, k3 as f32);
        } else {
            coef[ch] = (k1 as f32, 0.0, 0.0);
        }
    }
    coef
}
