//! Naive reference implementations: the specification of every op, written as plain loops with
//! f64 accumulation. Slow on purpose and obvious on purpose; the fast kernels are tested against
//! these. All tensors are row-major; 4-d ones are NCHW. Backward functions *accumulate* into the
//! gradient buffers (`+=`), like the fast ones.

use super::nchw::ConvShape;
use std::prelude::v1::*;

/// The element types the references run on: f32 (to check the fast kernels) and f64 (for finite
/// differences in the gradient tests). All arithmetic happens in f64 either way.
pub trait Real: Copy + PartialOrd + Send + Sync + 'static {
    /// The value as f64.
    fn to_f64(self) -> f64;
    /// The f64 value rounded to this type.
    fn from_f64(v: f64) -> Self;
}

impl Real for f32 {
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline]
    fn from_f64(v: f64) -> f32 {
        v as f32
    }
}

impl Real for f64 {
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline]
    fn from_f64(v: f64) -> f64 {
        v
    }
}

/// C\[m,n\] (+)= A\[m,k\] * B\[k,n\] with explicit row and column strides for A and B; C is row-major
/// with row stride `rsc`. If `accumulate` is false C is overwritten.
#[allow(clippy::too_many_arguments)]
pub fn gemm<T: Real>(
    m: usize,
    n: usize,
    k: usize,
    a: &[T],
    rsa: usize,
    csa: usize,
    b: &[T],
    rsb: usize,
    csb: usize,
    c: &mut [T],
    rsc: usize,
    accumulate: bool,
) {
    for i in 0..m {
        for j in 0..n {
            let mut acc = 0.0f64;
            for p in 0..k {
                acc += a[i * rsa + p * csa].to_f64() * b[p * rsb + j * csb].to_f64();
            }
            let dst = &mut c[i * rsc + j];
            *dst = if accumulate { T::from_f64(dst.to_f64() + acc) } else { T::from_f64(acc) };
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

/// db\[m\] += the sum of dy over the batch and the output pixels of channel m.
fn bias_backward<T: Real>(s: &ConvShape, dy: &[T], db: &mut [T]) {
    for m in 0..s.m {
        let mut acc = 0.0f64;
        for n in 0..s.n {
            for p in 0..s.pixels() {
                acc += dy[(n * s.m + m) * s.pixels() + p].to_f64();
            }
        }
        db[m] = T::from_f64(db[m].to_f64() + acc);
    }
}

/// y\[n,m,oy,ox\] = b\[m\] + sum_{c,ky,kx} w\[m,c,ky,kx\] * x[n,c,oy*s+ky-p, ox*s+kx-p] (zero outside).
pub fn conv2d_forward<T: Real>(s: &ConvShape, x: &[T], w: &[T], b: Option<&[T]>, y: &mut [T]) {
    for n in 0..s.n {
        for m in 0..s.m {
            for oy in 0..s.oh {
                for ox in 0..s.ow {
                    let mut acc = b.map_or(0.0, |b| b[m].to_f64());
                    for c in 0..s.c {
                        for ky in 0..s.kh {
                            for kx in 0..s.kw {
                                if let Some((iy, ix)) = tap(s, oy, ox, ky, kx) {
                                    let xv = x[((n * s.c + c) * s.h + iy) * s.w + ix];
                                    let wv = w[((m * s.c + c) * s.kh + ky) * s.kw + kx];
                                    acc += xv.to_f64() * wv.to_f64();
                                }
                            }
                        }
                    }
                    y[((n * s.m + m) * s.oh + oy) * s.ow + ox] = T::from_f64(acc);
                }
            }
        }
    }
}

/// Gradients of `conv2d_forward`: dx += dL/dx, dw += dL/dw, db += dL/db.
pub fn conv2d_backward<T: Real>(
    s: &ConvShape,
    x: &[T],
    w: &[T],
    dy: &[T],
    dx: Option<&mut [T]>,
    dw: &mut [T],
    db: Option<&mut [T]>,
) {
    if let Some(db) = db {
        bias_backward(s, dy, db);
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
                                    acc += g.to_f64() * xv.to_f64();
                                }
                            }
                        }
                    }
                    dw[((m * s.c + c) * s.kh + ky) * s.kw + kx] =
                        T::from_f64(dw[((m * s.c + c) * s.kh + ky) * s.kw + kx].to_f64() + acc);
                }
            }
        }
    }
    if let Some(dx) = dx {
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
                                    acc += g.to_f64() * wv.to_f64();
                                }
                            }
                        }
                        dx[((n * s.c + c) * s.h + iy) * s.w + ix] =
                            T::from_f64(dx[((n * s.c + c) * s.h + iy) * s.w + ix].to_f64() + acc);
                    }
                }
            }
        }
    }
}

/// Depthwise convolution (one filter per channel, `s.m == s.c`): y\[n,c,oy,ox\] = b\[c\] +
/// sum_{ky,kx} w\[c,ky,kx\] * x\[n,c,oy*s+ky-p, ox*s+kx-p\] (zero outside); w is \[C, 1, KH, KW\].
pub fn depthwise_forward<T: Real>(s: &ConvShape, x: &[T], w: &[T], b: Option<&[T]>, y: &mut [T]) {
    assert_eq!(s.m, s.c, "depthwise: one output channel per input channel");
    for n in 0..s.n {
        for c in 0..s.c {
            for oy in 0..s.oh {
                for ox in 0..s.ow {
                    let mut acc = b.map_or(0.0, |b| b[c].to_f64());
                    for ky in 0..s.kh {
                        for kx in 0..s.kw {
                            if let Some((iy, ix)) = tap(s, oy, ox, ky, kx) {
                                acc += x[((n * s.c + c) * s.h + iy) * s.w + ix].to_f64()
                                    * w[(c * s.kh + ky) * s.kw + kx].to_f64();
                            }
                        }
                    }
                    y[((n * s.c + c) * s.oh + oy) * s.ow + ox] = T::from_f64(acc);
                }
            }
        }
    }
}

/// Gradients of `depthwise_forward`: dx += dL/dx, dw += dL/dw, db += dL/db.
pub fn depthwise_backward<T: Real>(
    s: &ConvShape,
    x: &[T],
    w: &[T],
    dy: &[T],
    dx: Option<&mut [T]>,
    dw: &mut [T],
    db: Option<&mut [T]>,
) {
    assert_eq!(s.m, s.c, "depthwise: one output channel per input channel");
    if let Some(db) = db {
        bias_backward(s, dy, db);
    }
    for c in 0..s.c {
        for ky in 0..s.kh {
            for kx in 0..s.kw {
                let mut acc = 0.0f64;
                for n in 0..s.n {
                    for oy in 0..s.oh {
                        for ox in 0..s.ow {
                            if let Some((iy, ix)) = tap(s, oy, ox, ky, kx) {
                                acc += dy[((n * s.c + c) * s.oh + oy) * s.ow + ox].to_f64()
                                    * x[((n * s.c + c) * s.h + iy) * s.w + ix].to_f64();
                            }
                        }
                    }
                }
                let k = (c * s.kh + ky) * s.kw + kx;
                dw[k] = T::from_f64(dw[k].to_f64() + acc);
            }
        }
    }
    if let Some(dx) = dx {
        // Scatter form: each output's gradient goes to the inputs it read.
        let mut acc = vec![0.0f64; dx.len()];
        for n in 0..s.n {
            for c in 0..s.c {
                for oy in 0..s.oh {
                    for ox in 0..s.ow {
                        let g = dy[((n * s.c + c) * s.oh + oy) * s.ow + ox].to_f64();
                        for ky in 0..s.kh {
                            for kx in 0..s.kw {
                                if let Some((iy, ix)) = tap(s, oy, ox, ky, kx) {
                                    acc[((n * s.c + c) * s.h + iy) * s.w + ix] +=
                                        g * w[(c * s.kh + ky) * s.kw + kx].to_f64();
                                }
                            }
                        }
                    }
                }
            }
        }
        for (d, a) in dx.iter_mut().zip(acc) {
            *d = T::from_f64(d.to_f64() + a);
        }
    }
}

/// Global average pooling: y\[p\] = mean of plane p's `hw` values, for `planes` planes.
pub fn global_avg_pool_forward<T: Real>(planes: usize, hw: usize, x: &[T], y: &mut [T]) {
    for p in 0..planes {
        let sum: f64 = x[p * hw..(p + 1) * hw].iter().map(|v| v.to_f64()).sum();
        y[p] = T::from_f64(sum / hw as f64);
    }
}

/// Gradient of `global_avg_pool_forward`: dx\[p, i\] += dy\[p\] / hw.
pub fn global_avg_pool_backward<T: Real>(planes: usize, hw: usize, dy: &[T], dx: &mut [T]) {
    for p in 0..planes {
        let g = dy[p].to_f64() / hw as f64;
        for d in &mut dx[p * hw..(p + 1) * hw] {
            *d = T::from_f64(d.to_f64() + g);
        }
    }
}

/// Batch statistics per channel over (N, H, W): mean and *biased* variance (divide by N*H*W).
pub fn batch_stats<T: Real>(n: usize, c: usize, hw: usize, x: &[T], mean: &mut [T], var: &mut [T]) {
    let count = (n * hw) as f64;
    for ch in 0..c {
        let mut sum = 0.0f64;
        for s in 0..n {
            for p in 0..hw {
                sum += x[(s * c + ch) * hw + p].to_f64();
            }
        }
        let mu = sum / count;
        let mut sq = 0.0f64;
        for s in 0..n {
            for p in 0..hw {
                let d = x[(s * c + ch) * hw + p].to_f64() - mu;
                sq += d * d;
            }
        }
        mean[ch] = T::from_f64(mu);
        var[ch] = T::from_f64(sq / count);
    }
}

/// y = gamma * (x - mean) / sqrt(var + eps) + beta, per channel, with the given statistics (the
/// batch's in training mode, the running ones in eval mode).
#[allow(clippy::too_many_arguments)]
pub fn batchnorm_apply<T: Real>(
    n: usize,
    c: usize,
    hw: usize,
    x: &[T],
    mean: &[T],
    var: &[T],
    gamma: &[T],
    beta: &[T],
    eps: f32,
    y: &mut [T],
) {
    for s in 0..n {
        for ch in 0..c {
            let inv = 1.0 / libm::sqrt(var[ch].to_f64() + eps as f64);
            for p in 0..hw {
                let i = (s * c + ch) * hw + p;
                y[i] = T::from_f64((x[i].to_f64() - mean[ch].to_f64()) * inv * gamma[ch].to_f64() + beta[ch].to_f64());
            }
        }
    }
}

/// Backward of training-mode batch norm (statistics depend on x):
/// dbeta = sum dy, dgamma = sum dy * xhat,
/// dx = gamma * inv_std / count * (count * dy - dbeta - xhat * dgamma).
#[allow(clippy::too_many_arguments)]
pub fn batchnorm_train_backward<T: Real>(
    n: usize,
    c: usize,
    hw: usize,
    x: &[T],
    mean: &[T],
    var: &[T],
    gamma: &[T],
    eps: f32,
    dy: &[T],
    dx: &mut [T],
    dgamma: &mut [T],
    dbeta: &mut [T],
) {
    let count = (n * hw) as f64;
    for ch in 0..c {
        let inv = 1.0 / libm::sqrt(var[ch].to_f64() + eps as f64);
        let (mut sdy, mut sdyx) = (0.0f64, 0.0f64);
        for s in 0..n {
            for p in 0..hw {
                let i = (s * c + ch) * hw + p;
                let xhat = (x[i].to_f64() - mean[ch].to_f64()) * inv;
                sdy += dy[i].to_f64();
                sdyx += dy[i].to_f64() * xhat;
            }
        }
        dbeta[ch] = T::from_f64(dbeta[ch].to_f64() + sdy);
        dgamma[ch] = T::from_f64(dgamma[ch].to_f64() + sdyx);
        let g = gamma[ch].to_f64();
        for s in 0..n {
            for p in 0..hw {
                let i = (s * c + ch) * hw + p;
                let xhat = (x[i].to_f64() - mean[ch].to_f64()) * inv;
                dx[i] = T::from_f64(dx[i].to_f64() + (g * inv / count * (count * dy[i].to_f64() - sdy - xhat * sdyx)));
            }
        }
    }
}

/// Backward of eval-mode batch norm (statistics are constants): dx = dy * gamma / sqrt(var+eps).
#[allow(clippy::too_many_arguments)]
pub fn batchnorm_eval_backward<T: Real>(
    n: usize,
    c: usize,
    hw: usize,
    x: &[T],
    mean: &[T],
    var: &[T],
    gamma: &[T],
    eps: f32,
    dy: &[T],
    dx: &mut [T],
    dgamma: &mut [T],
    dbeta: &mut [T],
) {
    for ch in 0..c {
        let inv = 1.0 / libm::sqrt(var[ch].to_f64() + eps as f64);
        let (mut sdy, mut sdyx) = (0.0f64, 0.0f64);
        for s in 0..n {
            for p in 0..hw {
                let i = (s * c + ch) * hw + p;
                sdy += dy[i].to_f64();
                sdyx += dy[i].to_f64() * (x[i].to_f64() - mean[ch].to_f64()) * inv;
                dx[i] = T::from_f64(dx[i].to_f64() + (dy[i].to_f64() * gamma[ch].to_f64() * inv));
            }
        }
        dbeta[ch] = T::from_f64(dbeta[ch].to_f64() + sdy);
        dgamma[ch] = T::from_f64(dgamma[ch].to_f64() + sdyx);
    }
}

/// y = max(x, 0).
pub fn relu_forward<T: Real>(x: &[T], y: &mut [T]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = if v.to_f64() > 0.0 { v } else { T::from_f64(0.0) };
    }
}

/// dx += dy where the forward output was positive (the subgradient at 0 is 0).
pub fn relu_backward<T: Real>(y: &[T], dy: &[T], dx: &mut [T]) {
    for i in 0..y.len() {
        if y[i].to_f64() > 0.0 {
            dx[i] = T::from_f64(dx[i].to_f64() + dy[i].to_f64());
        }
    }
}

/// 2x2 max pool, stride 2, over `planes` (= N*C) planes of h x w; output (h/2) x (w/2) (floor:
/// a last odd row or column is dropped). `argmax[o]` is the window position 2*dy + dx of the
/// chosen element; ties go to the first in row-major window order.
pub fn maxpool2_forward<T: Real>(planes: usize, h: usize, w: usize, x: &[T], y: &mut [T], argmax: &mut [u8]) {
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

/// dx[chosen input of window o] += dy\[o\].
pub fn maxpool2_backward<T: Real>(planes: usize, h: usize, w: usize, argmax: &[u8], dy: &[T], dx: &mut [T]) {
    let (oh, ow) = (h / 2, w / 2);
    for pl in 0..planes {
        for oy in 0..oh {
            for ox in 0..ow {
                let o = (pl * oh + oy) * ow + ox;
                let (dy_, dx_) = ((argmax[o] / 2) as usize, (argmax[o] % 2) as usize);
                let i = (pl * h + 2 * oy + dy_) * w + 2 * ox + dx_;
                dx[i] = T::from_f64(dx[i].to_f64() + dy[o].to_f64());
            }
        }
    }
}

/// y\[n,o\] = b\[o\] + sum_i x\[n,i\] * w\[o,i\]  (w is [out, in], as in PyTorch).
pub fn linear_forward<T: Real>(n: usize, i_dim: usize, o_dim: usize, x: &[T], w: &[T], b: Option<&[T]>, y: &mut [T]) {
    for s in 0..n {
        for o in 0..o_dim {
            let mut acc = b.map_or(0.0, |b| b[o].to_f64());
            for i in 0..i_dim {
                acc += x[s * i_dim + i].to_f64() * w[o * i_dim + i].to_f64();
            }
            y[s * o_dim + o] = T::from_f64(acc);
        }
    }
}

/// dx += dy w, dw += dy^T x, db += sum_n dy.
#[allow(clippy::too_many_arguments)]
pub fn linear_backward<T: Real>(
    n: usize,
    i_dim: usize,
    o_dim: usize,
    x: &[T],
    w: &[T],
    dy: &[T],
    dx: Option<&mut [T]>,
    dw: &mut [T],
    db: Option<&mut [T]>,
) {
    if let Some(dx) = dx {
        for s in 0..n {
            for i in 0..i_dim {
                let mut acc = 0.0f64;
                for o in 0..o_dim {
                    acc += dy[s * o_dim + o].to_f64() * w[o * i_dim + i].to_f64();
                }
                dx[s * i_dim + i] = T::from_f64(dx[s * i_dim + i].to_f64() + acc);
            }
        }
    }
    for o in 0..o_dim {
        for i in 0..i_dim {
            let mut acc = 0.0f64;
            for s in 0..n {
                acc += dy[s * o_dim + o].to_f64() * x[s * i_dim + i].to_f64();
            }
            dw[o * i_dim + i] = T::from_f64(dw[o * i_dim + i].to_f64() + acc);
        }
    }
    if let Some(db) = db {
        for o in 0..o_dim {
            let mut acc = 0.0f64;
            for s in 0..n {
                acc += dy[s * o_dim + o].to_f64();
            }
            db[o] = T::from_f64(db[o].to_f64() + acc);
        }
    }
}

/// Inverted dropout with a precomputed mask: `mask[i]` is 0 (dropped) or 1/(1-p) (kept);
/// y = x * mask. Backward is dx += dy * mask.
pub fn dropout_apply<T: Real>(x: &[T], mask: &[T], y: &mut [T]) {
    for i in 0..x.len() {
        y[i] = T::from_f64(x[i].to_f64() * mask[i].to_f64());
    }
}

/// Mean squared error over all elements: L = (1/len) * sum (p - t)^2.
pub fn mse_loss<T: Real>(pred: &[T], target: &[T]) -> f64 {
    let mut acc = 0.0f64;
    for i in 0..pred.len() {
        let d = pred[i].to_f64() - target[i].to_f64();
        acc += d * d;
    }
    acc / pred.len() as f64
}

/// dL/dp of `mse_loss`, scaled by the upstream gradient `g`: dp += g * 2 (p - t) / len.
pub fn mse_loss_backward<T: Real>(pred: &[T], target: &[T], g: f32, dp: &mut [T]) {
    let scale = 2.0 * g.to_f64() / pred.len() as f64;
    for i in 0..pred.len() {
        dp[i] = T::from_f64(dp[i].to_f64() + (scale * (pred[i].to_f64() - target[i].to_f64())));
    }
}

/// Softmax cross-entropy over `rows` independent groups of `classes` logits each (a row of the
/// classification head is one corner coordinate): L = (1/rows) * sum_r -log softmax(z_r)\[label_r\].
/// Writes the softmax probabilities to `probs`.
pub fn softmax_ce<T: Real>(rows: usize, classes: usize, logits: &[T], labels: &[u32], probs: &mut [T]) -> f64 {
    let mut total = 0.0f64;
    for r in 0..rows {
        let z = &logits[r * classes..(r + 1) * classes];
        let mx = z.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b.to_f64()));
        let sum: f64 = z.iter().map(|&v| libm::exp(v.to_f64() - mx)).sum();
        for k in 0..classes {
            probs[r * classes + k] = T::from_f64(libm::exp(z[k].to_f64() - mx) / sum);
        }
        total += -(z[labels[r] as usize].to_f64() - mx - libm::log(sum));
    }
    total / rows as f64
}

/// dz += g * (softmax(z) - onehot(label)) / rows.
pub fn softmax_ce_backward<T: Real>(rows: usize, classes: usize, probs: &[T], labels: &[u32], g: f32, dz: &mut [T]) {
    let scale = g.to_f64() / rows as f64;
    for r in 0..rows {
        for k in 0..classes {
            let onehot = if labels[r] as usize == k { 1.0 } else { 0.0 };
            dz[r * classes + k] =
                T::from_f64(dz[r * classes + k].to_f64() + (scale * (probs[r * classes + k].to_f64() - onehot)));
        }
    }
}
