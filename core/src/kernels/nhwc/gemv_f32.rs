//! The f32 fast mode's matrix-vector product (the fully connected layers at batch 1), on x86_64
//! with AVX-512F: y\[r\] = b\[r\] + sum_k w\[r\]\[k\] x\[k\] on the engine's `[rows][k_pad]` weights.
//!
//! FC1 of the paper preset reads 134 MB of weights once per inference, so this kernel is about
//! streaming them: four rows at a time (four sequential weight streams, `x` loaded once per
//! 32 k-values for all four), two independent 16-lane fused multiply-add chains per row, one
//! horizontal sum per row at the end. Like [`super::channels_f32`] it is not the exact mode's
//! order ([`super::dots_f32`] is): each output is the same sum with one rounding per step, in an
//! order fixed by `k_pad` alone, so it is reproducible on one CPU whatever the thread count.

#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]

/// True if this machine runs the kernel (AVX-512F).
pub fn available() -> bool {
    crate::kernels::simd::available(crate::kernels::simd::Isa::Avx512)
}

/// y\[r\] = bias\[r\] + sum_k w\[r\]\[k\] x\[k\] for `rows` rows of `k_pad` weights (a multiple of
/// 32, as [`super::padded`] makes it).
///
/// # Panics
/// If the kernel is not [`available`], `k_pad` is not a multiple of 32 or the slices are short.
pub fn gemv(w: &[f32], rows: usize, k_pad: usize, x: &[f32], bias: &[f32], y: &mut [f32]) {
    assert!(available(), "gemv_f32 needs AVX-512F");
    assert!(k_pad.is_multiple_of(32), "gemv_f32: k_pad {k_pad} is not a multiple of 32");
    assert!(w.len() >= rows * k_pad && x.len() >= k_pad && bias.len() >= rows && y.len() >= rows);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the features are available (asserted); the sizes are checked above.
    unsafe {
        avx512::gemv(w, rows, k_pad, x, bias, y)
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use core::arch::x86_64::*;

    /// Rows r0 .. r0 + R.
    ///
    /// # Safety
    /// AVX-512F present; rows r0 .. r0 + R of `k_pad` (a multiple of 32) lie inside `w`, `x`
    /// holds `k_pad` values, `bias` and `y` r0 + R.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn rows<const R: usize>(w: &[f32], r0: usize, k_pad: usize, x: &[f32], bias: &[f32], y: &mut [f32]) {
        // SAFETY (whole body): every offset is inside the slices, as the caller guarantees.
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); 2]; R];
            let wp = w.as_ptr().add(r0 * k_pad);
            let xp = x.as_ptr();
            let mut k = 0;
            while k < k_pad {
                let x0 = _mm512_loadu_ps(xp.add(k));
                let x1 = _mm512_loadu_ps(xp.add(k + 16));
                for (r, a) in acc.iter_mut().enumerate() {
                    let row = wp.add(r * k_pad + k);
                    a[0] = _mm512_fmadd_ps(_mm512_loadu_ps(row), x0, a[0]);
                    a[1] = _mm512_fmadd_ps(_mm512_loadu_ps(row.add(16)), x1, a[1]);
                }
                k += 32;
            }
            for (r, a) in acc.iter().enumerate() {
                y[r0 + r] = bias[r0 + r] + _mm512_reduce_add_ps(_mm512_add_ps(a[0], a[1]));
            }
        }
    }

    /// # Safety
    /// As [`super::gemv`] after its checks, with AVX-512F present.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn gemv(w: &[f32], rows_n: usize, k_pad: usize, x: &[f32], bias: &[f32], y: &mut [f32]) {
        let mut r0 = 0;
        // SAFETY: each call covers rows r0 .. r0 + R <= rows_n.
        unsafe {
            while r0 + 8 <= rows_n {
                rows::<8>(w, r0, k_pad, x, bias, y);
                r0 += 8;
            }
            while r0 < rows_n {
                rows::<1>(w, r0, k_pad, x, bias, y);
                r0 += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use std::prelude::v1::*;

    /// Within f32 rounding of the f64 sums, for row counts with and without a remainder of 4;
    /// the same bits whichever rows a call is given (a row's sum depends on its own data only).
    #[test]
    fn close_to_the_exact_sums_and_independent_of_the_row_split() {
        if crate::kernels::skipped("close_to_the_exact_sums_and_independent_of_the_row_split", available(), "AVX-512F")
        {
            return;
        }
        let mut rng = Rng::new(8);
        for &(rows, k_pad) in &[(1, 32), (7, 64), (64, 576), (13, 4096)] {
            let w: Vec<f32> = (0..rows * k_pad).map(|_| rng.range(-1.0, 1.0)).collect();
            let bias: Vec<f32> = (0..rows).map(|_| rng.range(-1.0, 1.0)).collect();
            let x: Vec<f32> = (0..k_pad).map(|_| rng.range(0.0, 2.0)).collect();
            let mut y = vec![f32::NAN; rows];
            gemv(&w, rows, k_pad, &x, &bias, &mut y);
            for r in 0..rows {
                let (mut exact, mut mag) = (bias[r] as f64, bias[r].abs() as f64);
                for k in 0..k_pad {
                    exact += w[r * k_pad + k] as f64 * x[k] as f64;
                    mag += (w[r * k_pad + k] as f64 * x[k] as f64).abs();
                }
                let got = y[r] as f64;
                assert!(
                    (got - exact).abs() <= 1e-6 * mag * (k_pad as f64).sqrt() + 1e-6,
                    "{rows}x{k_pad} row {r}: {got} vs {exact}"
                );
            }
            // Row by row: the same bits.
            for r in 0..rows {
                let mut one = [f32::NAN];
                gemv(&w[r * k_pad..], 1, k_pad, &x, &bias[r..], &mut one);
                assert_eq!(one[0].to_bits(), y[r].to_bits(), "{rows}x{k_pad} row {r} alone");
            }
        }
    }
}
