//! Element-wise kernels: ReLU and inverted dropout, parallel over fixed-length chunks.
//! These are simple enough that the plain loop is both reference and fast path; the reference
//! module keeps its own copy so the tests compare two independent writings.

use super::{ElemGrad, GradOut};
use crate::kernels::par;
use crate::rng::Rng;

const CHUNK: usize = 1 << 14;

/// y = max(x, 0).
pub fn relu_forward(x: &[f32], y: &mut [f32]) {
    assert_eq!(x.len(), y.len());
    par::for_each_chunk_mut(y, CHUNK, |i, yc| {
        for (o, &v) in yc.iter_mut().zip(&x[i * CHUNK..]) {
            *o = v.max(0.0);
        }
    });
}

/// The backward of ReLU from its output y: dx = dy where y > 0, else 0 (into `grad` as its
/// mode says).
pub fn relu_backward(y: &[f32], grad: ElemGrad<'_, [f32]>) {
    // Branch-free select: the sign pattern of a ReLU output is random, and a branch here
    // mispredicts about half the time (5x slower on 268 MB tensors, measured).
    map_with(grad, y, CHUNK, |_, g, v| if v > 0.0 { g } else { 0.0 });
}

/// The backward of `y = x * mask`: dx = dy * mask.
pub fn mask_backward(mask: &[f32], grad: ElemGrad<'_, [f32]>) {
    map_with(grad, mask, CHUNK, |_, g, m| g * m);
}

/// The one driver of element-wise passes (every backward here, BatchNorm's, and the dropout
/// forward): dx_i = f(chunk, dy_i, aux_i) over
/// `chunk`-long pieces (chunk k covers elements k*chunk..), stored by `grad`'s mode (`+=`, `=`,
/// or over dy in place). The formula is the same expression in every mode, so the modes agree
/// bit for bit with a `+=` into zeros.
pub fn map_with<F: Fn(usize, f32, f32) -> f32 + Sync + Send>(
    grad: ElemGrad<'_, [f32]>,
    aux: &[f32],
    chunk: usize,
    f: F,
) {
    match grad {
        ElemGrad::Apart { dy, dx } => {
            let accumulate = !dx.is_overwrite();
            let dx = dx.into_inner();
            assert!(dy.len() == dx.len() && aux.len() == dx.len());
            par::for_each_chunk_mut(dx, chunk, |k, dc| {
                let o = k * chunk;
                let (dyc, ac) = (&dy[o..o + dc.len()], &aux[o..o + dc.len()]);
                #[cfg(target_arch = "x86_64")]
                if crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2) {
                    // SAFETY: AVX2 is available.
                    return unsafe { apart_avx2(k, dc, dyc, ac, accumulate, &f) };
                }
                apart(k, dc, dyc, ac, accumulate, &f)
            });
        }
        ElemGrad::InPlace(g) => {
            assert_eq!(aux.len(), g.len());
            par::for_each_chunk_mut(g, chunk, |k, gc| {
                let ac = &aux[k * chunk..k * chunk + gc.len()];
                #[cfg(target_arch = "x86_64")]
                if crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2) {
                    // SAFETY: AVX2 is available.
                    return unsafe { in_place_avx2(k, gc, ac, &f) };
                }
                in_place(k, gc, ac, &f)
            });
        }
    }
}

// The loops of `map_with`, and the same loops compiled for AVX2 (8 lanes per instruction
// instead of the baseline's 4) where the CPU has it: the same operations either way (the
// compiler never fuses a multiply and an add on its own), so the same bits.

#[inline(always)]
fn apart<F: Fn(usize, f32, f32) -> f32>(k: usize, dc: &mut [f32], dyc: &[f32], ac: &[f32], accumulate: bool, f: &F) {
    if accumulate {
        for ((d, &g), &a) in dc.iter_mut().zip(dyc).zip(ac) {
            *d += f(k, g, a);
        }
    } else {
        for ((d, &g), &a) in dc.iter_mut().zip(dyc).zip(ac) {
            *d = f(k, g, a);
        }
    }
}

#[inline(always)]
fn in_place<F: Fn(usize, f32, f32) -> f32>(k: usize, gc: &mut [f32], ac: &[f32], f: &F) {
    for (d, &a) in gc.iter_mut().zip(ac) {
        *d = f(k, *d, a);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn apart_avx2<F: Fn(usize, f32, f32) -> f32>(
    k: usize,
    dc: &mut [f32],
    dyc: &[f32],
    ac: &[f32],
    accumulate: bool,
    f: &F,
) {
    apart(k, dc, dyc, ac, accumulate, f)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn in_place_avx2<F: Fn(usize, f32, f32) -> f32>(k: usize, gc: &mut [f32], ac: &[f32], f: &F) {
    in_place(k, gc, ac, f)
}

/// Fills `mask` for inverted dropout with drop probability `p` (0 <= p < 1): each element is
/// 0 with probability p, else 1/(1-p). Element i depends only on `rng` and i (chunk streams).
pub fn dropout_mask(p: f32, rng: &Rng, mask: &mut [f32]) {
    let keep = 1.0 - p;
    let scale = 1.0 / keep;
    par::for_each_chunk_mut(mask, CHUNK, |i, mc| {
        let mut r = rng.split(i as u64);
        for m in mc.iter_mut() {
            *m = if r.uniform() < keep { scale } else { 0.0 };
        }
    });
}

/// y = x * mask (the forward of inverted dropout).
pub fn mul_mask(x: &[f32], mask: &[f32], y: &mut [f32]) {
    map_with(ElemGrad::Apart { dy: x, dx: GradOut::Overwrite(y) }, mask, CHUNK, |_, v, m| v * m);
}

#[cfg(all(test, target_arch = "x86_64"))]
mod wide_tests {
    use super::*;
    use crate::rng::Rng;
    use std::prelude::v1::*;

    /// The AVX2 builds of the element-wise loops give the plain builds' bits (a multiply-add
    /// formula, as BatchNorm's backward uses).
    #[test]
    fn avx2_loops_equal_the_plain_loops_bit_for_bit() {
        if !crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2) {
            return;
        }
        let mut rng = Rng::new(4);
        let f = |k: usize, g: f32, a: f32| 0.37 * g + (k as f32 - 1.3) * a + 0.11;
        for len in [1, 15, 16, 333] {
            let (dy, aux, d0): (Vec<f32>, Vec<f32>, Vec<f32>) = (
                (0..len).map(|_| rng.range(-1.0, 1.0)).collect(),
                (0..len).map(|_| rng.range(-1.0, 1.0)).collect(),
                (0..len).map(|_| rng.range(-1.0, 1.0)).collect(),
            );
            for accumulate in [false, true] {
                let (mut plain, mut wide) = (d0.clone(), d0.clone());
                apart(3, &mut plain, &dy, &aux, accumulate, &f);
                // SAFETY: AVX2 is available (checked above).
                unsafe { apart_avx2(3, &mut wide, &dy, &aux, accumulate, &f) };
                assert!(plain.iter().zip(&wide).all(|(a, b)| a.to_bits() == b.to_bits()), "apart {len} {accumulate}");
            }
            let (mut plain, mut wide) = (dy.clone(), dy.clone());
            in_place(2, &mut plain, &aux, &f);
            // SAFETY: as above.
            unsafe { in_place_avx2(2, &mut wide, &aux, &f) };
            assert!(plain.iter().zip(&wide).all(|(a, b)| a.to_bits() == b.to_bits()), "in place {len}");
        }
    }
}
