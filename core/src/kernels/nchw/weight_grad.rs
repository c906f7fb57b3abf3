//! The weight gradient of a 3x3 "same" convolution (stride 1, pad 1) read straight from the
//! image, on AVX-512F: dW\[m\]\[k\] (+)= sum_p dY\[m\]\[p\] col\[k\]\[p\], where im2col row
//! k = (c, ky, kx) is channel c of the input shifted by (ky - 1, kx - 1), zero outside.
//!
//! The GEMM route (`conv::conv_weight_grad`) packs col^T, a strided scatter of every im2col
//! element, and its inner dimension is the image's pixels; here both operands are read where
//! they lie: a tile of 4 output channels x 6 taps keeps 24 accumulators of 16 pixels each, and
//! per 16 pixels loads 4 vectors of dY and 6 of the input (shifted; a row's end columns masked,
//! a zero row for a tap row outside the image). Pixels run in blocks of whole output rows (about
//! [`BLOCK_PIXELS`]) so that the block's dY stays in cache while the tap blocks pass over it; each
//! visit's lanes are summed in a fixed shuffle tree and added to dW in block order. The order of
//! every sum is fixed by the shape, so the bits do not depend on threads; they differ from the
//! GEMM route's by rounding (tested against the reference in tests/tests/kernels_vs_reference.rs).

use super::ConvShape;

/// Output channels per tile.
const TILE_M: usize = 4;
/// Taps (im2col rows) per tile.
const TILE_K: usize = 6;
/// Pixels per block, about: whole output rows, at least one. (Paper preset, batch 8, 1 thread,
/// two rounds, with the shuffle-tree lane sums: conv2's backward 182-193 ms at 1,024 against
/// 188-203 at 4,096; raw docs/bench/engine-paper-b8-1t-2026-12-16-wgrad2-*.jsonl.)
pub const BLOCK_PIXELS: usize = 1024;

/// Narrowest output row this kernel takes. Measured against the GEMM route on the paper
/// preset's backward passes with the kernel on every width (batch 8, 1 thread, two interleaved
/// rounds of `homnet bench engine`, raw docs/bench/engine-paper-b8-1t-2026-12-16-wgrad-*.jsonl):
/// faster at 128 and 64 pixels (conv1 21 -> 7 ms, conv2 216-222 -> 195-199, conv3 and conv4
/// 60-70 -> 51-52), slower at 32 and 16 (conv5 26 -> 30, conv6 48-49 -> 56, conv7 and conv8
/// 14-15 -> 19-21), where a row is one or two registers and the per-row setup and per-visit lane
/// sums weigh more. With the lane sums as a shuffle tree (`sum16`) the 32- and 16-pixel rows came
/// level with the GEMM route (conv5-8 within 1.5 ms of it either way, same runs as
/// [`BLOCK_PIXELS`]), not faster, so they stay on it.
pub const MIN_WIDTH: usize = 64;

/// Whether this kernel computes `s`'s weight gradient: 3x3, stride 1, pad 1 ("same" output
/// size), output rows of whole registers and at least [`MIN_WIDTH`] pixels, channel and tap
/// counts of whole tiles, and a CPU with AVX-512F.
pub fn eligible(s: &ConvShape) -> bool {
    s.stride == 1
        && s.kh == 3
        && s.kw == 3
        && s.pad == 1
        && s.ow.is_multiple_of(16)
        && s.ow >= MIN_WIDTH
        && s.m.is_multiple_of(TILE_M)
        && s.k().is_multiple_of(TILE_K)
        && available()
}

/// True if this machine runs the kernel.
pub fn available() -> bool {
    crate::kernels::simd::available(crate::kernels::simd::Isa::Avx512)
}

/// dW\[M, K\] (+)= dY\[M, P\] col(x)^T for one sample `x` ([C, H, W]); dY is [M, OH * OW].
///
/// # Panics
/// If `s` is not [`eligible`] or a slice is short.
pub fn weight_grad(s: &ConvShape, x: &[f32], dy: &[f32], dw: &mut [f32], accumulate: bool) {
    assert!(eligible(s), "weight_grad: shape not eligible or no AVX-512F");
    assert!(x.len() >= s.c * s.h * s.w && dy.len() >= s.m * s.pixels() && dw.len() >= s.m * s.k());
    if !accumulate {
        dw[..s.m * s.k()].fill(0.0);
    }
    #[cfg(target_arch = "x86_64")]
    // SAFETY: AVX-512F is available (eligible) and the slices hold the shape (asserted).
    unsafe {
        avx512::weight_grad(s, x, dy, dw)
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{ConvShape, BLOCK_PIXELS, TILE_K, TILE_M};
    use core::arch::x86_64::*;
    use std::prelude::v1::*;

    /// r\[j\] = the sum of v\[j\]'s 16 lanes, for 16 vectors: pairs interleaved within 128-bit
    /// lanes and added (twice: 4 partial sums of 4 vectors per 128-bit lane), then 128-bit lanes
    /// combined across vectors (twice). A fixed order, so fixed bits.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn sum16(v: &[__m512; 16]) -> __m512 {
        let pair = |a: __m512, b: __m512| _mm512_add_ps(_mm512_unpacklo_ps(a, b), _mm512_unpackhi_ps(a, b));
        let quad = |a: __m512, b: __m512| {
            let (a, b) = (_mm512_castps_pd(a), _mm512_castps_pd(b));
            _mm512_add_ps(_mm512_castpd_ps(_mm512_unpacklo_pd(a, b)), _mm512_castpd_ps(_mm512_unpackhi_pd(a, b)))
        };
        // Lane k of q[g] (128 bits): partial sums over elements 4k..4k+4 of v[4g..4g+4].
        let q4 = |g: usize| quad(pair(v[4 * g], v[4 * g + 1]), pair(v[4 * g + 2], v[4 * g + 3]));
        let q = [q4(0), q4(1), q4(2), q4(3)];
        // [a0 + a1, a2 + a3, b0 + b1, b2 + b3] by 128-bit lanes.
        let halves = |a: __m512, b: __m512| {
            _mm512_add_ps(_mm512_shuffle_f32x4::<0b10_00_10_00>(a, b), _mm512_shuffle_f32x4::<0b11_01_11_01>(a, b))
        };
        halves(halves(q[0], q[1]), halves(q[2], q[3]))
    }

    /// One tile visit's sums: 4 output channels at `dyp` (dY rows `p` apart, starting at the
    /// block's first output row) x the 6 taps whose input rows for output row r of the block start
    /// at `rows[r]` (already shifted by the tap's kx - 1), over all pixels of those rows; each
    /// accumulator's lanes are summed (`sum16`) and added to `out[i * k + t]`. A tile's taps start at a
    /// multiple of 6, so tap t has kx = t % 3: taps 0 and 3 skip lane 0 of a row's first 16
    /// pixels (column -1), taps 2 and 5 lane 15 of its last (column w).
    ///
    /// # Safety
    /// AVX-512F present; every row pointer valid for its row's reads (w pixels from column -1, the
    /// masks dropping the columns outside), dY valid for 4 rows of `rows.len() * w` pixels at
    /// stride `p`, `out` for 4 rows of 6 at stride `k`.
    #[inline(never)]
    #[target_feature(enable = "avx512f")]
    unsafe fn tile(dyp: *const f32, p: usize, w: usize, rows: &[[*const f32; TILE_K]], out: *mut f32, k: usize) {
        let vecs = w / 16;
        let z = _mm512_setzero_ps();
        let (mut a00, mut a01, mut a02, mut a03, mut a04, mut a05) = (z, z, z, z, z, z);
        let (mut a10, mut a11, mut a12, mut a13, mut a14, mut a15) = (z, z, z, z, z, z);
        let (mut a20, mut a21, mut a22, mut a23, mut a24, mut a25) = (z, z, z, z, z, z);
        let (mut a30, mut a31, mut a32, mut a33, mut a34, mut a35) = (z, z, z, z, z, z);
        // SAFETY: as the caller guarantees.
        unsafe {
            for (r, at) in rows.iter().enumerate() {
                let dr = dyp.add(r * w);
                for v in 0..vecs {
                    let ox = 16 * v;
                    let left: __mmask16 = if v == 0 { 0xFFFE } else { 0xFFFF };
                    let right: __mmask16 = if v + 1 == vecs { 0x7FFF } else { 0xFFFF };
                    let d0 = _mm512_loadu_ps(dr.add(ox));
                    let d1 = _mm512_loadu_ps(dr.add(p + ox));
                    let d2 = _mm512_loadu_ps(dr.add(2 * p + ox));
                    let d3 = _mm512_loadu_ps(dr.add(3 * p + ox));
                    macro_rules! tap {
                        ($x:expr, $c0:ident, $c1:ident, $c2:ident, $c3:ident) => {{
                            let xv = $x;
                            $c0 = _mm512_fmadd_ps(d0, xv, $c0);
                            $c1 = _mm512_fmadd_ps(d1, xv, $c1);
                            $c2 = _mm512_fmadd_ps(d2, xv, $c2);
                            $c3 = _mm512_fmadd_ps(d3, xv, $c3);
                        }};
                    }
                    tap!(_mm512_maskz_loadu_ps(left, at[0].wrapping_add(ox)), a00, a10, a20, a30);
                    tap!(_mm512_loadu_ps(at[1].wrapping_add(ox)), a01, a11, a21, a31);
                    tap!(_mm512_maskz_loadu_ps(right, at[2].wrapping_add(ox)), a02, a12, a22, a32);
                    tap!(_mm512_maskz_loadu_ps(left, at[3].wrapping_add(ox)), a03, a13, a23, a33);
                    tap!(_mm512_loadu_ps(at[4].wrapping_add(ox)), a04, a14, a24, a34);
                    tap!(_mm512_maskz_loadu_ps(right, at[5].wrapping_add(ox)), a05, a15, a25, a35);
                }
            }
            // Each accumulator's 16 lanes summed by 512-bit shuffles and additions, 16 and then 8
            // accumulators at a time (`_mm512_reduce_add_ps` would use 256-bit VEX additions,
            // which limit its inputs, and so all 24 accumulators, to the 16 registers VEX can
            // name: the loop then spilled 150 times; summed in scalar code, the 24 accumulators
            // take 360 additions, against 1,536 fused multiply-adds in a visit of a 32 x 32 image).
            let v = [
                a00, a01, a02, a03, a04, a05, a10, a11, a12, a13, a14, a15, a20, a21, a22, a23, a24, a25, a30, a31,
                a32, a33, a34, a35,
            ];
            let z = _mm512_setzero_ps();
            let mut sums = [0.0f32; 32];
            _mm512_storeu_ps(sums.as_mut_ptr(), sum16(&v[..16].try_into().expect("16")));
            let rest = [v[16], v[17], v[18], v[19], v[20], v[21], v[22], v[23], z, z, z, z, z, z, z, z];
            _mm512_storeu_ps(sums.as_mut_ptr().add(16), sum16(&rest));
            for i in 0..TILE_M {
                for t in 0..TILE_K {
                    *out.add(i * k + t) += sums[i * TILE_K + t];
                }
            }
        }
    }

    /// # Safety
    /// AVX-512F present; `s` eligible; the slices hold the shape; dW already holds what the sums
    /// are added to.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn weight_grad(s: &ConvShape, x: &[f32], dy: &[f32], dw: &mut [f32]) {
        let (k, p, w, h) = (s.k(), s.pixels(), s.w, s.h as isize);
        // The row a tap reads outside the image (w + 2 zeros: columns -1 .. w).
        let zero = vec![0.0f32; w + 2];
        let rows_per_block = (BLOCK_PIXELS / w).max(1);
        let blocks_k = k / TILE_K;
        // rows[kb][r]: where each tap of tap block kb (channel c, row offset ky - 1, column
        // offset kx - 1 = t % 3 - 1) reads output row r of the pixel block: its input row, or
        // the zero row.
        let mut rows = vec![[zero.as_ptr(); TILE_K]; blocks_k * rows_per_block];
        for oy0 in (0..s.oh).step_by(rows_per_block) {
            let n = (oy0 + rows_per_block).min(s.oh) - oy0;
            for (kb, block) in rows.chunks_mut(rows_per_block).enumerate() {
                for (r, at) in block[..n].iter_mut().enumerate() {
                    for (t, a) in at.iter_mut().enumerate() {
                        let (c, tap) = ((kb * TILE_K + t) / 9, (kb * TILE_K + t) % 9);
                        let iy = (oy0 + r) as isize + (tap / 3) as isize - 1;
                        let row = if iy >= 0 && iy < h {
                            x.as_ptr().wrapping_add((c * s.h + iy as usize) * w)
                        } else {
                            zero.as_ptr().wrapping_add(1)
                        };
                        *a = row.wrapping_add(t % 3).wrapping_sub(1);
                    }
                }
            }
            // Output channels outermost: their block of dY stays in L1 while the tap blocks pass.
            for m0 in (0..s.m).step_by(TILE_M) {
                for kb in 0..blocks_k {
                    // SAFETY: dY rows m0..m0+4 from output row oy0 hold n w pixels; dW rows
                    // m0..m0+4 at columns kb*6..kb*6+6 lie inside dw; the row pointers are the
                    // image's rows or `zero`, shifted by one column at most either way.
                    unsafe {
                        tile(
                            dy.as_ptr().add(m0 * p + oy0 * w),
                            p,
                            w,
                            &rows[kb * rows_per_block..][..n],
                            dw.as_mut_ptr().add(m0 * k + kb * TILE_K),
                            k,
                        )
                    };
                }
            }
        }
    }
}
