//! The int8 3x3 depthwise sums for cores with 16-bit multiply-accumulates (Arm `SMLABB` /
//! `SMLATT`, the Cortex-M4/M7 DSP extension): four channels of one output pixel at a time, their
//! sums in registers across the 9 taps.
//!
//! Per tap, one word of 4 input channels and one of the tap's 4 weights, each split by `SXTB16`
//! into channels (0, 2) and (1, 3) as halfwords, then one multiply-accumulate per channel: 10
//! instructions for 4 multiply-adds, against a load, a multiply, an add and a store per
//! multiply-add for the portable row-at-a-time loop (which keeps the sums in memory). The taps
//! outside the image (padding 1) are skipped, not multiplied by zero.
//!
//! Integer sums are exact in any order: the bits of the plain depthwise loop
//! (tests/tests/kernels_vs_reference.rs on the host, where the instructions are emulated in
//! plain Rust, [`super::dsp`]; the Cortex-M7 profile's bit-for-bit run on the board).

use super::dsp::{even, odd, smlabb, smlatt};

/// The taps `k` of a 3x3 window at `start * stride - 1 + k` that fall inside `0..side`.
fn inside(start: usize, stride: usize, side: usize) -> core::ops::Range<usize> {
    let first = start * stride;
    let lo = usize::from(first == 0);
    let hi = (side + 1).saturating_sub(first).min(3);
    lo..hi.max(lo)
}

/// One output pixel's sums, 4 channels at a time, over `nky` x `nkx` taps: `p` is the input at
/// the first tap's pixel, channel 0, rows `si * c` bytes apart; `t` the first tap's weights,
/// tap rows `3 * c` apart. With `nky = nkx = 3` (every pixel off the border) the tap loops
/// unroll, each tap a load of 4 inputs and of 4 weights, 4 `SXTB16`s and 4 multiply-accumulates.
///
/// # Safety
/// Every tap's 4-byte reads, for every group of 4 of the `c` channels, lie inside the input and
/// the taps; `bias` and `out` hold `c` values.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn pixel(
    p: *const i8,
    t: *const i8,
    c: usize,
    si: usize,
    nky: usize,
    nkx: usize,
    bias: &[i32],
    out: &mut [i32],
) {
    let (x_skip, t_skip) = ((si - nkx) * c, (3 - nkx) * c);
    for ((g, o), b) in out[..c].chunks_exact_mut(4).enumerate().zip(bias[..c].chunks_exact(4)) {
        // SAFETY (every read): the caller's promise; 4 g + 3 < c.
        let (mut pp, mut tt) = unsafe { (p.add(4 * g), t.add(4 * g)) };
        let (mut a0, mut a1, mut a2, mut a3) = (b[0], b[1], b[2], b[3]);
        for _ in 0..nky {
            for _ in 0..nkx {
                let (xw, tw) = unsafe { ((pp as *const u32).read_unaligned(), (tt as *const u32).read_unaligned()) };
                let (xe, xo, te, to) = (even(xw), odd(xw), even(tw), odd(tw));
                a0 = smlabb(xe, te, a0);
                a2 = smlatt(xe, te, a2);
                a1 = smlabb(xo, to, a1);
                a3 = smlatt(xo, to, a3);
                (pp, tt) = (pp.wrapping_add(c), tt.wrapping_add(c));
            }
            (pp, tt) = (pp.wrapping_add(x_skip), tt.wrapping_add(t_skip));
        }
        o.copy_from_slice(&[a0, a1, a2, a3]);
    }
}

/// Output row `oy` of a 3x3 depthwise convolution with padding 1: `x` \[si\]\[si\]\[c\] int8,
/// `taps` \[9\]\[c\] (tap ky * 3 + kx, then channel), `row` \[so\]\[c\] receives each channel's
/// bias plus its products over the taps inside the image.
///
/// # Panics
/// If `c` is not a multiple of 4, `stride` is 0, or a slice is too short for the shapes.
#[allow(clippy::too_many_arguments)]
pub fn row_sums(
    x: &[i8],
    si: usize,
    c: usize,
    stride: usize,
    taps: &[i8],
    bias: &[i32],
    oy: usize,
    so: usize,
    row: &mut [i32],
) {
    assert!(c.is_multiple_of(4) && stride > 0 && x.len() >= si * si * c && taps.len() >= 9 * c);
    assert!(bias.len() >= c && row.len() >= so * c && (so == 0 || (so - 1) * stride < si));
    let rows = inside(oy, stride, si);
    let iy = oy * stride + rows.start - 1;
    for (ox, out) in row[..so * c].chunks_exact_mut(c).enumerate() {
        let cols = inside(ox, stride, si);
        let ix = ox * stride + cols.start - 1;
        let (nky, nkx) = (rows.len(), cols.len());
        let xp = x[(iy * si + ix) * c..].as_ptr();
        let tp = taps[(rows.start * 3 + cols.start) * c..].as_ptr();
        // SAFETY: the taps read are those inside the image (`inside`): input pixels (iy + i,
        // ix + j) for i < nky, j < nkx, all < si; tap rows.start + i, cols.start + j < 3; and
        // 4-byte groups of channels below c. Slices' lengths asserted above.
        unsafe {
            if nky == 3 && nkx == 3 {
                pixel(xp, tp, c, si, 3, 3, bias, out);
            } else {
                pixel(xp, tp, c, si, nky, nkx, bias, out);
            }
        }
    }
}
