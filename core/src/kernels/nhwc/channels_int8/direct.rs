//! The channel kernel's 3x3 convs read straight from an NHWC input, without an im2col copy: any
//! layer after the first ([`conv_pixels_direct`], inputs after a ReLU) and the first layer's 2
//! signed channels ([`conv_first_direct`]). Border pixels go through small im2col rows on the
//! stack and the entry points over rows in `mod.rs`.

#[cfg(target_arch = "x86_64")]
use super::vnni;
use super::{available, dots_after_relu, dots_any_sign, eligible, Weights};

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
    eligible(rows, k_pad) && cin == 2 && k_pad == crate::kernels::nhwc::padded(18)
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
