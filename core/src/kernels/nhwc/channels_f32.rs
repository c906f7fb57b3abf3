//! The f32 engine's fast mode ([`crate::infer::Kernels::FastFma`]): conv products vectorised over
//! output channels with fused multiply-adds, on x86_64 with AVX-512F.
//!
//! [`super::dots_f32`] is the exact mode: it keeps the portable summation order and avoids FMA,
//! so its results equal a board's bit for bit. This kernel gives that up for speed: one input
//! value of a pixel is broadcast and multiplied into 16 output channels per register
//! (`vfmadd231ps`), a 12-pixel x 32-channel tile stays in 24 registers over the whole inner
//! dimension, and the weights are re-laid as `[k_pad][rows]`. Each output is the same sum in
//! another order with one rounding per step instead of two, so it differs from the exact mode by
//! rounding only (the tests bound the difference: tests/tests/infer.rs). The order is fixed by the
//! shape, never by the thread count, so the fast mode is reproducible on one CPU.

#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]

use std::prelude::v1::*;

/// Output channels per register.
const LANES: usize = 16;

/// Whether a layer of `rows` outputs runs on this kernel (whole registers of output channels).
pub fn eligible(rows: usize) -> bool {
    rows > 0 && rows.is_multiple_of(LANES)
}

/// True if this machine runs the kernel (AVX-512F).
pub fn available() -> bool {
    crate::kernels::simd::available(crate::kernels::simd::Isa::Avx512)
}

/// A layer's weights as `[k_pad][rows]`, and its bias.
#[derive(Clone, PartialEq)]
pub struct Weights {
    /// Output channels.
    pub rows: usize,
    /// Inputs per output, padded.
    pub k_pad: usize,
    /// The weights in the kernel's layout.
    pub values: Vec<f32>,
    /// The bias per output channel.
    pub bias: Vec<f32>,
}

impl core::fmt::Debug for Weights {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "channels_f32::Weights {{ rows: {}, k_pad: {} }}", self.rows, self.k_pad)
    }
}

impl Weights {
    /// From `[rows][k_pad]` weights (the engine's layout) and `rows` biases.
    pub fn new(w: &[f32], bias: &[f32], rows: usize, k_pad: usize) -> Weights {
        assert!(eligible(rows) && w.len() >= rows * k_pad && bias.len() >= rows);
        let mut values = vec![0.0f32; rows * k_pad];
        for r in 0..rows {
            for k in 0..k_pad {
                values[k * rows + r] = w[r * k_pad + k];
            }
        }
        Weights { rows, k_pad, values, bias: bias[..rows].to_vec() }
    }
}

/// y[c * rows + r] = bias\[r\] + sum_k w\[r\]\[k\] x\[c\]\[k\] for `cols` im2col rows of `k_pad` values.
///
/// # Panics
/// If the kernel is not [`available`] or the slices are short.
pub fn dots(wl: &Weights, x: &[f32], cols: usize, y: &mut [f32]) {
    assert!(available(), "channels_f32 needs AVX-512F");
    assert!(x.len() >= cols * wl.k_pad && y.len() >= cols * wl.rows);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: AVX-512F is available (asserted); the sizes are checked above.
    unsafe {
        avx512::dots(wl, x, cols, y)
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{Weights, LANES};
    use core::arch::x86_64::*;

    /// Pixels `c0..c0 + P` x channels `r0..r0 + 16 V`.
    ///
    /// # Safety
    /// AVX-512F present; the pixels and channels lie inside `x` and `y`.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn tile<const P: usize, const V: usize>(wl: &Weights, x: &[f32], c0: usize, r0: usize, y: &mut [f32]) {
        let (rows, k_pad) = (wl.rows, wl.k_pad);
        // SAFETY (whole body): every offset is inside the slices, as the caller guarantees.
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); V]; P];
            for (v, b) in acc[0].iter_mut().enumerate() {
                *b = _mm512_loadu_ps(wl.bias.as_ptr().add(r0 + LANES * v));
            }
            for p in 1..P {
                acc[p] = acc[0];
            }
            let wp = wl.values.as_ptr().add(r0);
            let xp = x.as_ptr().add(c0 * k_pad);
            for k in 0..k_pad {
                let wk = wp.add(k * rows);
                let mut wv = [_mm512_setzero_ps(); V];
                for (v, r) in wv.iter_mut().enumerate() {
                    *r = _mm512_loadu_ps(wk.add(LANES * v));
                }
                for (p, a) in acc.iter_mut().enumerate() {
                    let b = _mm512_set1_ps(*xp.add(p * k_pad + k));
                    for (av, w) in a.iter_mut().zip(&wv) {
                        *av = _mm512_fmadd_ps(b, *w, *av);
                    }
                }
            }
            for (p, a) in acc.iter().enumerate() {
                for (v, &av) in a.iter().enumerate() {
                    _mm512_storeu_ps(y.as_mut_ptr().add((c0 + p) * rows + r0 + LANES * v), av);
                }
            }
        }
    }

    /// # Safety
    /// As [`tile`], for all `rows` channels of pixels `c0..c0 + P`.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn pixels<const P: usize>(wl: &Weights, x: &[f32], c0: usize, y: &mut [f32]) {
        let mut r0 = 0;
        // SAFETY: r0 + 32 (or 16) <= rows in each call.
        unsafe {
            while r0 + 2 * LANES <= wl.rows {
                tile::<P, 2>(wl, x, c0, r0, y);
                r0 += 2 * LANES;
            }
            if r0 < wl.rows {
                tile::<P, 1>(wl, x, c0, r0, y);
            }
        }
    }

    /// # Safety
    /// AVX-512F present; `x` holds `cols` rows of `k_pad`, `y` `cols * rows` values.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn dots(wl: &Weights, x: &[f32], cols: usize, y: &mut [f32]) {
        let mut c0 = 0;
        // SAFETY: each call covers pixels c0..c0 + P <= cols.
        unsafe {
            while c0 + 12 <= cols {
                pixels::<12>(wl, x, c0, y);
                c0 += 12;
            }
            if c0 + 8 <= cols {
                pixels::<8>(wl, x, c0, y);
                c0 += 8;
            }
            if c0 + 4 <= cols {
                pixels::<4>(wl, x, c0, y);
                c0 += 4;
            }
            if c0 + 2 <= cols {
                pixels::<2>(wl, x, c0, y);
                c0 += 2;
            }
            while c0 < cols {
                pixels::<1>(wl, x, c0, y);
                c0 += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn close_to_the_exact_sums() {
        if crate::kernels::skipped("close_to_the_exact_sums", available(), "AVX-512F") {
            return;
        }
        let mut rng = Rng::new(3);
        for &(rows, cols, k_pad) in &[(16, 1, 32), (32, 13, 288), (48, 29, 576), (128, 32, 1152), (64, 7, 32)] {
            let w: Vec<f32> = (0..rows * k_pad).map(|_| rng.range(-1.0, 1.0)).collect();
            let bias: Vec<f32> = (0..rows).map(|_| rng.range(-1.0, 1.0)).collect();
            let x: Vec<f32> = (0..cols * k_pad).map(|_| rng.range(0.0, 2.0)).collect();
            let mut y = vec![f32::NAN; rows * cols];
            dots(&Weights::new(&w, &bias, rows, k_pad), &x, cols, &mut y);
            for c in 0..cols {
                for r in 0..rows {
                    let (mut exact, mut mag) = (bias[r] as f64, bias[r].abs() as f64);
                    for k in 0..k_pad {
                        exact += w[r * k_pad + k] as f64 * x[c * k_pad + k] as f64;
                        mag += (w[r * k_pad + k] as f64 * x[c * k_pad + k] as f64).abs();
                    }
                    let got = y[c * rows + r] as f64;
                    // f32 accumulation over k terms: a few ulps of the sum of magnitudes.
                    assert!(
                        (got - exact).abs() <= 1e-6 * mag * (k_pad as f64).sqrt() + 1e-6,
                        "{rows}x{cols}x{k_pad} ({r}, {c}): {got} vs {exact}"
                    );
                }
            }
        }
    }
}
