//! Dot products of f32 rows for the planned forward engine (`infer::f32`), with the bias added.
//!
//! Layout as in [`super::dots_int8`]: weights \[rows\]\[k_pad\], activations \[cols\]\[k_pad\], the
//! same `k_pad` (a multiple of [`LANES`], zero-padded); out[c * rows + r].
//!
//! The order of every floating-point operation is part of the specification, so the result is
//! the same bits on every CPU and with any number of threads: lane i (0..8) accumulates
//! s\[i\] += w\[k\] * x\[k\] for k = i, i + 8, ... (product rounded, then sum rounded: no fused
//! multiply-add), then out = ((s0 + s4) + (s1 + s5)) + ((s2 + s6) + (s3 + s7)) + bias.
//! [`dots_reference`] writes that order as plain loops; the AVX2 kernel performs the same
//! operations on 4 x 2 tiles of (row, column) pairs with the eight lanes in one register, which
//! only changes which outputs are in flight at once. On Zen-class cores a separate multiply and
//! add run on different pipes, so leaving out FMA costs no throughput there.

/// Lanes of partial sums per dot product; `k_pad` must be a multiple of it.
pub const LANES: usize = 8;

/// The specification: out[c * rows + r] = dot(w\[r\], x\[c\]) + bias\[r\] in the order above.
pub fn dots_reference(w: &[f32], rows: usize, x: &[f32], cols: usize, k_pad: usize, bias: &[f32], out: &mut [f32]) {
    for c in 0..cols {
        let xc = &x[c * k_pad..][..k_pad];
        for r in 0..rows {
            let wr = &w[r * k_pad..][..k_pad];
            let mut s = [0.0f32; LANES];
            for (a, b) in wr.chunks_exact(LANES).zip(xc.chunks_exact(LANES)) {
                for i in 0..LANES {
                    s[i] += a[i] * b[i];
                }
            }
            out[c * rows + r] = ((s[0] + s[4]) + (s[1] + s[5])) + ((s[2] + s[6]) + (s[3] + s[7])) + bias[r];
        }
    }
}

/// The same bits as [`dots_reference`], with the AVX2 kernel where the CPU has it.
pub fn dots(w: &[f32], rows: usize, x: &[f32], cols: usize, k_pad: usize, bias: &[f32], out: &mut [f32]) {
    assert!(k_pad.is_multiple_of(LANES));
    assert!(w.len() >= rows * k_pad && x.len() >= cols * k_pad && out.len() >= rows * cols && bias.len() >= rows);
    #[cfg(target_arch = "x86_64")]
    {
        if crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2) {
            // SAFETY: AVX2 is available (checked above); sizes asserted above.
            unsafe { avx2::dots(w, rows, x, cols, k_pad, bias, out) };
            return;
        }
    }
    dots_reference(w, rows, x, cols, k_pad, bias, out)
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use core::arch::x86_64::*;

    /// ((s0 + s4) + (s1 + s5)) + ((s2 + s6) + (s3 + s7)) of the eight lanes.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn reduce(v: __m256) -> f32 {
        let u = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        // [u0 + u1, u1 + u0, u2 + u3, u3 + u2]: addition is commutative, so lanes 0 and 2 hold
        // exactly (s0 + s4) + (s1 + s5) and (s2 + s6) + (s3 + s7).
        let p = _mm_add_ps(u, _mm_shuffle_ps(u, u, 0b10_11_00_01));
        _mm_cvtss_f32(_mm_add_ss(p, _mm_movehl_ps(p, p)))
    }

    /// An R x C tile: rows r..r+R of w against columns c..c+C of x, accumulators in registers.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn tile<const R: usize, const C: usize>(
        w: &[f32],
        x: &[f32],
        (rows, k_pad): (usize, usize),
        (r, c): (usize, usize),
        bias: &[f32],
        out: &mut [f32],
    ) {
        let (wp, xp) = (w[r * k_pad..(r + R) * k_pad].as_ptr(), x[c * k_pad..(c + C) * k_pad].as_ptr());
        let mut acc = [[_mm256_setzero_ps(); C]; R];
        let mut k = 0;
        while k < k_pad {
            let mut xv = [_mm256_setzero_ps(); C];
            for (j, v) in xv.iter_mut().enumerate() {
                // SAFETY: j < C and k + 8 <= k_pad: inside the C columns sliced above.
                *v = unsafe { _mm256_loadu_ps(xp.add(j * k_pad + k)) };
            }
            for (i, a) in acc.iter_mut().enumerate() {
                // SAFETY: i < R and k + 8 <= k_pad: inside the R rows sliced above.
                let wv = unsafe { _mm256_loadu_ps(wp.add(i * k_pad + k)) };
                for (aj, &xj) in a.iter_mut().zip(&xv) {
                    *aj = _mm256_add_ps(*aj, _mm256_mul_ps(wv, xj));
                }
            }
            k += 8;
        }
        for (i, a) in acc.iter().enumerate() {
            for (j, &v) in a.iter().enumerate() {
                out[(c + j) * rows + r + i] = reduce(v) + bias[r + i];
            }
        }
    }

    /// 4 x 2 tiles, then the edges with smaller tiles of the same kind.
    #[target_feature(enable = "avx2")]
    pub unsafe fn dots(w: &[f32], rows: usize, x: &[f32], cols: usize, k_pad: usize, bias: &[f32], out: &mut [f32]) {
        let dims = (rows, k_pad);
        // SAFETY (every tile): AVX2 is enabled in this function; the tile's rows and
        // columns lie inside the slices (r + rn <= rows, c + cn <= cols).
        unsafe { tiles_4x2!(rows, cols, (r, c) => tile[](w, x, dims, (r, c), bias, out)) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use std::prelude::v1::*;

    #[test]
    fn fast_dots_equal_the_reference_bit_for_bit() {
        let mut rng = Rng::new(11);
        for &(rows, cols, k_pad) in
            &[(1, 1, 8), (3, 5, 32), (4, 2, 64), (7, 3, 288), (64, 9, 576), (5, 1, 1152), (8, 1, 128)]
        {
            let w: Vec<f32> = (0..rows * k_pad).map(|_| rng.range(-1.0, 1.0)).collect();
            // Wide dynamic range, so any change of summation order would show in the low bits.
            let x: Vec<f32> = (0..cols * k_pad).map(|i| rng.range(-1.0, 1.0) * [1.0, 1e3, 1e-3][i % 3]).collect();
            let bias: Vec<f32> = (0..rows).map(|_| rng.range(-2.0, 2.0)).collect();
            let (mut a, mut b) = (vec![f32::NAN; rows * cols], vec![0.0; rows * cols]);
            dots_reference(&w, rows, &x, cols, k_pad, &bias, &mut a);
            dots(&w, rows, &x, cols, k_pad, &bias, &mut b);
            let (a, b): (Vec<u32>, Vec<u32>) =
                (a.iter().map(|v| v.to_bits()).collect(), b.iter().map(|v| v.to_bits()).collect());
            assert_eq!(a, b, "{rows}x{cols}x{k_pad}");
        }
    }

    #[test]
    fn reference_follows_the_stated_order() {
        // k = 16: lane i sums w[i] x[i] + w[i + 8] x[i + 8]; check against the formula by hand.
        let w: Vec<f32> = (0..16).map(|i| 1.0 + i as f32 * 0.1).collect();
        let x: Vec<f32> = (0..16).map(|i| if i % 2 == 0 { 1e7 } else { 1e-3 }).collect();
        let mut s = [0.0f32; 8];
        for i in 0..8 {
            s[i] = w[i] * x[i];
            s[i] += w[i + 8] * x[i + 8];
        }
        let want = ((s[0] + s[4]) + (s[1] + s[5])) + ((s[2] + s[6]) + (s[3] + s[7])) + 0.5;
        let mut got = [0.0f32];
        dots_reference(&w, 1, &x, 1, 16, &[0.5], &mut got);
        assert_eq!(got[0].to_bits(), want.to_bits());
    }
}
