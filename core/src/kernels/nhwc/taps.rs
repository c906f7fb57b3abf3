//! Direct 3x3 same convolution of int8 NHWC activations with few input channels (HomographyNet's
//! first layer: 2), tap by tap, on x86_64 with AVX2: no im2col rows and no padding of the inner
//! dimension to 32 (18 -> 32 for two channels), no horizontal sums.
//!
//! Input channels go in pairs: for each tap, a pixel's pair (x0, x1), sign-extended to int16, is
//! broadcast and multiplied by `vpmaddwd` with 8 output channels' weight pairs (w0, w1), giving
//! x0 w0 + x1 w1 per output lane. Sums are exact in int32 (|w x| <= 2^14, 9 cin terms), so the
//! result is the reference dot product's bit for bit (the tests compare with `dots_reference`
//! on im2col rows).
//!
//! Weight layout (int16): `[9 taps][cin / 2 pairs][cout][2]`.

#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]

use super::ConvGeom;
use super::Relaid;
use std::prelude::v1::*;

/// Widest input this kernel is used for (wider layers run as Winograd or on the dot kernel).
pub const MAX_CIN: usize = 8;

/// Whether a layer runs on this kernel: an even, small number of input channels and output
/// channels in whole registers.
pub fn eligible(g: &ConvGeom) -> bool {
    g.cin >= 2
        && g.cin.is_multiple_of(2)
        && g.cin <= MAX_CIN
        && g.cout.is_multiple_of(8)
        && g.cout > 0
        && g.k == 9 * g.cin
}

/// True if this machine runs the kernel (x86_64 with AVX2).
pub fn available() -> bool {
    crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2)
}

/// Marks [`Relaid`] weights in this kernel's layout (`[9][cin / 2][cout][2]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TapsLayout {}

/// A layer's weights for this kernel.
pub type Weights = Relaid<TapsLayout>;

impl Relaid<TapsLayout> {
    /// From an int8 conv layer's weights (\[cout\]\[k_pad\], columns (ky, kx, cin)).
    pub fn new(w: &[i8], g: &ConvGeom) -> Weights {
        assert!(eligible(g) && w.len() >= g.cout * g.k_pad);
        let (cin, cout) = (g.cin, g.cout);
        let mut out = vec![0i16; 9 * cin * cout];
        for co in 0..cout {
            for tap in 0..9 {
                for ci in 0..cin {
                    out[((tap * (cin / 2) + ci / 2) * cout + co) * 2 + ci % 2] =
                        w[co * g.k_pad + tap * cin + ci] as i16;
                }
            }
        }
        Relaid::from_values(cin, cout, out)
    }
}

/// The direct sums (bias not added) of output pixels `p0 .. p0 + n` (row-major over the whole
/// side x side output) into `acc` (\[n\]\[cout\]).
///
/// # Panics
/// If the geometry is not [`eligible`], the buffers are short, or this CPU lacks AVX2.
pub fn pixel_sums(g: &ConvGeom, w: &Weights, src: &[i8], p0: usize, n: usize, acc: &mut [i32]) {
    assert!(eligible(g) && w.cin == g.cin && w.cout == g.cout && w.values.len() == 9 * g.cin * g.cout);
    assert!(p0 + n <= g.side * g.side && src.len() >= g.side * g.side * g.cin && acc.len() >= n * g.cout);
    assert!(available(), "the tap kernel needs AVX2");
    #[cfg(target_arch = "x86_64")]
    // SAFETY: AVX2 is available (asserted); sizes asserted above.
    unsafe {
        avx2::pixel_sums(g, w, src, p0, n, acc)
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{ConvGeom, Weights};
    use core::arch::x86_64::*;

    /// One pixel, output channels c0 .. c0 + 8 NB, accumulators in NB registers.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn block<const NB: usize>(
        g: &ConvGeom,
        w: &Weights,
        src: &[i8],
        (y, x): (usize, usize),
        c0: usize,
        out: &mut [i32],
    ) {
        let (s, cin, cout) = (g.side, g.cin, g.cout);
        let mut r = [_mm256_setzero_si256(); NB];
        for tap in 0..9 {
            let (sy, sx) = (y as isize + (tap / 3) as isize - 1, x as isize + (tap % 3) as isize - 1);
            if sy < 0 || sx < 0 || sy >= s as isize || sx >= s as isize {
                continue;
            }
            let px = &src[(sy as usize * s + sx as usize) * cin..][..cin];
            for pair in 0..cin / 2 {
                let lo = px[2 * pair] as i16 as u16 as u32;
                let hi = px[2 * pair + 1] as i16 as u16 as u32;
                let xb = _mm256_set1_epi32((lo | hi << 16) as i32);
                let wrow = &w.values[((tap * (cin / 2) + pair) * cout + c0) * 2..][..NB * 16];
                for (j, rj) in r.iter_mut().enumerate() {
                    // SAFETY: (j + 1) * 16 <= NB * 16 = wrow.len().
                    let wv = unsafe { _mm256_loadu_si256(wrow.as_ptr().add(j * 16) as *const __m256i) };
                    *rj = _mm256_add_epi32(*rj, _mm256_madd_epi16(xb, wv));
                }
            }
        }
        for (j, rj) in r.iter().enumerate() {
            // SAFETY: the caller passes out with at least c0 + 8 NB values.
            unsafe { _mm256_storeu_si256(out.as_mut_ptr().add(c0 + j * 8) as *mut __m256i, *rj) };
        }
    }

    #[target_feature(enable = "avx2")]
    pub unsafe fn pixel_sums(g: &ConvGeom, w: &Weights, src: &[i8], p0: usize, n: usize, acc: &mut [i32]) {
        let (s, cout) = (g.side, g.cout);
        for p in p0..p0 + n {
            let yx = (p / s, p % s);
            let out = &mut acc[(p - p0) * cout..][..cout];
            let mut c0 = 0;
            while c0 < cout {
                let nb = ((cout - c0) / 8).min(8);
                // SAFETY (all arms): AVX2 is enabled here; c0 + 8 nb <= cout = out.len().
                unsafe {
                    match nb {
                        8 => block::<8>(g, w, src, yx, c0, out),
                        7 => block::<7>(g, w, src, yx, c0, out),
                        6 => block::<6>(g, w, src, yx, c0, out),
                        5 => block::<5>(g, w, src, yx, c0, out),
                        4 => block::<4>(g, w, src, yx, c0, out),
                        3 => block::<3>(g, w, src, yx, c0, out),
                        2 => block::<2>(g, w, src, yx, c0, out),
                        _ => block::<1>(g, w, src, yx, c0, out),
                    }
                }
                c0 += 8 * nb;
            }
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use crate::kernels::nhwc::dots_int8::dots_reference;
    use crate::kernels::nhwc::padded;
    use crate::rng::Rng;

    fn geom(side: usize, cin: usize, cout: usize) -> ConvGeom {
        ConvGeom { side, cin, cout, pool: false, k: 9 * cin, k_pad: padded(9 * cin) }
    }

    #[test]
    fn equals_the_reference_dot_products_exactly() {
        if !available() {
            eprintln!("skipped: no AVX2 on this CPU");
            return;
        }
        let mut rng = Rng::new(31);
        let byte = |rng: &mut Rng| (rng.below(256) as i32 - 128) as i8;
        for (side, cin, cout) in [(5, 2, 64), (8, 2, 8), (7, 4, 72), (6, 8, 136), (3, 2, 16)] {
            let g = geom(side, cin, cout);
            let mut w = vec![0i8; cout * g.k_pad];
            for co in 0..cout {
                for k in 0..g.k {
                    w[co * g.k_pad + k] = if co == 0 { -128 } else { byte(&mut rng) };
                }
            }
            let mut src: Vec<i8> = (0..side * side * cin).map(|_| byte(&mut rng)).collect();
            src[..cin].fill(-128);
            let wt = Weights::new(&w, &g);
            // im2col rows of every pixel, then the reference.
            let n = side * side;
            let mut cols = vec![0i8; n * g.k_pad];
            for p in 0..n {
                for tap in 0..9 {
                    let (sy, sx) =
                        ((p / side) as isize + tap as isize / 3 - 1, (p % side) as isize + tap as isize % 3 - 1);
                    if sy >= 0 && sx >= 0 && (sy as usize) < side && (sx as usize) < side {
                        let px = &src[(sy as usize * side + sx as usize) * cin..][..cin];
                        cols[p * g.k_pad + tap * cin..][..cin].copy_from_slice(px);
                    }
                }
            }
            let mut want = vec![0i32; n * cout];
            dots_reference(&w, cout, &cols, n, g.k_pad, &mut want);
            // In two uneven pieces, as the engine's work items would be.
            let mut got = vec![i32::MIN; n * cout];
            let split = n / 3;
            pixel_sums(&g, &wt, &src, 0, split, &mut got[..split * cout]);
            pixel_sums(&g, &wt, &src, split, n - split, &mut got[split * cout..]);
            assert!(got == want, "side {side} cin {cin} cout {cout}: the tap kernel differs");
        }
    }

    #[test]
    fn eligibility_rules() {
        assert!(eligible(&geom(128, 2, 64)));
        assert!(!eligible(&geom(128, 3, 64)), "odd input channels");
        assert!(!eligible(&geom(128, 16, 64)), "wide inputs use the other kernels");
        assert!(!eligible(&geom(128, 2, 60)), "output channels not in whole registers");
    }
}
