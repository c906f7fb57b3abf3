//! Fast 2x2 stride-2 max pooling, parallel over planes. Same contract as
//! `reference::maxpool2_forward` / `maxpool2_backward`: `argmax[o]` is the window position
//! (0..4, row-major: 2*dy + dx) of the chosen input; ties go to the first.
//!
//! Rows of a multiple of 32 input pixels run 16 windows at a time on AVX-512F (`avx512`): the
//! same comparisons in the same order and the same additions, so the same bits as the plain
//! loops (tested bit for bit).

use super::GradOut;
use crate::kernels::par;

/// Planes per parallel task.
const PLANES_PER_TASK: usize = 8;

/// 2x2 max pool, stride 2, over `planes` planes of h x w (even): y gets the maxima, `argmax` which of the 4 inputs (0..4, row-major) won; ties go to the first.
pub fn maxpool2_forward(planes: usize, h: usize, w: usize, x: &[f32], y: &mut [f32], argmax: &mut [u8]) {
    let (oh, ow) = (h / 2, w / 2);
    assert!(x.len() == planes * h * w && y.len() == planes * oh * ow && argmax.len() == y.len());
    let olen = oh * ow;
    par::for_each_chunk_pair_mut(y, PLANES_PER_TASK * olen, argmax, PLANES_PER_TASK * olen, |t, yc, ac| {
        for (j, (yp, ap)) in yc.chunks_exact_mut(olen).zip(ac.chunks_exact_mut(olen)).enumerate() {
            let pl = t * PLANES_PER_TASK + j;
            let xp = &x[pl * h * w..(pl + 1) * h * w];
            #[cfg(target_arch = "x86_64")]
            if vector_rows(h, w) {
                // SAFETY: AVX-512F is available (`vector_rows`); the plane slices hold h x w
                // and oh x ow elements.
                unsafe { avx512::forward_plane(h, w, xp, yp, ap) };
                continue;
            }
            for oy in 0..oh {
                let r0 = &xp[2 * oy * w..2 * oy * w + w];
                let r1 = &xp[(2 * oy + 1) * w..(2 * oy + 1) * w + w];
                for ox in 0..ow {
                    // Branch-free selects (the winning position is data-dependent and random, so branches
                    // mispredict); strict `>` keeps the first of equal values.
                    let (a, b, c, d) = (r0[2 * ox], r0[2 * ox + 1], r1[2 * ox], r1[2 * ox + 1]);
                    let (top, top_i) = if b > a { (b, 1u8) } else { (a, 0u8) };
                    let (bot, bot_i) = if d > c { (d, 3u8) } else { (c, 2u8) };
                    let (v, i) = if bot > top { (bot, bot_i) } else { (top, top_i) };
                    yp[oy * ow + ox] = v;
                    ap[oy * ow + ox] = i;
                }
            }
        }
    });
}

/// dx += dy routed to each window's chosen input (or, with `GradOut::Overwrite`, dx = that
/// routing with zeros everywhere else, written in one pass).
pub fn maxpool2_backward(planes: usize, h: usize, w: usize, argmax: &[u8], dy: &[f32], dx: GradOut<&mut [f32]>) {
    let overwrite = dx.is_overwrite();
    let dx = dx.into_inner();
    let (oh, ow) = (h / 2, w / 2);
    assert!(dx.len() == planes * h * w && dy.len() == planes * oh * ow && argmax.len() == dy.len());
    let olen = oh * ow;
    par::for_each_chunk_mut(dx, PLANES_PER_TASK * h * w, |t, dxc| {
        for (j, dxp) in dxc.chunks_exact_mut(h * w).enumerate() {
            let pl = t * PLANES_PER_TASK + j;
            let (ap, gp) = (&argmax[pl * olen..(pl + 1) * olen], &dy[pl * olen..(pl + 1) * olen]);
            #[cfg(target_arch = "x86_64")]
            if vector_rows(h, w) {
                // SAFETY: AVX-512F is available (`vector_rows`); the plane slices hold h x w
                // and oh x ow elements.
                unsafe { avx512::backward_plane(h, w, ap, gp, dxp, overwrite) };
                continue;
            }
            if overwrite {
                dxp.fill(0.0);
            }
            for oy in 0..oh {
                for ox in 0..ow {
                    let a = ap[oy * ow + ox] as usize;
                    dxp[(2 * oy + a / 2) * w + 2 * ox + a % 2] += gp[oy * ow + ox];
                }
            }
        }
    });
}

/// True if planes of h x w run on the AVX-512F kernels: even height, rows of a multiple of 32.
#[cfg(target_arch = "x86_64")]
fn vector_rows(h: usize, w: usize) -> bool {
    h.is_multiple_of(2) && w.is_multiple_of(32) && crate::kernels::simd::available(crate::kernels::simd::Isa::Avx512)
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use crate::kernels::simd::avx512::{lanes, EVEN_LANES, INTERLEAVE_HIGH, INTERLEAVE_LOW, ODD_LANES};
    use core::arch::x86_64::*;

    /// One plane's forward pass, 16 windows per step: the window's (a, b / c, d) as even and odd
    /// columns of its two rows; b > a, d > c, then bottom > top, as in the plain loop.
    ///
    /// # Safety
    /// AVX-512F present; h even, w a multiple of 32; `x` holds h x w, `y` and `argmax` (h/2) x (w/2).
    #[target_feature(enable = "avx512f")]
    pub unsafe fn forward_plane(h: usize, w: usize, x: &[f32], y: &mut [f32], argmax: &mut [u8]) {
        let ow = w / 2;
        let (evens, odds) = (lanes(&EVEN_LANES), lanes(&ODD_LANES));
        let (one, two, three) = (_mm512_set1_epi32(1), _mm512_set1_epi32(2), _mm512_set1_epi32(3));
        let zero = _mm512_setzero_si512();
        // SAFETY (whole body): every load is inside rows 2 oy, 2 oy + 1 of x, every store inside
        // output row oy.
        unsafe {
            for oy in 0..h / 2 {
                let (r0, r1) = (x.as_ptr().add(2 * oy * w), x.as_ptr().add((2 * oy + 1) * w));
                for ox in (0..ow).step_by(16) {
                    let (t0, t1) = (_mm512_loadu_ps(r0.add(2 * ox)), _mm512_loadu_ps(r0.add(2 * ox + 16)));
                    let (b0, b1) = (_mm512_loadu_ps(r1.add(2 * ox)), _mm512_loadu_ps(r1.add(2 * ox + 16)));
                    let (a, b) = (_mm512_permutex2var_ps(t0, evens, t1), _mm512_permutex2var_ps(t0, odds, t1));
                    let (c, d) = (_mm512_permutex2var_ps(b0, evens, b1), _mm512_permutex2var_ps(b0, odds, b1));
                    let top_b = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(b, a);
                    let (top, top_i) = (_mm512_mask_blend_ps(top_b, a, b), _mm512_mask_blend_epi32(top_b, zero, one));
                    let bot_d = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(d, c);
                    let (bot, bot_i) = (_mm512_mask_blend_ps(bot_d, c, d), _mm512_mask_blend_epi32(bot_d, two, three));
                    let lower = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(bot, top);
                    let o = oy * ow + ox;
                    _mm512_storeu_ps(y.as_mut_ptr().add(o), _mm512_mask_blend_ps(lower, top, bot));
                    let i = _mm512_cvtepi32_epi8(_mm512_mask_blend_epi32(lower, top_i, bot_i));
                    _mm_storeu_si128(argmax.as_mut_ptr().add(o).cast(), i);
                }
            }
        }
    }

    /// One plane's backward pass, 16 windows per step: each window's gradient goes to the chosen
    /// input (a masked addition, so the other inputs keep their bits; with `overwrite` the sum
    /// starts from +0.0 everywhere, as the plain loop's zero fill).
    ///
    /// # Safety
    /// AVX-512F present; h even, w a multiple of 32; `dx` holds h x w, `argmax` and `dy`
    /// (h/2) x (w/2).
    #[target_feature(enable = "avx512f")]
    pub unsafe fn backward_plane(h: usize, w: usize, argmax: &[u8], dy: &[f32], dx: &mut [f32], overwrite: bool) {
        let ow = w / 2;
        let (low, high) = (lanes(&INTERLEAVE_LOW), lanes(&INTERLEAVE_HIGH));
        let parity = lanes(&[0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1]);
        // SAFETY (whole body): loads of argmax and dy inside output row oy; dx accesses inside
        // rows 2 oy, 2 oy + 1.
        unsafe {
            for oy in 0..h / 2 {
                for ox in (0..ow).step_by(16) {
                    let o = oy * ow + ox;
                    let a = _mm512_cvtepu8_epi32(_mm_loadu_si128(argmax.as_ptr().add(o).cast()));
                    let g = _mm512_loadu_ps(dy.as_ptr().add(o));
                    // Lanes 2 j and 2 j + 1 of a row's 32 columns are window j's two inputs there.
                    let (al, ah) = (_mm512_permutexvar_epi32(low, a), _mm512_permutexvar_epi32(high, a));
                    let (gl, gh) = (_mm512_permutexvar_ps(low, g), _mm512_permutexvar_ps(high, g));
                    for r in 0..2 {
                        // The input at lane l of row r is window position 2 r + l % 2.
                        let want = _mm512_add_epi32(parity, _mm512_set1_epi32(2 * r as i32));
                        let (ml, mh) = (_mm512_cmpeq_epi32_mask(al, want), _mm512_cmpeq_epi32_mask(ah, want));
                        let p = dx.as_mut_ptr().add((2 * oy + r) * w + 2 * ox);
                        let (base_l, base_h) = if overwrite {
                            (_mm512_setzero_ps(), _mm512_setzero_ps())
                        } else {
                            (_mm512_loadu_ps(p), _mm512_loadu_ps(p.add(16)))
                        };
                        _mm512_storeu_ps(p, _mm512_mask_add_ps(base_l, ml, base_l, gl));
                        _mm512_storeu_ps(p.add(16), _mm512_mask_add_ps(base_h, mh, base_h, gh));
                    }
                }
            }
        }
    }
}
