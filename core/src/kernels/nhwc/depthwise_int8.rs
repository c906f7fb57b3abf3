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
//! The taps are laid out group by group (\[c / 4\]\[9\]\[4\], [`grouped_index`]): a group's 9
//! weight words are one pointer's constant offsets, and the input's taps three row pointers'
//! offsets 0, c and 2c, so that a group's addresses fit the core's registers (with the taps
//! \[9\]\[c\] the compiler kept 18 pointers, most of them on the stack).
//!
//! Integer sums are exact in any order: the bits of the plain depthwise loop
//! (tests/tests/kernels_vs_reference.rs on the host, where the instructions are emulated in
//! plain Rust, [`super::dsp`]; the Cortex-M7 profile's bit-for-bit run on the board).

use super::dsp::{even, odd, smlabb, smlatt};

/// Where tap `k` (ky * 3 + kx) of channel `ch` lies in the grouped layout \[c / 4\]\[9\]\[4\]
/// that [`row_sums`] reads (`c` a multiple of 4).
#[inline]
pub fn grouped_index(k: usize, ch: usize) -> usize {
    (ch / 4) * 36 + k * 4 + ch % 4
}

/// The taps `k` of a 3x3 window at `start * stride - 1 + k` that fall inside `0..side`.
fn inside(start: usize, stride: usize, side: usize) -> core::ops::Range<usize> {
    let first = start * stride;
    let lo = usize::from(first == 0);
    let hi = (side + 1).saturating_sub(first).min(3);
    lo..hi.max(lo)
}

/// One tap's 4 products into the 4 sums: `xw` 4 input channels, `tw` their 4 weights.
#[inline(always)]
fn tap4(xw: u32, tw: u32, a: &mut [i32; 4]) {
    let (xe, te) = (even(xw), even(tw));
    a[0] = smlabb(xe, te, a[0]);
    a[2] = smlatt(xe, te, a[2]);
    let (xo, to) = (odd(xw), odd(tw));
    a[1] = smlabb(xo, to, a[1]);
    a[3] = smlatt(xo, to, a[3]);
}

/// An output pixel off the border: all 9 taps. `p` is the input at the window's top-left
/// pixel, channel 0, rows `rs` bytes apart; `t` the grouped taps; `out` receives the `c` sums,
/// each starting at its channel's `bias`.
///
/// # Safety
/// The window's 3 x 3 pixels of `c` channels lie inside the input; `t` holds 9 `c` bytes.
#[inline(always)]
unsafe fn pixel9(p: *const i8, t: *const i8, c: usize, rs: usize, bias: &[i32], out: &mut [i32]) {
    // SAFETY (every read): the caller's promise; group g reads channels 4 g .. 4 g + 3 < c of
    // the window's pixels and its own 36 tap bytes.
    let (mut r0, mut r1, mut r2) = (p, unsafe { p.add(rs) }, unsafe { p.add(2 * rs) });
    let mut w = t as *const u32;
    let rd = |q: *const i8| unsafe { (q as *const u32).read_unaligned() };
    for (o, b) in out[..c].chunks_exact_mut(4).zip(bias[..c].chunks_exact(4)) {
        let mut a = [b[0], b[1], b[2], b[3]];
        let wt = |k: usize| unsafe { w.add(k).read_unaligned() };
        tap4(rd(r0), wt(0), &mut a);
        tap4(rd(r0.wrapping_add(c)), wt(1), &mut a);
        tap4(rd(r0.wrapping_add(2 * c)), wt(2), &mut a);
        tap4(rd(r1), wt(3), &mut a);
        tap4(rd(r1.wrapping_add(c)), wt(4), &mut a);
        tap4(rd(r1.wrapping_add(2 * c)), wt(5), &mut a);
        tap4(rd(r2), wt(6), &mut a);
        tap4(rd(r2.wrapping_add(c)), wt(7), &mut a);
        tap4(rd(r2.wrapping_add(2 * c)), wt(8), &mut a);
        o.copy_from_slice(&a);
        (r0, r1, r2, w) = (r0.wrapping_add(4), r1.wrapping_add(4), r2.wrapping_add(4), w.wrapping_add(9));
    }
}

/// A border pixel: the `nky` x `nkx` taps inside the image, the first of them tap `k0`. `p` is
/// the input at that tap's pixel, rows `rs` bytes apart; `t` the grouped taps; `bias` and
/// `out` as for [`pixel9`].
///
/// # Safety
/// As [`pixel9`], for the taps inside the image.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn pixel_border(
    p: *const i8,
    t: *const i8,
    c: usize,
    rs: usize,
    k0: usize,
    nky: usize,
    nkx: usize,
    bias: &[i32],
    out: &mut [i32],
) {
    for (g, (o, b)) in out[..c].chunks_exact_mut(4).zip(bias[..c].chunks_exact(4)).enumerate() {
        let mut a = [b[0], b[1], b[2], b[3]];
        for i in 0..nky {
            for j in 0..nkx {
                // SAFETY: the caller's promise: pixel (i, j) of the window inside the image,
                // tap k0 + 3 i + j < 9, channels 4 g .. 4 g + 3 < c.
                let (xw, tw) = unsafe {
                    (
                        (p.add(i * rs + j * c + 4 * g) as *const u32).read_unaligned(),
                        (t.add(36 * g + 4 * (k0 + 3 * i + j)) as *const u32).read_unaligned(),
                    )
                };
                tap4(xw, tw, &mut a);
            }
        }
        o.copy_from_slice(&a);
    }
}

/// Output row `oy` of a 3x3 depthwise convolution with padding 1: `x` \[si\]\[si\]\[c\] int8,
/// `taps` the grouped layout \[c / 4\]\[9\]\[4\] ([`grouped_index`]), `row` \[so\]\[c\] receives
/// each channel's bias plus its products over the taps inside the image.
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
    let rs = si * c;
    for (ox, out) in row[..so * c].chunks_exact_mut(c).enumerate() {
        let cols = inside(ox, stride, si);
        let ix = ox * stride + cols.start - 1;
        let (nky, nkx) = (rows.len(), cols.len());
        let xp = x[(iy * si + ix) * c..].as_ptr();
        // SAFETY: the taps read are those inside the image (`inside`): input pixels (iy + i,
        // ix + j) for i < nky, j < nkx, all < si; tap rows.start + i, cols.start + j < 3 of
        // each group's 36 bytes; and 4-byte groups of channels below c. Slices' lengths
        // asserted above.
        unsafe {
            if nky == 3 && nkx == 3 {
                pixel9(xp, taps.as_ptr(), c, rs, bias, out);
            } else {
                pixel_border(xp, taps.as_ptr(), c, rs, rows.start * 3 + cols.start, nky, nkx, bias, out);
            }
        }
    }
}
