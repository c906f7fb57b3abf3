//! The int8 3x3 depthwise sums for cores with 16-bit multiply-accumulates (Arm `SMLABB` /
//! `SMLATT`, the Cortex-M4/M7 DSP extension): four channels of one output pixel at a time, their
//! sums in registers across the 9 taps; a row's inner windows group by group ([`row_sums`]).
//!
//! Per tap, one word of 4 input channels and one of the tap's 4 weights, each split by `SXTB16`
//! into channels (0, 2) and (1, 3) as halfwords, then one multiply-accumulate per channel: 10
//! instructions for 4 multiply-adds, against a load, a multiply, an add and a store per
//! multiply-add for the portable row-at-a-time loop (which keeps the sums in memory). The taps
//! outside the image (padding 1) are skipped, not multiplied by zero.
//!
//! The taps are laid out group by group (\[c / 4\]\[9\]\[4\], [`grouped_index`]): a group's 9
//! weight words are one pointer's constant offsets, and the input's taps three row pointers'
//! offsets 0, c and 2c ([`super::dsp::load3`]), so that a group's addresses fit the core's
//! registers (with the taps \[9\]\[c\] the compiler kept 18 pointers, most of them on the
//! stack).
//!
//! Integer sums are exact in any order: the bits of the plain depthwise loop
//! (tests/tests/kernels_vs_reference.rs on the host, where the instructions are emulated in
//! plain Rust, [`super::dsp`]; the Cortex-M7 profile's bit-for-bit run on the board).

use super::dsp::{even, load3, odd, smlabb, smlatt};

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

/// A run of `n` output pixels off the border, one group of 4 channels at a time across the run
/// (the group's weights, bias and the run's row pointers set up once per group, not per pixel):
/// `p` is the input at the first window's top-left pixel, channel 0, rows `rs` bytes apart,
/// windows `sc` bytes apart (stride x c); `t` the grouped taps; `out` receives the run's `n` x
/// `c` sums, each starting at its channel's `bias`.
///
/// # Safety
/// Every window's 3 x 3 pixels of `c` channels lie inside the input; `t` holds 9 `c` bytes.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn run9(p: *const i8, t: *const i8, c: usize, rs: usize, sc: usize, n: usize, bias: &[i32], out: &mut [i32]) {
    assert!(out.len() >= n * c && bias.len() >= c);
    for g in 0..c / 4 {
        // SAFETY (every read and write): the caller's promise; group g reads channels 4 g ..
        // 4 g + 3 < c of each window's pixels and its own 36 tap bytes, and writes the run's
        // sums of those channels, inside `out` (asserted).
        let (mut r0, w, mut o) = unsafe { (p.add(4 * g), (t as *const u32).add(9 * g), out.as_mut_ptr().add(4 * g)) };
        let b = [bias[4 * g], bias[4 * g + 1], bias[4 * g + 2], bias[4 * g + 3]];
        let wt = |k: usize| unsafe { w.add(k).read_unaligned() };
        for _ in 0..n {
            let mut a = b;
            for (ky, r) in [r0, r0.wrapping_add(rs), r0.wrapping_add(2 * rs)].into_iter().enumerate() {
                // SAFETY: the window's row ky, inside the input (the caller's promise).
                let (x0, x1, x2) = unsafe { load3(r, c) };
                tap4(x0, wt(3 * ky), &mut a);
                tap4(x1, wt(3 * ky + 1), &mut a);
                tap4(x2, wt(3 * ky + 2), &mut a);
            }
            unsafe { (o as *mut [i32; 4]).write_unaligned(a) };
            (r0, o) = (r0.wrapping_add(sc), o.wrapping_add(c));
        }
    }
}

/// A border pixel: the `nky` x `nkx` taps inside the image, the first of them tap `k0`. `p` is
/// the input at that tap's pixel, rows `rs` bytes apart; `t` the grouped taps; `bias` and
/// `out` as for [`run9`].
///
/// # Safety
/// As [`run9`], for the taps inside the image.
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
    // The columns whose window lies inside the image: 1 ..= (si - 2) / stride (none when si < 3).
    let (lo, hi) = if rows.len() == 3 && si >= 3 { (1, ((si - 2) / stride + 1).min(so)) } else { (0, 0) };
    if lo < hi {
        let xp = x[(iy * si + lo * stride - 1) * c..].as_ptr();
        // SAFETY: windows lo..hi of row oy are inside the image (above), the taps 9 c bytes.
        unsafe { run9(xp, taps.as_ptr(), c, rs, stride * c, hi - lo, bias, &mut row[lo * c..hi * c]) };
    }
    for (ox, out) in row[..so * c].chunks_exact_mut(c).enumerate() {
        if (lo..hi).contains(&ox) {
            continue;
        }
        let cols = inside(ox, stride, si);
        let ix = ox * stride + cols.start - 1;
        let (nky, nkx) = (rows.len(), cols.len());
        let xp = x[(iy * si + ix) * c..].as_ptr();
        // SAFETY: the taps read are those inside the image (`inside`): input pixels (iy + i,
        // ix + j) for i < nky, j < nkx, all < si; tap rows.start + i, cols.start + j < 3 of
        // each group's 36 bytes; and 4-byte groups of channels below c. Slices' lengths
        // asserted above.
        unsafe { pixel_border(xp, taps.as_ptr(), c, rs, rows.start * 3 + cols.start, nky, nkx, bias, out) };
    }
}

/// The plain 3x3 depthwise sum with padding 1 of output pixel (`oy`, `ox`), channel `ch`: `x`
/// \[si\]\[si\]\[c\], `taps` \[9\]\[c\] (tap ky * 3 + kx, then channel), the taps outside the
/// image left out; without the bias (|sum| <= 9 x 128 x 128, no overflow). The reference
/// [`row_sums`] is held to, and the sum of the mobile engine's plain depthwise path.
pub fn reference_sum(
    x: &[i8],
    si: usize,
    c: usize,
    stride: usize,
    taps: &[i8],
    (oy, ox, ch): (usize, usize, usize),
) -> i32 {
    let mut sum = 0i32;
    for ky in 0..3 {
        for kx in 0..3 {
            let (iy, ix) = ((oy * stride + ky) as isize - 1, (ox * stride + kx) as isize - 1);
            if iy >= 0 && ix >= 0 && (iy as usize) < si && (ix as usize) < si {
                sum += x[(iy as usize * si + ix as usize) * c + ch] as i32 * taps[(ky * 3 + kx) * c + ch] as i32;
            }
        }
    }
    sum
}

/// Compares [`row_sums`] with the plain 3x3 depthwise sum (padding 1, the taps in the grouped
/// layout) on pseudo-random data: strides 1 and 2, odd and even sides, every output row, so
/// the inner runs and the border pixels (the boards run this at start, beside the pointwise
/// kernel's check). Returns the first mismatching (side, channels, stride).
pub fn self_check() -> Result<(), (usize, usize, usize)> {
    const SIDE: usize = 7;
    const C: usize = 8;
    let mut state = 0x2545_F491u32;
    let mut x = [0i8; SIDE * SIDE * C];
    let mut taps = [0i8; 9 * C];
    let mut grouped = [0i8; 9 * C];
    let mut row = [0i32; SIDE * C];
    for &(si, stride) in &[(SIDE, 1usize), (SIDE, 2), (6, 1), (6, 2), (3, 1), (1, 1)] {
        super::dots_int8::check_bytes(&mut state, &mut x);
        super::dots_int8::check_bytes(&mut state, &mut taps);
        for ch in 0..C {
            for k in 0..9 {
                grouped[grouped_index(k, ch)] = taps[k * C + ch];
            }
        }
        let bias: [i32; C] = core::array::from_fn(|ch| ch as i32 * 1000 - 3500);
        let so = si.div_ceil(stride);
        for oy in 0..so {
            row_sums(&x[..si * si * C], si, C, stride, &grouped, &bias, oy, so, &mut row[..so * C]);
            for ox in 0..so {
                for ch in 0..C {
                    let want = bias[ch] + reference_sum(&x, si, C, stride, &taps, (oy, ox, ch));
                    if row[ox * C + ch] != want {
                        return Err((si, C, stride));
                    }
                }
            }
        }
    }
    Ok(())
}
