//! Fast batch normalisation over NCHW tensors, parallel over channels (reductions) and over
//! planes (element-wise parts). Same contract as the `reference::batchnorm_*` functions.
//! Reductions use 8 f64 lanes in a fixed order, so they are both accurate and deterministic.

use super::{pointwise, ElemGrad};
use crate::kernels::par;
use std::prelude::v1::*;

/// (sum x, sum x^2) in f64 with 8 independent lanes over the whole chunks of 8, then the rest,
/// then the lanes in order. The lanes run on AVX2 intrinsics where the CPU has them (the compiler
/// left the plain loop scalar): the same operations in the same order, so the same bits.
fn sum_sumsq(v: &[f32]) -> (f64, f64) {
    let whole = v.len() / 8 * 8;
    #[cfg(target_arch = "x86_64")]
    let (s, q) = if crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2) {
        // SAFETY: AVX2 is available.
        unsafe { avx2::sum_sumsq_lanes(&v[..whole]) }
    } else {
        sum_sumsq_lanes(&v[..whole])
    };
    #[cfg(not(target_arch = "x86_64"))]
    let (s, q) = sum_sumsq_lanes(&v[..whole]);
    let (mut ts, mut tq) = (0.0, 0.0);
    for &x in &v[whole..] {
        ts += x as f64;
        tq += x as f64 * x as f64;
    }
    (ts + s.iter().sum::<f64>(), tq + q.iter().sum::<f64>())
}

/// The 8 lanes of [`sum_sumsq`] over `v` (whole chunks of 8).
fn sum_sumsq_lanes(v: &[f32]) -> ([f64; 8], [f64; 8]) {
    let (mut s, mut q) = ([0.0f64; 8], [0.0f64; 8]);
    for c in v.chunks_exact(8) {
        for i in 0..8 {
            let x = c[i] as f64;
            s[i] += x;
            q[i] += x * x;
        }
    }
    (s, q)
}

/// (sum dy, sum dy * x) in f64 with 8 independent lanes, as [`sum_sumsq`]. With `gate` (a, b):
/// the gradient behind a ReLU that followed the batch norm, dy counting only where the forward's
/// output `x a + b` (recomputed, the same f32 multiply and add as [`batchnorm_apply`]) was
/// positive, so the sums equal the ungated ones over ReLU's backward output.
fn sum_dot(dy: &[f32], x: &[f32], gate: Option<(f32, f32)>) -> (f64, f64) {
    let whole = dy.len().min(x.len()) / 8 * 8;
    let (dw, xw) = (&dy[..whole], &x[..whole]);
    #[cfg(target_arch = "x86_64")]
    let (s, d) = if crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2) {
        // SAFETY: AVX2 is available.
        unsafe {
            match gate {
                None => avx2::sum_dot_lanes(dw, xw),
                Some((a, b)) => avx2::sum_dot_relu_lanes(dw, xw, a, b),
            }
        }
    } else {
        sum_dot_any_lanes(dw, xw, gate)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let (s, d) = sum_dot_any_lanes(dw, xw, gate);
    let (mut ts, mut td) = (0.0, 0.0);
    for (&g, &v) in dy[whole..].iter().zip(&x[whole..]) {
        let g = gate.map_or(g, |(a, b)| relu_gate(g, v, a, b));
        ts += g as f64;
        td += g as f64 * v as f64;
    }
    (ts + s.iter().sum::<f64>(), td + d.iter().sum::<f64>())
}

/// The plain lanes of [`sum_dot`], gated or not.
fn sum_dot_any_lanes(dy: &[f32], x: &[f32], gate: Option<(f32, f32)>) -> ([f64; 8], [f64; 8]) {
    match gate {
        None => sum_dot_lanes(dy, x),
        Some((a, b)) => sum_dot_relu_lanes(dy, x, a, b),
    }
}

/// ReLU's backward of `g` at the batch norm's output `x a + b`: g where it was positive, else 0
/// (what `pointwise::relu_backward` stores from ReLU's output, whose sign is the same).
#[inline(always)]
fn relu_gate(g: f32, x: f32, a: f32, b: f32) -> f32 {
    if x * a + b > 0.0 {
        g
    } else {
        0.0
    }
}

/// The 8 lanes of [`sum_dot`] with a gate (whole chunks of 8).
fn sum_dot_relu_lanes(dy: &[f32], x: &[f32], a: f32, b: f32) -> ([f64; 8], [f64; 8]) {
    let (mut s, mut d) = ([0.0f64; 8], [0.0f64; 8]);
    for (g, v) in dy.chunks_exact(8).zip(x.chunks_exact(8)) {
        for i in 0..8 {
            let gi = relu_gate(g[i], v[i], a, b);
            s[i] += gi as f64;
            d[i] += gi as f64 * v[i] as f64;
        }
    }
    (s, d)
}

/// The 8 lanes of [`sum_dot`] without a gate over `dy`, `x` (whole chunks of 8).
fn sum_dot_lanes(dy: &[f32], x: &[f32]) -> ([f64; 8], [f64; 8]) {
    let (mut s, mut d) = ([0.0f64; 8], [0.0f64; 8]);
    for (g, v) in dy.chunks_exact(8).zip(x.chunks_exact(8)) {
        for i in 0..8 {
            s[i] += g[i] as f64;
            d[i] += g[i] as f64 * v[i] as f64;
        }
    }
    (s, d)
}

/// The lanes of the two reductions, 8 f64 lanes as two 4-lane registers each: lane i of the
/// plain loop is lane i % 4 of register i / 4, and every addition and multiplication is the
/// plain loop's (no fused multiply-add), so the lanes are the same bits.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use core::arch::x86_64::*;

    /// The two registers as the plain loop's 8 lanes.
    #[inline(always)]
    fn lanes(lo: __m256d, hi: __m256d) -> [f64; 8] {
        let mut l = [0.0f64; 8];
        // SAFETY: `l` holds 8 f64, two registers' worth.
        unsafe {
            _mm256_storeu_pd(l.as_mut_ptr(), lo);
            _mm256_storeu_pd(l.as_mut_ptr().add(4), hi);
        }
        l
    }

    /// 8 floats as two registers of 4 f64.
    #[inline(always)]
    unsafe fn widen(p: *const f32) -> (__m256d, __m256d) {
        // SAFETY: the caller passes 8 readable floats; AVX2 is enabled by the callers.
        unsafe { widen_reg(_mm256_loadu_ps(p)) }
    }

    /// A register of 8 floats as two registers of 4 f64.
    #[inline(always)]
    unsafe fn widen_reg(v: __m256) -> (__m256d, __m256d) {
        // SAFETY: AVX2 is enabled by the callers.
        unsafe { (_mm256_cvtps_pd(_mm256_castps256_ps128(v)), _mm256_cvtps_pd(_mm256_extractf128_ps(v, 1))) }
    }

    /// # Safety
    /// AVX2 present.
    #[target_feature(enable = "avx2")]
    pub unsafe fn sum_sumsq_lanes(v: &[f32]) -> ([f64; 8], [f64; 8]) {
        let (mut s0, mut s1, mut q0, mut q1) =
            (_mm256_setzero_pd(), _mm256_setzero_pd(), _mm256_setzero_pd(), _mm256_setzero_pd());
        for c in v.chunks_exact(8) {
            // SAFETY: `c` holds 8 floats.
            let (a, b) = unsafe { widen(c.as_ptr()) };
            s0 = _mm256_add_pd(s0, a);
            s1 = _mm256_add_pd(s1, b);
            q0 = _mm256_add_pd(q0, _mm256_mul_pd(a, a));
            q1 = _mm256_add_pd(q1, _mm256_mul_pd(b, b));
        }
        (lanes(s0, s1), lanes(q0, q1))
    }

    /// # Safety
    /// AVX2 present.
    #[target_feature(enable = "avx2")]
    pub unsafe fn sum_dot_lanes(dy: &[f32], x: &[f32]) -> ([f64; 8], [f64; 8]) {
        let (mut s0, mut s1, mut d0, mut d1) =
            (_mm256_setzero_pd(), _mm256_setzero_pd(), _mm256_setzero_pd(), _mm256_setzero_pd());
        for (g, v) in dy.chunks_exact(8).zip(x.chunks_exact(8)) {
            // SAFETY: `g` and `v` hold 8 floats each.
            let ((g0, g1), (x0, x1)) = unsafe { (widen(g.as_ptr()), widen(v.as_ptr())) };
            s0 = _mm256_add_pd(s0, g0);
            s1 = _mm256_add_pd(s1, g1);
            d0 = _mm256_add_pd(d0, _mm256_mul_pd(g0, x0));
            d1 = _mm256_add_pd(d1, _mm256_mul_pd(g1, x1));
        }
        (lanes(s0, s1), lanes(d0, d1))
    }

    /// # Safety
    /// AVX2 present.
    #[target_feature(enable = "avx2")]
    pub unsafe fn sum_dot_relu_lanes(dy: &[f32], x: &[f32], a: f32, b: f32) -> ([f64; 8], [f64; 8]) {
        let (mut s0, mut s1, mut d0, mut d1) =
            (_mm256_setzero_pd(), _mm256_setzero_pd(), _mm256_setzero_pd(), _mm256_setzero_pd());
        let (va, vb) = (_mm256_set1_ps(a), _mm256_set1_ps(b));
        for (g, v) in dy.chunks_exact(8).zip(x.chunks_exact(8)) {
            // SAFETY: `g` and `v` hold 8 floats each.
            let (gv, xv) = unsafe { (_mm256_loadu_ps(g.as_ptr()), _mm256_loadu_ps(v.as_ptr())) };
            // The plain gate: x a + b (a multiply, then an add) > 0 keeps g, else +0.
            let on = _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_add_ps(_mm256_mul_ps(xv, va), vb), _mm256_setzero_ps());
            // SAFETY: AVX2 is enabled here.
            let ((g0, g1), (x0, x1)) = unsafe { (widen_reg(_mm256_and_ps(gv, on)), widen_reg(xv)) };
            s0 = _mm256_add_pd(s0, g0);
            s1 = _mm256_add_pd(s1, g1);
            d0 = _mm256_add_pd(d0, _mm256_mul_pd(g0, x0));
            d1 = _mm256_add_pd(d1, _mm256_mul_pd(g1, x1));
        }
        (lanes(s0, s1), lanes(d0, d1))
    }
}

/// A batch split across processes (data-parallel training): each process holds a share, and
/// `sum` adds a vector over all the shares, leaving every process with the same bits (the
/// implementation fixes the order of the additions). Batch norm with shares normalises with the
/// statistics of the whole batch.
pub trait BatchShares {
    /// Replaces `values` by their sum over every share, elementwise.
    fn sum(&self, values: &mut [f64]);
}

/// Per-channel (sum x, sum x^2) over (N, H, W) in f64, laid out `[s0, q0, s1, q1, ...]`.
pub fn batch_sums(n: usize, c: usize, hw: usize, x: &[f32]) -> Vec<f64> {
    let sums = par::map_range(c, |ch| {
        let (mut s, mut q) = (0.0f64, 0.0f64);
        for smp in 0..n {
            let (a, b) = sum_sumsq(&x[(smp * c + ch) * hw..][..hw]);
            s += a;
            q += b;
        }
        (s, q)
    });
    sums.into_iter().flat_map(|(s, q)| [s, q]).collect()
}

/// Mean and biased variance per channel from [`batch_sums`] over `count` values per channel.
pub fn stats_from_sums(sums: &[f64], count: f64, mean: &mut [f32], var: &mut [f32]) {
    for (ch, sq) in sums.chunks_exact(2).enumerate() {
        let mu = sq[0] / count;
        mean[ch] = mu as f32;
        var[ch] = (sq[1] / count - mu * mu).max(0.0) as f32;
    }
}

/// Per-channel mean and biased variance over (N, H, W).
pub fn batch_stats(n: usize, c: usize, hw: usize, x: &[f32], mean: &mut [f32], var: &mut [f32]) {
    stats_from_sums(&batch_sums(n, c, hw, x), (n * hw) as f64, mean, var);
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
        let xp = &x[plane * hw..(plane + 1) * hw];
        #[cfg(target_arch = "x86_64")]
        if crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2) {
            // SAFETY: AVX2 is available.
            return unsafe { scale_shift_avx2(xp, scale[ch], shift[ch], yp) };
        }
        scale_shift(xp, scale[ch], shift[ch], yp)
    });
}

/// y = x a + b (a multiply, then an add: never fused, so the AVX2 build gives the same bits).
#[inline(always)]
fn scale_shift(x: &[f32], a: f32, b: f32, y: &mut [f32]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = v * a + b;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn scale_shift_avx2(x: &[f32], a: f32, b: f32, y: &mut [f32]) {
    scale_shift(x, a, b, y)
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
    let bn = Backward { training, n, c, hw, x, mean, var, gamma, eps };
    bn.run(None, None, grad, dgamma, dbeta)
}

/// [`batchnorm_backward`] with the two variants the tape uses, either or both:
/// - `shares`: a training-mode forward over a batch split across processes; `mean` and `var` are
///   the whole batch's statistics over `count` values per channel; dgamma and dbeta accumulate
///   this share's part only (summed with the other gradients afterwards), while dx uses the sums
///   of dy and dy x over every share.
/// - `relu_beta`: a ReLU followed the batch norm and `grad`'s dy is the gradient at its output;
///   the result is what ReLU's backward (`pointwise::relu_backward`) followed by the batch norm's
///   gives, bit for bit, without the ReLU's own pass over memory: its gate is recomputed from x
///   (the forward's output was `x scale + shift`, this beta giving the shift).
///
/// # Panics
/// With `shares` in eval mode (`training` false).
#[allow(clippy::too_many_arguments)]
pub fn batchnorm_backward_with(
    training: bool,
    shares: Option<(&dyn BatchShares, usize)>,
    relu_beta: Option<&[f32]>,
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
    assert!(training || shares.is_none(), "batchnorm_backward_with: shares need training-mode statistics");
    let bn = Backward { training, n, c, hw, x, mean, var, gamma, eps };
    bn.run(shares, relu_beta, grad, dgamma, dbeta)
}

/// What every batch-norm backward needs.
struct Backward<'a> {
    training: bool,
    n: usize,
    c: usize,
    hw: usize,
    x: &'a [f32],
    mean: &'a [f32],
    var: &'a [f32],
    gamma: &'a [f32],
    eps: f32,
}

impl Backward<'_> {
    /// The two passes: the per-channel sums (`backward_coefficients`), then dx. `relu_beta`: a
    /// ReLU followed, with this shift.
    fn run(
        &self,
        shares: Option<(&dyn BatchShares, usize)>,
        relu_beta: Option<&[f32]>,
        grad: ElemGrad<'_, [f32]>,
        dgamma: &mut [f32],
        dbeta: &mut [f32],
    ) {
        let dy: &[f32] = match &grad {
            ElemGrad::Apart { dy, .. } => dy,
            ElemGrad::InPlace(g) => g,
        };
        let c = self.c;
        let gate = relu_beta.map(|beta| affine(c, self.mean, self.var, self.gamma, beta, self.eps));
        let coef = backward_coefficients(self, shares, gate.as_ref(), dy, dgamma, dbeta);
        match &gate {
            None => pointwise::map_with(grad, self.x, self.hw, |plane, g, v| {
                let (k1, k2, k3) = coef[plane % c];
                k1 * g + k2 * v + k3
            }),
            Some((scale, shift)) => pointwise::map_with(grad, self.x, self.hw, |plane, g, v| {
                let ch = plane % c;
                let (k1, k2, k3) = coef[ch];
                k1 * relu_gate(g, v, scale[ch], shift[ch]) + k2 * v + k3
            }),
        }
    }
}

/// Per channel (k1, k2, k3) with dx = k1 dy + k2 x + k3, accumulating dgamma and dbeta.
/// Training mode: k1 = gamma inv, k2 = -k1 inv sdyx / count, k3 = -k1 sdy / count - k2 mean,
/// where sdy = sum dy and sdyx = sum dy xhat = inv (sum dy x - mean sdy). Eval mode: k2 = k3 = 0.
/// With `gate` (the forward's scale and shift), dy is ReLU's backward of it (`sum_dot` with a gate).
fn backward_coefficients(
    bn: &Backward<'_>,
    shares: Option<(&dyn BatchShares, usize)>,
    gate: Option<&(Vec<f32>, Vec<f32>)>,
    dy: &[f32],
    dgamma: &mut [f32],
    dbeta: &mut [f32],
) -> Vec<(f32, f32, f32)> {
    let &Backward { training, n, c, hw, x, mean, var, gamma, eps } = bn;
    let count = shares.map_or(n * hw, |(_, total)| total) as f64;
    let sums = par::map_range(c, |ch| {
        let (mut sdy, mut sdydx) = (0.0f64, 0.0f64);
        for smp in 0..n {
            let o = (smp * c + ch) * hw;
            let (a, b) = sum_dot(&dy[o..o + hw], &x[o..o + hw], gate.map(|(scale, shift)| (scale[ch], shift[ch])));
            sdy += a;
            sdydx += b;
        }
        let inv = 1.0 / libm::sqrt(var[ch] as f64 + eps as f64);
        (sdy, inv * (sdydx - mean[ch] as f64 * sdy), inv)
    });
    // With shares: this share's sums go to dgamma and dbeta; the whole batch's to dx.
    let whole: Vec<(f64, f64)> = match shares {
        None => sums.iter().map(|&(sdy, sdyx, _)| (sdy, sdyx)).collect(),
        Some((shares, _)) => {
            let mut v: Vec<f64> = sums.iter().flat_map(|&(sdy, sdyx, _)| [sdy, sdyx]).collect();
            shares.sum(&mut v);
            v.chunks_exact(2).map(|p| (p[0], p[1])).collect()
        }
    };
    let mut coef = vec![(0.0f32, 0.0f32, 0.0f32); c];
    for (ch, (&(sdy_here, sdyx_here, inv), &(sdy, sdyx))) in sums.iter().zip(&whole).enumerate() {
        dbeta[ch] += sdy_here as f32;
        dgamma[ch] += sdyx_here as f32;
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

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The AVX2 lanes are the plain loops' operations in the plain loops' order: the same bits,
    /// lane by lane.
    #[test]
    fn avx2_reductions_equal_the_plain_loops_bit_for_bit() {
        if !crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2) {
            return;
        }
        let bits = |(a, b): ([f64; 8], [f64; 8])| (a.map(f64::to_bits), b.map(f64::to_bits));
        let mut rng = Rng::new(9);
        for len in [0, 8, 64, 1000, 4096] {
            let x: Vec<f32> = (0..len).map(|_| rng.range(-3.0, 3.0)).collect();
            let g: Vec<f32> = (0..len).map(|_| rng.range(-1.0, 1.0)).collect();
            // SAFETY: AVX2 is available (checked above).
            let (a, b) = unsafe { (avx2::sum_sumsq_lanes(&x), avx2::sum_dot_lanes(&g, &x)) };
            assert_eq!(bits(a), bits(sum_sumsq_lanes(&x)), "sum_sumsq, {len}");
            assert_eq!(bits(b), bits(sum_dot_lanes(&g, &x)), "sum_dot, {len}");
        }
    }
}
