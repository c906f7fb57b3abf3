//! int8 dot products vectorised over output channels, on x86_64 with AVX-512 VNNI: the same
//! sums as [`super::dots_int8::dots`] (out[c * rows + r] = sum_k w\[r\]\[k\] x\[c\]\[k\] over im2col
//! rows), without its horizontal reductions.
//!
//! [`super::dots_int8`] vectorises along k, so every output ends with a 16-lane horizontal sum,
//! which costs as much as the products for a 3x3 conv's k of 576. Here four bytes of one pixel's
//! row are broadcast to all 16 lanes and `vpdpbusd` multiplies them with four k-values of 16
//! output channels at once (weights re-laid as `[k_pad / 4][rows][4]`), so each lane accumulates
//! one output channel and a 12-pixel x 32-channel tile stays in 24 registers until it is stored.
//!
//! `vpdpbusd` multiplies unsigned by signed bytes. Activations after a ReLU are >= 0 and go in
//! as they are; any other input is offset by 128 (`x ^ 0x80`, exact) and 128 * sum_k w\[r\]\[k\] is
//! subtracted at the end. Integer sums are exact in any order (int32 wrapping, as the reference),
//! so the outputs are [`super::dots_int8::dots_reference`]'s bit for bit (tests/tests/infer.rs).

#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]

use std::prelude::v1::*;

/// Output channels per register.
const LANES: usize = 16;

/// Whether a layer of `rows` outputs and inner dimension `k_pad` runs on this kernel: whole
/// registers of output channels.
pub fn eligible(rows: usize, k_pad: usize) -> bool {
    rows > 0 && rows % LANES == 0 && k_pad % 4 == 0 && k_pad <= super::MAX_K
}

/// True if this machine runs the kernel (AVX-512 F/BW/VNNI).
pub fn available() -> bool {
    crate::kernels::simd::vnni_available()
}

/// A layer's weights in this kernel's layout, with the per-row sums for the offset path.
#[derive(Clone, PartialEq, Eq)]
pub struct Weights {
    /// Output channels.
    pub rows: usize,
    /// Inputs per output, padded.
    pub k_pad: usize,
    /// `[k_pad / 4][rows][4]`.
    pub values: Vec<i8>,
    /// 128 * sum_k w\[r\]\[k\] per row (wrapping).
    pub offset_sums: Vec<i32>,
    /// The k the kernel runs over: `k_pad` cut after the last group of four k-values with a
    /// non-zero weight in any row (the rest multiply zeros: conv1's 18 inputs padded to 32).
    pub k_used: usize,
}

impl core::fmt::Debug for Weights {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "channels_int8::Weights {{ rows: {}, k_pad: {} }}", self.rows, self.k_pad)
    }
}

impl Weights {
    /// From `[rows][k_pad]` int8 weights (the engine's layout).
    pub fn new(w: &[i8], rows: usize, k_pad: usize) -> Weights {
        assert!(eligible(rows, k_pad) && w.len() >= rows * k_pad);
        let mut values = vec![0i8; rows * k_pad];
        for r in 0..rows {
            for k in 0..k_pad {
                values[((k / 4) * rows + r) * 4 + k % 4] = w[r * k_pad + k];
            }
        }
        let offset_sums = (0..rows)
            .map(|r| w[r * k_pad..(r + 1) * k_pad].iter().fold(0i32, |a, &v| a.wrapping_add(128 * v as i32)))
            .collect();
        let k_used = (0..k_pad / 4)
            .rev()
            .find(|&g| (0..rows).any(|r| w[r * k_pad + 4 * g..][..4].iter().any(|&v| v != 0)))
            .map_or(0, |g| 4 * (g + 1));
        Weights { rows, k_pad, values, offset_sums, k_used }
    }
}

/// out[c * rows + r] = sum_k w\[r\]\[k\] x\[c\]\[k\] for `cols` im2col rows of `k_pad` bytes.
///
/// # Panics
/// If the kernel is not [`available`] or the slices are short.
pub fn dots(wl: &Weights, x: &[i8], cols: usize, out: &mut [i32]) {
    assert!(available(), "channels_int8 needs AVX-512 VNNI");
    assert!(x.len() >= cols * wl.k_pad && out.len() >= cols * wl.rows);
    #[cfg(target_arch = "x86_64")]
    {
        let nonneg = x[..cols * wl.k_pad].iter().fold(0u8, |a, &v| a | v as u8) < 0x80;
        // SAFETY: the features are available (asserted); the sizes are checked above.
        unsafe {
            if nonneg {
                vnni::dots::<false>(wl, x, cols, out)
            } else {
                vnni::dots::<true>(wl, x, cols, out)
            }
        }
    }
}

/// [`dots`] for inputs known to be in 0..=127 (the output of a ReLU layer, as every conv after
/// the first sees): the same sums without scanning `x` for negative values first. A negative
/// input would be read as x + 256 (wrong sums, never undefined behaviour); debug builds check.
///
/// # Panics
/// As [`dots`].
pub fn dots_after_relu(wl: &Weights, x: &[i8], cols: usize, out: &mut [i32]) {
    assert!(available(), "channels_int8 needs AVX-512 VNNI");
    assert!(x.len() >= cols * wl.k_pad && out.len() >= cols * wl.rows);
    debug_assert!(x[..cols * wl.k_pad].iter().all(|&v| v >= 0), "dots_after_relu: a negative input");
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the features are available (asserted); the sizes are checked above.
    unsafe {
        vnni::dots::<false>(wl, x, cols, out)
    }
}

/// [`dots`] for inputs of any sign, without scanning them: every input offset by 128 (the
/// first layer's input, the quantised image, has both signs). The same sums as [`dots`].
///
/// # Panics
/// As [`dots`].
pub fn dots_any_sign(wl: &Weights, x: &[i8], cols: usize, out: &mut [i32]) {
    assert!(available(), "channels_int8 needs AVX-512 VNNI");
    assert!(x.len() >= cols * wl.k_pad && out.len() >= cols * wl.rows);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the features are available (asserted); the sizes are checked above.
    unsafe {
        vnni::dots::<true>(wl, x, cols, out)
    }
}

#[cfg(target_arch = "x86_64")]
mod vnni {
    use super::{Weights, LANES};
    use core::arch::x86_64::*;

    /// Pixels `c0..c0 + P` x channels `r0..r0 + 16 V`.
    ///
    /// # Safety
    /// AVX-512 F/BW/VNNI present; the pixels and channels lie inside `x` and `out`
    /// (`(c0 + P) * k_pad <= x.len()`, `r0 + 16 V <= rows`, `(c0 + P) * rows <= out.len()`).
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    unsafe fn tile<const P: usize, const V: usize, const OFFSET: bool>(
        wl: &Weights,
        x: &[i8],
        c0: usize,
        r0: usize,
        out: &mut [i32],
    ) {
        let (rows, k_pad) = (wl.rows, wl.k_pad);
        let mut acc = [[_mm512_setzero_si512(); V]; P];
        // SAFETY (whole body): every offset is inside the slices, as the caller guarantees.
        unsafe {
            let wp = wl.values.as_ptr().add(r0 * 4);
            let xp = x.as_ptr().add(c0 * k_pad);
            for k4 in 0..wl.k_used / 4 {
                let wk = wp.add(k4 * rows * 4);
                let mut wv = [_mm512_setzero_si512(); V];
                for (v, r) in wv.iter_mut().enumerate() {
                    *r = _mm512_loadu_si512(wk.add(64 * v) as *const _);
                }
                for (p, a) in acc.iter_mut().enumerate() {
                    let four = (xp.add(p * k_pad + 4 * k4) as *const i32).read_unaligned();
                    let four = if OFFSET { four ^ 0x8080_8080u32 as i32 } else { four };
                    let b = _mm512_set1_epi32(four);
                    for (av, w) in a.iter_mut().zip(&wv) {
                        *av = _mm512_dpbusd_epi32(*av, b, *w);
                    }
                }
            }
            for (p, a) in acc.iter().enumerate() {
                for (v, &av) in a.iter().enumerate() {
                    let ch = r0 + LANES * v;
                    let y = if OFFSET {
                        _mm512_sub_epi32(av, _mm512_loadu_si512(wl.offset_sums.as_ptr().add(ch) as *const _))
                    } else {
                        av
                    };
                    _mm512_storeu_si512(out.as_mut_ptr().add((c0 + p) * rows + ch) as *mut _, y);
                }
            }
        }
    }

    /// Every channel block (32 wide, then 16) of pixels `c0..c0 + P`.
    ///
    /// # Safety
    /// As [`tile`], for all `rows` channels.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    unsafe fn pixels<const P: usize, const OFFSET: bool>(wl: &Weights, x: &[i8], c0: usize, out: &mut [i32]) {
        let mut r0 = 0;
        // SAFETY: r0 + 32 (or 16) <= rows in each call; the pixels as the caller guarantees.
        unsafe {
            while r0 + 2 * LANES <= wl.rows {
                tile::<P, 2, OFFSET>(wl, x, c0, r0, out);
                r0 += 2 * LANES;
            }
            if r0 < wl.rows {
                tile::<P, 1, OFFSET>(wl, x, c0, r0, out);
            }
        }
    }

    /// # Safety
    /// AVX-512 F/BW/VNNI present; `x` holds `cols` rows of `k_pad`, `out` `cols * rows` values.
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub unsafe fn dots<const OFFSET: bool>(wl: &Weights, x: &[i8], cols: usize, out: &mut [i32]) {
        let mut c0 = 0;
        // SAFETY: each call covers pixels c0..c0 + P <= cols.
        unsafe {
            while c0 + 12 <= cols {
                pixels::<12, OFFSET>(wl, x, c0, out);
                c0 += 12;
            }
            if c0 + 8 <= cols {
                pixels::<8, OFFSET>(wl, x, c0, out);
                c0 += 8;
            }
            if c0 + 4 <= cols {
                pixels::<4, OFFSET>(wl, x, c0, out);
                c0 += 4;
            }
            while c0 < cols {
                pixels::<1, OFFSET>(wl, x, c0, out);
                c0 += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::nhwc::dots_int8::dots_reference;
    use crate::kernels::nhwc::padded;
    use crate::rng::Rng;

    #[test]
    fn equals_the_reference_exactly() {
        if !available() {
            return; // Covered where AVX-512 VNNI exists (and under Bochs by the x86-vnni profile).
        }
        let mut rng = Rng::new(11);
        // Rows: one and two registers, several blocks; columns: every tile width and remainder.
        for &(rows, cols, k) in &[(16, 1, 18), (32, 3, 18), (48, 13, 288), (64, 32, 576), (128, 29, 1152), (16, 37, 9)]
        {
            let k_pad = padded(k);
            let mut w = vec![0i8; rows * k_pad];
            let mut x = vec![0i8; cols * k_pad];
            for r in 0..rows {
                for i in 0..k {
                    w[r * k_pad + i] = (rng.below(255) as i32 - 127) as i8;
                }
            }
            for c in 0..cols {
                for i in 0..k {
                    x[c * k_pad + i] = (rng.below(256) as i32 - 128) as i8;
                }
            }
            let wl = Weights::new(&w, rows, k_pad);
            for nonneg in [false, true] {
                if nonneg {
                    x.iter_mut().for_each(|v| *v = (*v as i32).unsigned_abs().min(127) as i8);
                }
                let (mut a, mut b) = (vec![i32::MIN; rows * cols], vec![i32::MAX; rows * cols]);
                dots_reference(&w, rows, &x, cols, k_pad, &mut a);
                dots(&wl, &x, cols, &mut b);
                assert_eq!(a, b, "{rows}x{cols}x{k} nonneg {nonneg}");
                assert_eq!(wl.k_used, k.div_ceil(4) * 4, "{rows}x{k}: the padding is skipped");
                if nonneg {
                    b.fill(7);
                    dots_after_relu(&wl, &x, cols, &mut b);
                    assert_eq!(a, b, "{rows}x{cols}x{k} after relu");
                }
                b.fill(9);
                dots_any_sign(&wl, &x, cols, &mut b);
                assert_eq!(a, b, "{rows}x{cols}x{k} any sign, nonneg {nonneg}");
            }
        }
        // Extremes: the offset path at -128 and the largest products.
        let (rows, k) = (16, 4096);
        let (w, x) = (vec![-127i8; rows * k], vec![-128i8; k]);
        let mut o = vec![0i32; rows];
        dots(&Weights::new(&w, rows, k), &x, 1, &mut o);
        assert!(o.iter().all(|&v| v == 127 * 128 * k as i32));
    }

    #[test]
    fn eligibility() {
        assert!(eligible(16, 32) && eligible(128, 1152));
        assert!(!eligible(8, 32) && !eligible(24, 32) && !eligible(0, 32) && !eligible(16, 30));
    }
}
