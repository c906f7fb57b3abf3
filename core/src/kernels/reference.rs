//! Naive reference implementations: the specification of every op, written as plain loops with
//! f64 accumulation. Slow on purpose and obvious on purpose; the fast kernels are tested against
//! these. All tensors are row-major; 4-d ones are NCHW. Backward functions *accumulate* into the
//! gradient buffers (`+=`), like the fast ones.

use super::ConvShape;

/// C[m,n] (+)= A[m,k] * B[k,n] with explicit row and column strides for A and B; C is row-major
/// with row stride `rsc`. If `accumulate` is false C is overwritten.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    c: &mut [f32],
    rsc: usize,
    accumulate: bool,
) {
    for i in 0..m {
        for j in 0..n {
            let mut acc = 0.0f64;
            for p in 0..k {
                acc += a[i * rsa + p * csa] as f64 * b[p * rsb + j * csb] as f64;
            }
            let dst = &mut c[i * rsc + j];
            *dst = if accumulate {
                (*dst as f64 + acc) as f32
            } else {
                acc as f32
            };
        }
    }
}

/// The input pixel (iy, ix) read by output pixel (oy, ox) at kernel tap (ky, kx), or None in the
/// zero padding.
#[inline]
fn tap(s: &ConvShape, oy: usize, ox: usize, ky: usize, kx: usize) -> Option<(usize, usize)> {
    let iy = (oy * s.stride + ky) as isize - s.pad as isize;
    let ix = (ox * s.stride + kx) as isize - s.pad as isize;
    if iy < 0 || ix < 0 || iy >= s.h as isize || ix >= s.w as isize {
        None
    } else {
        Some((iy as usize, ix as usize))
    }
}

/// y[n,m,oy,ox] = b[m] + sum_{c,ky,kx} w[m,c,ky,kx] * x[n,c,oy*s+ky-p, ox*s+kx-p] (zero outside).
pub fn conv2d_forward(s: &ConvShape, x: &[f32], w: &[f32], b: Option<&[f32]>, y: &mut [f32]) {
    for n in 0..s.n {
        for m in 0..s.m {
            for oy in 0..s.oh {
                for ox in 0..s.ow {
                    let mut acc = b.map_or(0.0, |b| b[m] as f64);
                    for c in 0..s.c {
                        for ky in 0..s.kh {
                            for kx in 0..s.kw {
                                if let Some((iy, ix)) = tap(s, oy, ox, ky, kx) {
                                    let xv = x[((n * s.c + c) * s.h + iy) * s.w + ix];
                                    let wv = w[((m * s.c + c) * s.kh + ky) * s.kw + kx];
                                    acc += xv as f64 * wv as f64;
                                }
                            }
                        }
                    }
                    y[((n * s.m + m) * s.oh + oy) * s.ow + ox] = acc as f32;
                }
            }
        }
    }
}

/// Gradients of `conv2d_forward`: dx += dL/dx, dw += dL/dw, db += dL/db.
pub fn conv2d_backward(
    s: &ConvShape,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    mut dx: Option<&mut [f32]>,
    dw: &mut [f32],
    db: Option<&mut [f32]>,
) {
    if let Some(db) = db {
        for m in 0..s.m {
            let mut acc = 0.0f64;
            for n in 0..s.n {
                for p in 0..s.pixels() {
                    acc += dy[(n * s.m + m) * s.pixels() + p] as f64;
                }
            }
            db[m] += acc as f32;
        }
    }
    for m in 0..s.m {
        for c in 0..s.c {
            for ky in 0..s.kh {
                for kx in 0..s.kw {
                    let mut acc = 0.0f64;
                    for n in 0..s.n {
                        for oy in 0..s.oh {
                            for ox in 0..s.ow {
                                if let Some((iy, ix)) = tap(s, oy, ox, ky, kx) {
                                    let g = dy[((n * s.m + m) * s.oh + oy) * s.ow + ox];
                                    let xv = x[((n * s.c + c) * s.h + iy) * s.w + ix];
                                    acc += g as f64 * xv as f64;
                                }
                            }
                        }
                    }
                    dw[((m * s.c + c) * s.kh + ky) * s.kw + kx] += acc as f32;
                }
            }
        }
    }
    if let Some(dx) = dx.as_deref_mut() {
        for n in 0..s.n {
            for c in 0..s.c {
                for iy in 0..s.h {
                    for ix in 0..s.w {
                        // Gather form: every (m, ky, kx, oy, ox) whose tap lands on (iy, ix).
                        let mut acc = 0.0f64;
                        for m in 0..s.m {
                            for ky in 0..s.kh {
                                for kx in 0..s.kw {
                                    let ty = iy + s.pad;
                                    let tx = ix + s.pad;
                                    if ty < ky || tx < kx {
                                        continue;
                                    }
                                    let (ry, rx) = (ty - ky, tx - kx);
                                    if ry % s.stride != 0 || rx % s.stride != 0 {
                                        continue;
                                    }
                                    let (oy, ox) = (ry / s.stride, rx / s.stride);
                                    if oy >= s.oh || ox >= s.ow {
                                        continue;
                                    }
                                    let g = dy[((n * s.m + m) * s.oh + oy) * s.ow + ox];
                                    let wv = w[((m * s.c + c) * s.kh + ky) * s.kw + kx];
                                    acc += g as f64 * wv as f64;
                                }
                            }
                        }
                        dx[((n * s.c + c) * s.h + iy) * s.w + ix] += acc as f32;
                    }
                }
            }
        }
    }
}

/// Batch statistics per channel over (N, H, W): mean and *biased* variance (divide by N*H*W).
pub fn batch_stats(n: usize, c: usize, hw: usize, x: &[f32], mean: &mut [f32], var: &mut [f32]) {
    let count = (n * hw) as f64;
    for ch in 0..c {
        let mut sum = 0.0f64;
        for s in 0..n {
            for p in 0..hw {
                sum += x[(s * c + ch) * hw + p] as f64;
            }
        }
        let mu = sum / count;
        let mut sq = 0.0f64;
        for s in 0..n {
            for p in 0..hw {
                let d = x[(s * c + ch) * hw + p] as f64 - mu;
                sq += d * d;
            }
        }
        mean[ch] = mu as f32;
        var[ch] = (sq / count) as f32;
    }
}

/// y = gamma * (x - mean) / sqrt(var + eps) + beta, per channel, with the given statistics (the
/// batch's in training mode, the running ones in eval mode).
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
    for s in 0..n {
        for ch in 0..c {
            let inv = 1.0 / libm::sqrt(var[ch] as f64 + eps as f64);
            for p in 0..hw {
                let i = (s * c + ch) * hw + p;
                y[i] = ((x[i] as f64 - mean[ch] as f64) * inv * gamma[ch] as f64 + beta[ch] as f64)
                    as f32;
            }
        }
    }
}

/// Backward of training-mode batch norm (statistics depend on x):
/// dbeta = sum dy, dgamma = sum dy * xhat,
/// dx = gamma * inv_std / count * (count * dy - dbeta - xhat * dgamma).
#[allow(clippy::too_many_arguments)]
pub fn batchnorm_train_backward(
    n: usize,
    c: usize,
    hw: usize,
    x: &[f32],
    mean: &[f32],
    var: &[f32],
    gamma: &[f32],
    eps: f32,
    dy: &[f32],
    dx: &mut [f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) {
    let count = (n * hw) as f64;
    for ch in 0..c {
        let inv = 1.0 / libm::sqrt(var[ch] as f64 + eps as f64);
        let (mut sdy, mut sdyx) = (0.0f64, 0.0f64);
        for s in 0..n {
            for p in 0..hw {
                let i = (s * c + ch) * hw + p;
                let xhat = (x[i] as f64 - mean[ch] as f64) * inv;
                sdy += dy[i] as f64;
                sdyx += dy[i] as f64 * xhat;
            }
        }
        dbeta[ch] += sdy as f32;
        dgamma[ch] += sdyx as f32;
        let g = gamma[ch] as f64;
        for s in 0..n {
            for p in 0..hw {
                let i = (s * c + ch) * hw + p;
                let xhat = (x[i] as f64 - mean[ch] as f64) * inv;
                dx[i] += (g * inv / count * (count * dy[i] as f64 - sdy - xhat * sdyx)) as f32;
            }
        }
    }
}

/// Backward of eval-mode batch norm (statistics are constants): dx = dy * gamma / sqrt(var+eps).
#[allow(clippy::too_many_arguments)]
pub fn batchnorm_eval_backward(
    n: usize,
    c: usize,
    hw: usize,
    x: &[f32],
    mean: &[f32],
    var: &[f32],
    gamma: &[f32],
    eps: f32,
    dy: &[f32],
    dx: &mut [f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) {
    for ch in 0..c {
        let inv = 1.0 / libm::sqrt(var[ch] as f64 + eps as f64);
        let (mut sdy, mut sdyx) = (0.0f64, 0.0f64);
        for s in 0..n {
            for p in 0..hw {
                let i = (s * c + ch) * hw + p;
                sdy += dy[i] as f64;
                sdyx += dy[i] as f64 * (x[i] as f64 - mean[ch] as f64) * inv;
                dx[i] += (dy[i] as f64 * gamma[ch] as f64 * inv) as f32;
            }
        }
        dbeta[ch] += sdy as f32;
        dgamma[ch] += sdyx as f32;
    }
}

/// y = max(x, 0).
pub fn relu_forward(x: &[f32], y: &mut [f32]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = if v > 0.0 { v } else { 0.0 };
    }
}

/// dx += dy where the forward output was positive (the subgradient at 0 is 0).
pub fn relu_backward(y: &[f32], dy: &[f32], dx: &mut [f32]) {
    for i in 0..y.len() {
        if y[i] > 0.0 {
            dx[i] += dy[i];
        }
    }
}

/// 2x2 max pool, stride 2, over `planes` (= N*C) planes of h x w; output (h/2) x (w/2) (floor:
/// a last odd row or column is dropped). `argmax[o]` is the window position 2*dy + dx of the
/// chosen element; ties go to the first in row-major window order.
pub fn maxpool2_forward(planes: usize, h: usize, w: usize, x: &[f32], y: &mut [f32], argmax: &mut [u8]) {
    let (oh, ow) = (h / 2, w / 2);
    for pl in 0..planes {
        for oy in 0..oh {
            for ox in 0..ow {
                let mut best = x[(pl * h + 2 * oy) * w + 2 * ox];
                let mut best_pos = 0u8;
                for pos in 1..4u8 {
                    let (dy, dx) = ((pos / 2) as usize, (pos % 2) as usize);
                    let v = x[(pl * h + 2 * oy + dy) * w + 2 * ox + dx];
                    if v > best {
                        best = v;
                        best_pos = pos;
                    }
                }
                let o = (pl * oh + oy) * ow + ox;
                y[o] = best;
                argmax[o] = best_pos;
            }
        }
    }
}

/// dx[chosen input of window o] += dy[o].
pub fn maxpool2_backward(planes: usize, h: usize, w: usize, argmax: &[u8], dy: &[f32], dx: &mut [f32]) {
    let (oh, ow) = (h / 2, w / 2);
    for pl in 0..planes {
        for oy in 0..oh {
            for ox in 0..ow {
                let o = (pl * oh + oy) * ow + ox;
                let (dy_, dx_) = ((argmax[o] / 2) as usize, (argmax[o] % 2) as usize);
                dx[(pl * h + 2 * oy + dy_) * w + 2 * ox + dx_] += dy[o];
            }
        }
    }
}

/// y[n,o] = b[o] + sum_i x[n,i] * w[o,i]  (w is [out, in], as in PyTorch).
pub fn linear_forward(n: usize, i_dim: usize, o_dim: usize, x: &[f32], w: &[f32], b: Option<&[f32]>, y: &mut [f32]) {
    for s in 0..n {
        for o in 0..o_dim {
            let mut acc = b.map_or(0.0, |b| b[o] as f64);
            for i in 0..i_dim {
                acc += x[s * i_dim + i] as f64 * w[o * i_dim + i] as f64;
            }
            y[s * o_dim + o] = acc as f32;
        }
    }
}

/// dx += dy w, dw += dy^T x, db += sum_n dy.
#[allow(clippy::too_many_arguments)]
pub fn linear_backward(
    n: usize,
    i_dim: usize,
    o_dim: usize,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    dx: Option<&mut [f32]>,
    dw: &mut [f32],
    db: Option<&mut [f32]>,
) {
    if let Some(dx) = dx {
        for s in 0..n {
            for i in 0..i_dim {
                let mut acc = 0.0f64;
                for o in 0..o_dim {
                    acc += dy[s * o_dim + o] as f64 * w[o * i_dim + i] as f64;
                }
                dx[s * i_dim + i] += acc as f32;
            }
        }
    }
    for o in 0..o_dim {
        for i in 0..i_dim {
            let mut acc = 0.0f64;
            for s in 0..n {
                acc += dy[s * o_dim + o] as f64 * x[s * i_dim + i] as f64;
            }
            dw[o * i_dim + i] += acc as f32;
        }
    }
    if let Some(db) = db {
        for o in 0..o_dim {
            let mut acc = 0.0f64;
            for s in 0..n {
                acc += dy[s * o_dim + o] as f64;
            }
            db[o] += acc as f32;
        }
    }
}

/// Inverted dropout with a precomputed mask: `mask[i]` is 0 (dropped) or 1/(1-p) (kept);
/// y = x * mask. Backward is dx += dy * mask.
pub fn dropout_apply(x: &[f32], mask: &[f32], y: &mut [f32]) {
    for i in 0..x.len() {
        y[i] = x[i] * mask[i];
    }
}

/// Mean squared error over all elements: L = (1/len) * sum (p - t)^2.
pub fn mse_loss(pred: &[f32], target: &[f32]) -> f64 {
    let mut acc = 0.0f64;
    for i in 0..pred.len() {
        let d = pred[i] as f64 - target[i] as f64;
        acc += d * d;
    }
    acc / pred.len() as f64
}

/// dL/dp of `mse_loss`, scaled by the upstream gradient `g`: dp += g * 2 (p - t) / len.
pub fn mse_loss_backward(pred: &[f32], target: &[f32], g: f32, dp: &mut [f32]) {
    let scale = 2.0 * g as f64 / pred.len() as f64;
    for i in 0..pred.len() {
        dp[i] += (scale * (pred[i] as f64 - target[i] as f64)) as f32;
    }
}

/// Softmax cross-entropy over `rows` independent groups of `classes` logits each (a row of the
/// classification head is one corner coordinate): L = (1/rows) * sum_r -log softmax(z_r)[label_r].
/// Writes the softmax probabilities to `probs`.
pub fn softmax_ce(rows: usize, classes: usize, logits: &[f32], labels: &[u32], probs: &mut [f32]) -> f64 {
    let mut total = 0.0f64;
    for r in 0..rows {
        let z = &logits[r * classes..(r + 1) * classes];
        let mx = z.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)) as f64;
        let sum: f64 = z.iter().map(|&v| libm::exp(v as f64 - mx)).sum();
        for k in 0..classes {
            probs[r * classes + k] = (libm::exp(z[k] as f64 - mx) / sum) as f32;
        }
        total += -(z[labels[r] as usize] as f64 - mx - libm::log(sum));
    }
    total / rows as f64
}

/// dz += g * (softmax(z) - onehot(label)) / rows.
pub fn softmax_ce_backward(rows: usize, classes: usize, probs: &[f32], labels: &[u32], g: f32, dz: &mut [f32]) {
    let scale = g as f64 / rows as f64;
    for r in 0..rows {
        for k in 0..classes {
            let onehot = if labels[r] as usize == k { 1.0 } else { 0.0 };
            dz[r * classes + k] += (scale * (probs[r * classes + k] as f64 - onehot)) as f32;
        }
    }
}
