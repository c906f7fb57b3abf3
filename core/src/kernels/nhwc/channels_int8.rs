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
    rows > 0 && rows.is_multiple_of(LANES) && k_pad.is_multiple_of(4) && k_pad <= super::MAX_K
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
    /// For a 3x3 conv of 2 input channels ([`first_direct_eligible`]), the weights regrouped for
    /// [`conv_first_direct`]: `[3 tap rows][2 groups][rows][4]`, group 0 holding the row's
    /// k-values (kx 0, c 0), (0, 1), (1, 0), (1, 1) and group 1 two zeros then (2, 0), (2, 1);
    /// empty for other layers.
    pub first_taps: Vec<i8>,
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
        Weights { rows, k_pad, values, offset_sums, k_used, first_taps: Vec::new() }
    }

    /// [`Weights::new`] for a 3x3 conv of `cin` inputs (its `[rows][k_pad]` weights), with
    /// [`Weights::first_taps`] filled where the layer is [`first_direct_eligible`].
    pub fn for_conv(w: &[i8], cin: usize, rows: usize, k_pad: usize) -> Weights {
        let mut wl = Weights::new(w, rows, k_pad);
        if first_direct_eligible(cin, rows, k_pad) {
            wl.first_taps = vec![0i8; 3 * 2 * rows * 4];
            for ky in 0..3 {
                for r in 0..rows {
                    let tap = |kx: usize, c: usize| w[r * k_pad + (ky * 3 + kx) * 2 + c];
                    let g0 = [tap(0, 0), tap(0, 1), tap(1, 0), tap(1, 1)];
                    let g1 = [0, 0, tap(2, 0), tap(2, 1)];
                    for (h, g) in [g0, g1].into_iter().enumerate() {
                        wl.first_taps[((ky * 2 + h) * rows + r) * 4..][..4].copy_from_slice(&g);
                    }
                }
            }
        }
        wl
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

/// Input channels [`conv_pixels_direct`] is built for (the widths HomographyNet's presets and
/// the bundled wide model use; each is its own compiled kernel, so a tap's 12 pixels are
/// constant offsets from one address).
pub const DIRECT_CIN: [usize; 5] = [32, 64, 96, 128, 192];

/// Whether [`conv_pixels_direct`] runs a 3x3 conv of `cin` inputs and `rows` outputs.
pub fn direct_eligible(cin: usize, rows: usize, k_pad: usize) -> bool {
    eligible(rows, k_pad) && DIRECT_CIN.contains(&cin) && k_pad == 9 * cin
}

/// The sums of a 3x3 same conv read straight from its NHWC input, without an im2col copy:
/// output pixels `first .. first + count`, numbered row by row over the `side` x `side` image,
/// into `out[(i - first) * rows + r]`. `src` is side x side x `cin`, every value in 0..=127 (a
/// ReLU's output: no offset path). Interior pixels run in tiles of up to 12 pixels of one row,
/// each tap's inputs at constant offsets from one address; taps above the first row or below
/// the last are skipped (their inputs are the zero padding); the two border columns' pixels are
/// gathered as im2col rows on the stack and computed four at a time. The same sums as [`dots_after_relu`] on im2col rows
/// (tests/tests/infer.rs and the test below).
///
/// # Panics
/// If the kernel is not [`available`], the layer not [`direct_eligible`] or the slices short.
pub fn conv_pixels_direct(
    wl: &Weights,
    src: &[i8],
    side: usize,
    cin: usize,
    first: usize,
    count: usize,
    out: &mut [i32],
) {
    assert!(available(), "channels_int8 needs AVX-512 VNNI");
    assert!(direct_eligible(cin, wl.rows, wl.k_pad) && src.len() >= side * side * cin);
    assert!(first + count <= side * side && out.len() >= count * wl.rows);
    debug_assert!(src[..side * side * cin].iter().all(|&v| v >= 0), "conv_pixels_direct: a negative input");
    let rows = wl.rows;
    // The border pixels met so far (at most BORDER_BATCH), computed together.
    let mut border = BorderBatch::new();
    let mut i = first;
    while i < first + count {
        let (y, x) = (i / side, i % side);
        let end = (first + count).min((y + 1) * side);
        // The interior of this row's part: x in lo..hi.
        let (lo, hi) = (x.max(1), (end - y * side).min(side - 1));
        if x == 0 {
            border.push(wl, src, side, cin, y, 0, i - first, out);
        }
        if lo < hi {
            let o = &mut out[(y * side + lo - first) * rows..(y * side + hi - first) * rows];
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the features are available (asserted); pixels lo..hi of row y and their taps
            // (columns lo - 1 ..= hi, rows y - 1 ..= y + 1 where they exist) lie inside `src`;
            // `o` holds (hi - lo) * rows values.
            unsafe {
                match cin {
                    32 => vnni::direct_run::<32>(wl, src, side, y, lo, hi, o),
                    64 => vnni::direct_run::<64>(wl, src, side, y, lo, hi, o),
                    96 => vnni::direct_run::<96>(wl, src, side, y, lo, hi, o),
                    128 => vnni::direct_run::<128>(wl, src, side, y, lo, hi, o),
                    _ => vnni::direct_run::<192>(wl, src, side, y, lo, hi, o),
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            let _ = o; // unreachable: `available()` is false there (asserted above)
        }
        if end == (y + 1) * side && side > 1 {
            border.push(wl, src, side, cin, y, side - 1, end - 1 - first, out);
        }
        i = end;
    }
    border.flush(wl, out);
}

/// Border pixels [`conv_pixels_direct`] computes together.
const BORDER_BATCH: usize = 4;

/// Output channels whose batched border sums fit [`BorderBatch::flush`]'s stack buffer.
const BORDER_ROWS: usize = 256;

/// Border-column pixels of [`conv_pixels_direct`], gathered as im2col rows on the stack and
/// computed [`BORDER_BATCH`] at a time (one tile of 4 pixels instead of 4 tiles of one, which
/// read the layer's weights once each).
struct BorderBatch {
    cols: [i8; BORDER_BATCH * 9 * 192],
    /// Each gathered pixel's index in the caller's `out`.
    at: [usize; BORDER_BATCH],
    n: usize,
}

impl BorderBatch {
    fn new() -> BorderBatch {
        BorderBatch { cols: [0; BORDER_BATCH * 9 * 192], at: [0; BORDER_BATCH], n: 0 }
    }

    /// Gathers pixel (y, x) whose sums go to `out[at * rows..]`; computes the batch when full.
    #[allow(clippy::too_many_arguments)]
    fn push(
        &mut self,
        wl: &Weights,
        src: &[i8],
        side: usize,
        cin: usize,
        y: usize,
        x: usize,
        at: usize,
        out: &mut [i32],
    ) {
        let row = &mut self.cols[self.n * wl.k_pad..][..wl.k_pad];
        row.fill(0);
        for ky in 0..3 {
            for kx in 0..3 {
                let (sy, sx) = (y as isize + ky as isize - 1, x as isize + kx as isize - 1);
                if sy >= 0 && sx >= 0 && (sy as usize) < side && (sx as usize) < side {
                    row[(ky * 3 + kx) * cin..][..cin]
                        .copy_from_slice(&src[(sy as usize * side + sx as usize) * cin..][..cin]);
                }
            }
        }
        self.at[self.n] = at;
        self.n += 1;
        if self.n == BORDER_BATCH {
            self.flush(wl, out);
        }
    }

    /// Computes the gathered pixels into their places in `out`.
    fn flush(&mut self, wl: &Weights, out: &mut [i32]) {
        let (rows, kp, n) = (wl.rows, wl.k_pad, self.n);
        if rows <= BORDER_ROWS {
            let mut sums = [0i32; BORDER_BATCH * BORDER_ROWS];
            dots_after_relu(wl, &self.cols[..n * kp], n, &mut sums[..n * rows]);
            for p in 0..n {
                out[self.at[p] * rows..][..rows].copy_from_slice(&sums[p * rows..][..rows]);
            }
        } else {
            // Wider layers than the stack buffer: one pixel at a time, straight into `out`.
            for p in 0..n {
                dots_after_relu(wl, &self.cols[p * kp..][..kp], 1, &mut out[self.at[p] * rows..][..rows]);
            }
        }
        self.n = 0;
    }
}

/// Whether [`conv_first_direct`] runs a 3x3 conv of `cin` inputs and `rows` outputs: the first
/// layer's 2 channels (k 18, padded to 32).
pub fn first_direct_eligible(cin: usize, rows: usize, k_pad: usize) -> bool {
    eligible(rows, k_pad) && cin == 2 && k_pad == super::padded(18)
}

/// The first layer's sums (a 3x3 same conv of 2 input channels of any sign, the quantised
/// image) read straight from its NHWC input, without an im2col copy: output pixels `first ..
/// first + count` into `out[(i - first) * rows + r]`, as [`conv_pixels_direct`] numbers them.
/// A tap row's three pixels are 6 contiguous bytes, read as two overlapping groups of four
/// (bytes 0-3 and 2-5, the second's first two weights zero: [`Weights::first_taps`]), each
/// offset by 128 like [`dots_any_sign`]. Interior pixels (not in the first or last row or
/// column) run in tiles of up to 12 pixels; the border pixels go through a one-pixel im2col row.
/// The same sums as [`dots_any_sign`] on im2col rows (the test below, tests/tests/infer.rs).
///
/// # Panics
/// If the kernel is not [`available`], `wl` has no [`Weights::first_taps`] or the slices are
/// short.
pub fn conv_first_direct(wl: &Weights, src: &[i8], side: usize, first: usize, count: usize, out: &mut [i32]) {
    assert!(available(), "channels_int8 needs AVX-512 VNNI");
    assert!(wl.first_taps.len() == 3 * 2 * wl.rows * 4 && src.len() >= side * side * 2);
    assert!(first + count <= side * side && out.len() >= count * wl.rows);
    let rows = wl.rows;
    let mut i = first;
    while i < first + count {
        let (y, x) = (i / side, i % side);
        let end = (first + count).min((y + 1) * side);
        let o = &mut out[(i - first) * rows..(end - first) * rows];
        // Columns x..xe of row y: border pixels x..lo, interior lo..hi, border hi..xe (the first
        // and last rows are all border).
        let xe = end - y * side;
        let (lo, hi) = if y > 0 && y + 1 < side {
            let lo = x.max(1).min(xe);
            (lo, xe.min(side - 1).max(lo))
        } else {
            (xe, xe)
        };
        for run in [x..lo, hi..xe] {
            first_border_pixels(wl, src, side, y, run.clone(), &mut o[(run.start - x) * rows..(run.end - x) * rows]);
        }
        if lo < hi {
            let o = &mut o[(lo - x) * rows..(hi - x) * rows];
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the features are available (asserted); pixels lo..hi of row y are interior
            // (1 <= lo, hi <= side - 1, 1 <= y <= side - 2), so their taps lie inside `src`;
            // `o` holds (hi - lo) * rows values.
            unsafe {
                vnni::first_run(wl, src, side, y, lo, hi, o)
            }
            #[cfg(not(target_arch = "x86_64"))]
            let _ = o; // unreachable: `available()` is false there (asserted above)
        }
        i = end;
    }
}

/// Pixels `xs` of row y of the first layer through im2col rows on the stack, 16 at a time (the
/// border pixels: the first and last rows, the first and last columns).
fn first_border_pixels(wl: &Weights, src: &[i8], side: usize, y: usize, xs: core::ops::Range<usize>, out: &mut [i32]) {
    const PIXELS: usize = 16;
    let mut cols = [0i8; PIXELS * 32];
    let rows = wl.rows;
    let mut x0 = xs.start;
    while x0 < xs.end {
        let n = (xs.end - x0).min(PIXELS);
        for (p, row) in cols.chunks_exact_mut(32).take(n).enumerate() {
            row.fill(0);
            for ky in 0..3 {
                for kx in 0..3 {
                    let (sy, sx) = (y as isize + ky as isize - 1, (x0 + p) as isize + kx as isize - 1);
                    if sy >= 0 && sx >= 0 && (sy as usize) < side && (sx as usize) < side {
                        row[(ky * 3 + kx) * 2..][..2]
                            .copy_from_slice(&src[(sy as usize * side + sx as usize) * 2..][..2]);
                    }
                }
            }
        }
        dots_any_sign(wl, &cols[..n * 32], n, &mut out[(x0 - xs.start) * rows..][..n * rows]);
        x0 += n;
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

    /// The direct kernel's tile: pixels x0 .. x0 + P of output row y (all interior: x0 >= 1,
    /// x0 + P <= side - 1) x channels r0 .. r0 + 16 V, into `out` at pixel 0 = x0.
    ///
    /// # Safety
    /// AVX-512 F/BW/VNNI present; `src` holds side x side x CIN; the pixels interior as said;
    /// `out` holds P * rows values; r0 + 16 V <= rows.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn direct_tile<const P: usize, const V: usize, const CIN: usize>(
        wl: &Weights,
        src: &[i8],
        side: usize,
        y: usize,
        x0: usize,
        r0: usize,
        out: &mut [i32],
    ) {
        let rows = wl.rows;
        let mut acc = [[_mm512_setzero_si512(); V]; P];
        // SAFETY (whole body): every offset is inside the slices, as the caller guarantees.
        unsafe {
            for ky in 0..3 {
                let sy = y + ky;
                if sy == 0 || sy > side {
                    continue; // the tap row is the zero padding
                }
                for kx in 0..3 {
                    let base = src.as_ptr().add(((sy - 1) * side + x0 + kx - 1) * CIN);
                    let wt = wl.values.as_ptr().add(((ky * 3 + kx) * (CIN / 4) * rows + r0) * 4);
                    for j in 0..CIN / 4 {
                        let wk = wt.add(j * rows * 4);
                        let mut wv = [_mm512_setzero_si512(); V];
                        for (v, r) in wv.iter_mut().enumerate() {
                            *r = _mm512_loadu_si512(wk.add(64 * v) as *const _);
                        }
                        for (p, a) in acc.iter_mut().enumerate() {
                            let b = _mm512_set1_epi32((base.add(p * CIN + 4 * j) as *const i32).read_unaligned());
                            for (av, w) in a.iter_mut().zip(&wv) {
                                *av = _mm512_dpbusd_epi32(*av, b, *w);
                            }
                        }
                    }
                }
            }
            for (p, a) in acc.iter().enumerate() {
                for (v, &av) in a.iter().enumerate() {
                    _mm512_storeu_si512(out.as_mut_ptr().add(p * rows + r0 + LANES * v) as *mut _, av);
                }
            }
        }
    }

    /// Every channel block of the direct tile.
    ///
    /// # Safety
    /// As [`direct_tile`], for all `rows` channels.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    unsafe fn direct_pixels<const P: usize, const CIN: usize>(
        wl: &Weights,
        src: &[i8],
        side: usize,
        y: usize,
        x0: usize,
        out: &mut [i32],
    ) {
        let mut r0 = 0;
        // SAFETY: r0 + 32 (or 16) <= rows in each call; the pixels as the caller guarantees.
        unsafe {
            while r0 + 2 * LANES <= wl.rows {
                direct_tile::<P, 2, CIN>(wl, src, side, y, x0, r0, out);
                r0 += 2 * LANES;
            }
            if r0 < wl.rows {
                direct_tile::<P, 1, CIN>(wl, src, side, y, x0, r0, out);
            }
        }
    }

    /// Interior pixels lo .. hi of output row y, into `out` (pixel lo first).
    ///
    /// # Safety
    /// AVX-512 F/BW/VNNI present; 1 <= lo <= hi <= side - 1; `src` side x side x CIN; `out`
    /// (hi - lo) * rows values.
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub unsafe fn direct_run<const CIN: usize>(
        wl: &Weights,
        src: &[i8],
        side: usize,
        y: usize,
        lo: usize,
        hi: usize,
        out: &mut [i32],
    ) {
        let rows = wl.rows;
        let mut x = lo;
        // SAFETY: each call covers interior pixels x .. x + P <= hi.
        unsafe {
            while x + 12 <= hi {
                direct_pixels::<12, CIN>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
                x += 12;
            }
            if x + 8 <= hi {
                direct_pixels::<8, CIN>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
                x += 8;
            }
            if x + 4 <= hi {
                direct_pixels::<4, CIN>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
                x += 4;
            }
            if x + 2 <= hi {
                direct_pixels::<2, CIN>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
                x += 2;
            }
            while x < hi {
                direct_pixels::<1, CIN>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
                x += 1;
            }
        }
    }

    /// The first-layer tile: interior pixels x0 .. x0 + P of output row y x channels
    /// r0 .. r0 + 16 V, into `out` at pixel 0 = x0; the input offset by 128.
    ///
    /// # Safety
    /// AVX-512 F/BW/VNNI present; `src` holds side x side x 2; 1 <= y <= side - 2, x0 >= 1,
    /// x0 + P <= side - 1; `out` holds P * rows values; r0 + 16 V <= rows.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn first_tile<const P: usize, const V: usize>(
        wl: &Weights,
        src: &[i8],
        side: usize,
        y: usize,
        x0: usize,
        r0: usize,
        out: &mut [i32],
    ) {
        let rows = wl.rows;
        let mut acc = [[_mm512_setzero_si512(); V]; P];
        // SAFETY (whole body): every offset is inside the slices, as the caller guarantees.
        unsafe {
            for ky in 0..3 {
                let base = src.as_ptr().add(((y + ky - 1) * side + x0 - 1) * 2);
                for h in 0..2 {
                    let wk = wl.first_taps.as_ptr().add(((ky * 2 + h) * rows + r0) * 4);
                    let mut wv = [_mm512_setzero_si512(); V];
                    for (v, r) in wv.iter_mut().enumerate() {
                        *r = _mm512_loadu_si512(wk.add(64 * v) as *const _);
                    }
                    for (p, a) in acc.iter_mut().enumerate() {
                        let four = (base.add(p * 2 + 2 * h) as *const i32).read_unaligned() ^ 0x8080_8080u32 as i32;
                        let b = _mm512_set1_epi32(four);
                        for (av, w) in a.iter_mut().zip(&wv) {
                            *av = _mm512_dpbusd_epi32(*av, b, *w);
                        }
                    }
                }
            }
            for (p, a) in acc.iter().enumerate() {
                for (v, &av) in a.iter().enumerate() {
                    let ch = r0 + LANES * v;
                    let sums = _mm512_loadu_si512(wl.offset_sums.as_ptr().add(ch) as *const _);
                    _mm512_storeu_si512(out.as_mut_ptr().add(p * rows + ch) as *mut _, _mm512_sub_epi32(av, sums));
                }
            }
        }
    }

    /// Every channel block of the first-layer tile.
    ///
    /// # Safety
    /// As [`first_tile`], for all `rows` channels.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    unsafe fn first_pixels<const P: usize>(
        wl: &Weights,
        src: &[i8],
        side: usize,
        y: usize,
        x0: usize,
        out: &mut [i32],
    ) {
        let mut r0 = 0;
        // SAFETY: r0 + 32 (or 16) <= rows in each call; the pixels as the caller guarantees.
        unsafe {
            while r0 + 2 * LANES <= wl.rows {
                first_tile::<P, 2>(wl, src, side, y, x0, r0, out);
                r0 += 2 * LANES;
            }
            if r0 < wl.rows {
                first_tile::<P, 1>(wl, src, side, y, x0, r0, out);
            }
        }
    }

    /// Interior pixels lo .. hi of output row y of the first layer, into `out` (pixel lo first).
    ///
    /// # Safety
    /// AVX-512 F/BW/VNNI present; 1 <= y <= side - 2; 1 <= lo <= hi <= side - 1; `src`
    /// side x side x 2; `out` (hi - lo) * rows values; `wl.first_taps` filled.
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub unsafe fn first_run(wl: &Weights, src: &[i8], side: usize, y: usize, lo: usize, hi: usize, out: &mut [i32]) {
        let rows = wl.rows;
        let mut x = lo;
        // SAFETY: each call covers interior pixels x .. x + P <= hi.
        unsafe {
            if rows.is_multiple_of(4 * LANES) {
                // 64 channels per tile: each broadcast feeds four registers.
                while x + 6 <= hi {
                    let mut r0 = 0;
                    while r0 < rows {
                        first_tile::<6, 4>(wl, src, side, y, x, r0, &mut out[(x - lo) * rows..]);
                        r0 += 4 * LANES;
                    }
                    x += 6;
                }
            }
            while x + 12 <= hi {
                first_pixels::<12>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
                x += 12;
            }
            if x + 8 <= hi {
                first_pixels::<8>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
                x += 8;
            }
            if x + 4 <= hi {
                first_pixels::<4>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
                x += 4;
            }
            if x + 2 <= hi {
                first_pixels::<2>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
                x += 2;
            }
            while x < hi {
                first_pixels::<1>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
                x += 1;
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
            if c0 + 2 <= cols {
                pixels::<2, OFFSET>(wl, x, c0, out);
                c0 += 2;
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
        if crate::kernels::skipped("equals_the_reference_exactly", available(), "AVX-512 VNNI") {
            return;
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

    /// The direct kernel against the reference on im2col rows: every pixel range (row parts,
    /// whole rows, the border columns, single pixels), each specialised input width, one and two
    /// channel registers.
    #[test]
    fn the_direct_kernel_equals_the_reference_on_im2col_rows() {
        if crate::kernels::skipped("the_direct_kernel_equals_the_reference_on_im2col_rows", available(), "AVX-512 VNNI")
        {
            return;
        }
        let mut rng = Rng::new(3);
        for &(side, cin, rows) in &[(5, 32, 16), (14, 64, 32), (3, 96, 48), (17, 128, 16), (4, 192, 32), (1, 32, 16)] {
            let k = 9 * cin;
            let src: Vec<i8> = (0..side * side * cin).map(|_| rng.below(128) as i8).collect();
            let w: Vec<i8> = (0..rows * k).map(|_| (rng.below(255) as i32 - 127) as i8).collect();
            let wl = Weights::new(&w, rows, k);
            // im2col of every pixel
            let mut cols = vec![0i8; side * side * k];
            for y in 0..side {
                for x in 0..side {
                    for t in 0..9 {
                        let (sy, sx) = (y as isize + (t / 3) as isize - 1, x as isize + (t % 3) as isize - 1);
                        if sy >= 0 && sx >= 0 && (sy as usize) < side && (sx as usize) < side {
                            cols[(y * side + x) * k + t * cin..][..cin]
                                .copy_from_slice(&src[(sy as usize * side + sx as usize) * cin..][..cin]);
                        }
                    }
                }
            }
            let mut want = vec![0i32; side * side * rows];
            dots_reference(&w, rows, &cols, side * side, k, &mut want);
            let n = side * side;
            for (first, count) in
                [(0, n), (0, side), (1, side.min(n - 1)), (side / 2, n - side / 2), (n - 1, 1), (0, 1)]
            {
                if count == 0 {
                    continue;
                }
                let mut got = vec![i32::MIN; count * rows];
                conv_pixels_direct(&wl, &src, side, cin, first, count, &mut got);
                assert_eq!(
                    got,
                    want[first * rows..(first + count) * rows],
                    "side {side} cin {cin} rows {rows} pixels {first}+{count}"
                );
            }
        }
        assert!(direct_eligible(64, 64, 576) && !direct_eligible(2, 64, 32) && !direct_eligible(48, 64, 448));
    }

    /// The first layer's direct kernel against the reference on im2col rows of inputs of both
    /// signs (-128 included): every pixel range, the border rows and columns, tiny images, one
    /// and two channel registers.
    #[test]
    fn the_first_layer_kernel_equals_the_reference_on_im2col_rows() {
        if crate::kernels::skipped(
            "the_first_layer_kernel_equals_the_reference_on_im2col_rows",
            available(),
            "AVX-512 VNNI",
        ) {
            return;
        }
        let mut rng = Rng::new(5);
        for &(side, rows) in &[(16, 64), (29, 32), (3, 16), (2, 48), (1, 16), (40, 16)] {
            let (k, kp) = (18, 32);
            let src: Vec<i8> = (0..side * side * 2).map(|_| (rng.below(256) as i32 - 128) as i8).collect();
            let mut w = vec![0i8; rows * kp];
            for r in 0..rows {
                for i in 0..k {
                    w[r * kp + i] = (rng.below(255) as i32 - 127) as i8;
                }
            }
            let wl = Weights::for_conv(&w, 2, rows, kp);
            let mut cols = vec![0i8; side * side * kp];
            for y in 0..side {
                for x in 0..side {
                    for t in 0..9 {
                        let (sy, sx) = (y as isize + (t / 3) as isize - 1, x as isize + (t % 3) as isize - 1);
                        if sy >= 0 && sx >= 0 && (sy as usize) < side && (sx as usize) < side {
                            cols[(y * side + x) * kp + t * 2..][..2]
                                .copy_from_slice(&src[(sy as usize * side + sx as usize) * 2..][..2]);
                        }
                    }
                }
            }
            let n = side * side;
            let mut want = vec![0i32; n * rows];
            dots_reference(&w, rows, &cols, n, kp, &mut want);
            for (first, count) in [
                (0, n),
                (0, side),
                (side + 1, n.saturating_sub(side + 1).min(2 * side)),
                (n / 2, n - n / 2),
                (n - 1, 1),
                (0, 1),
                (side, side.min(n - side)),
            ] {
                if count == 0 || first + count > n {
                    continue;
                }
                let mut got = vec![i32::MIN; count * rows];
                conv_first_direct(&wl, &src, side, first, count, &mut got);
                assert_eq!(
                    got,
                    want[first * rows..(first + count) * rows],
                    "side {side} rows {rows} pixels {first}+{count}"
                );
            }
        }
        assert!(
            first_direct_eligible(2, 64, 32) && !first_direct_eligible(3, 64, 32) && !first_direct_eligible(2, 8, 32)
        );
        assert!(Weights::for_conv(&[0; 64 * 576], 64, 64, 576).first_taps.is_empty());
    }

    #[test]
    fn eligibility() {
        assert!(eligible(16, 32) && eligible(128, 1152));
        assert!(!eligible(8, 32) && !eligible(24, 32) && !eligible(0, 32) && !eligible(16, 30));
    }
}
