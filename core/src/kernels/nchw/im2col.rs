//! Lowering convolution to GEMM. For one sample x [C, H, W], `im2col` writes the matrix
//! col [K = C*KH*KW, P = OH*OW] with col[(c, ky, kx), (oy, ox)] = x[c, oy*s+ky-p, ox*s+kx-p]
//! (0 in the padding), so that y = W[M, K] * col. `col2im` is its adjoint: dx += col^T-scatter.

use super::ConvShape;
use crate::kernels::simd::packed::PackB;
use std::prelude::v1::*;

/// The range of output coordinates o in 0..out for which o*stride + tap - pad lies in 0..size.
#[inline]
fn valid_range(out: usize, size: usize, stride: usize, tap: usize, pad: usize) -> (usize, usize) {
    // o*stride + tap >= pad  <=>  o >= ceil((pad - tap) / stride)
    let lo = if tap >= pad { 0 } else { (pad - tap).div_ceil(stride) };
    // o*stride + tap - pad <= size - 1  <=>  o <= (size - 1 + pad - tap) / stride
    let hi = if size + pad > tap { ((size - 1 + pad - tap) / stride + 1).min(out) } else { 0 };
    (lo.min(hi), hi)
}

/// Fills `col` ([K, P], row-major) from one sample `x` ([C, H, W]).
pub fn im2col(s: &ConvShape, x: &[f32], col: &mut [f32]) {
    let p = s.pixels();
    debug_assert!(x.len() >= s.c * s.h * s.w && col.len() >= s.k() * p);
    for c in 0..s.c {
        let plane = &x[c * s.h * s.w..(c + 1) * s.h * s.w];
        for ky in 0..s.kh {
            let (y0, y1) = valid_range(s.oh, s.h, s.stride, ky, s.pad);
            for kx in 0..s.kw {
                let (x0, x1) = valid_range(s.ow, s.w, s.stride, kx, s.pad);
                let row = &mut col[((c * s.kh + ky) * s.kw + kx) * p..][..p];
                row[..y0 * s.ow].fill(0.0);
                row[y1 * s.ow..].fill(0.0);
                for oy in y0..y1 {
                    let iy = oy * s.stride + ky - s.pad;
                    let dst = &mut row[oy * s.ow..(oy + 1) * s.ow];
                    dst[..x0].fill(0.0);
                    dst[x1..].fill(0.0);
                    let src = &plane[iy * s.w..(iy + 1) * s.w];
                    if s.stride == 1 {
                        let ix0 = x0 + kx - s.pad;
                        dst[x0..x1].copy_from_slice(&src[ix0..ix0 + (x1 - x0)]);
                    } else {
                        for ox in x0..x1 {
                            dst[ox] = src[ox * s.stride + kx - s.pad];
                        }
                    }
                }
            }
        }
    }
}

/// dx ([C, H, W], one sample) += the scatter of `col` ([K, P]): the adjoint of `im2col`.
pub fn col2im(s: &ConvShape, col: &[f32], dx: &mut [f32]) {
    let p = s.pixels();
    debug_assert!(dx.len() >= s.c * s.h * s.w && col.len() >= s.k() * p);
    for c in 0..s.c {
        let plane = &mut dx[c * s.h * s.w..(c + 1) * s.h * s.w];
        for ky in 0..s.kh {
            let (y0, y1) = valid_range(s.oh, s.h, s.stride, ky, s.pad);
            for kx in 0..s.kw {
                let (x0, x1) = valid_range(s.ow, s.w, s.stride, kx, s.pad);
                let row = &col[((c * s.kh + ky) * s.kw + kx) * p..][..p];
                for oy in y0..y1 {
                    let iy = oy * s.stride + ky - s.pad;
                    let src = &row[oy * s.ow..(oy + 1) * s.ow];
                    let dst = &mut plane[iy * s.w..(iy + 1) * s.w];
                    for ox in x0..x1 {
                        dst[ox * s.stride + kx - s.pad] += src[ox];
                    }
                }
            }
        }
    }
}

/// A kernel tap (c, ky, kx): one row of the im2col matrix, stepped without divisions.
#[derive(Clone, Copy)]
struct Tap {
    c: usize,
    ky: usize,
    kx: usize,
}

impl Tap {
    fn of(s: &ConvShape, kk: usize) -> Tap {
        let taps = s.kh * s.kw;
        let r = kk % taps;
        Tap { c: kk / taps, ky: r / s.kw, kx: r % s.kw }
    }

    fn next(&mut self, s: &ConvShape) {
        self.kx += 1;
        if self.kx == s.kw {
            self.kx = 0;
            self.ky += 1;
            if self.ky == s.kh {
                self.ky = 0;
                self.c += 1;
            }
        }
    }
}

/// Writes im2col row `tap` for `len` output pixels starting at (oy, ox) (row-major, wrapping to
/// the next output row) of one sample `x` into `dst[i * stride]`, i in 0..len. `xr[kx]` is the
/// range of output columns whose tap kx lands inside the image (see `column_ranges`).
#[allow(clippy::too_many_arguments)]
#[inline]
fn im2col_run(
    s: &ConvShape,
    x: &[f32],
    xr: &[(usize, usize)],
    tap: Tap,
    mut oy: usize,
    mut ox: usize,
    len: usize,
    dst: &mut [f32],
    stride: usize,
) {
    let plane = &x[tap.c * s.h * s.w..(tap.c + 1) * s.h * s.w];
    let (x0, x1) = xr[tap.kx];
    let mut i = 0;
    while i < len {
        let run = (s.ow - ox).min(len - i);
        let iy = (oy * s.stride + tap.ky) as isize - s.pad as isize;
        // Valid outputs of this run: o in [max(x0, ox), min(x1, ox + run)).
        let lo = x0.max(ox).min(ox + run) - ox;
        let hi = x1.min(ox + run).max(ox + lo) - ox;
        let (lo, hi) = if iy < 0 || iy >= s.h as isize { (run, run) } else { (lo, hi) };
        let out = &mut dst[i * stride..];
        for t in 0..lo {
            out[t * stride] = 0.0;
        }
        if hi > lo {
            let row = &plane[iy as usize * s.w..(iy as usize + 1) * s.w];
            let first = (ox + lo) * s.stride + tap.kx - s.pad;
            if s.stride == 1 && stride == 1 {
                copy_short(&mut out[lo..hi], &row[first..first + (hi - lo)]);
            } else {
                for t in lo..hi {
                    out[t * stride] = row[first + (t - lo) * s.stride];
                }
            }
        }
        for t in hi..run {
            out[t * stride] = 0.0;
        }
        i += run;
        ox += run;
        if ox == s.ow {
            ox = 0;
            oy += 1;
        }
    }
}

/// Valid output-column ranges per kernel column (computed once: they cost divisions).
fn column_ranges(s: &ConvShape) -> Vec<(usize, usize)> {
    (0..s.kw).map(|kx| valid_range(s.ow, s.w, s.stride, kx, s.pad)).collect()
}

/// The im2col matrix of one sample as a GEMM operand B [K, P] that packs itself straight from
/// the image: im2col fused into packing, nothing materialised.
pub struct Im2colB<'a> {
    s: &'a ConvShape,
    x: &'a [f32],
    xr: Vec<(usize, usize)>,
}

impl<'a> Im2colB<'a> {
    /// `x`: one sample [C, H, W] of the convolution `s`.
    pub fn new(s: &'a ConvShape, x: &'a [f32]) -> Im2colB<'a> {
        Im2colB { s, x, xr: column_ranges(s) }
    }
}

impl PackB for Im2colB<'_> {
    fn pack(&self, p0: usize, kc: usize, j0: usize, cols: usize, nr: usize, dst: &mut [f32]) {
        let s = self.s;
        let (oy, ox) = (j0 / s.ow, j0 % s.ow);
        let mut tap = Tap::of(s, p0);
        // Fast path: stride 1 and all `cols` pixels in one output row, so each tap reads one
        // contiguous run of the input when it is inside the image.
        let one_row = s.stride == 1 && ox + cols <= s.ow;
        for p in 0..kc {
            let d = &mut dst[p * nr..(p + 1) * nr];
            let (iy, ix) = (oy + tap.ky, ox + tap.kx);
            if one_row && iy >= s.pad && iy - s.pad < s.h && ix >= s.pad && ix - s.pad + cols <= s.w {
                let start = (tap.c * s.h + iy - s.pad) * s.w + ix - s.pad;
                copy_short(&mut d[..cols], &self.x[start..start + cols]);
            } else {
                im2col_run(s, self.x, &self.xr, tap, oy, ox, cols, d, 1);
            }
            d[cols..].fill(0.0);
            tap.next(s);
        }
    }
}

/// Copies a short run with inline 8-wide moves (a `copy_from_slice` of a run-time length calls
/// `memmove`, which costs more than the copy at these sizes: measured 8% of a conv).
#[inline(always)]
fn copy_short(dst: &mut [f32], src: &[f32]) {
    let mut d = dst.chunks_exact_mut(8);
    let mut s = src.chunks_exact(8);
    for (dc, sc) in (&mut d).zip(&mut s) {
        let v: [f32; 8] = sc.try_into().expect("8-chunk");
        dc.copy_from_slice(&v);
    }
    for (x, y) in d.into_remainder().iter_mut().zip(s.remainder()) {
        *x = *y;
    }
}

/// The transposed im2col matrix of one sample, B [P, K] (for the weight gradient dW = dY col^T),
/// packed straight from the image.
pub struct Im2colTB<'a> {
    s: &'a ConvShape,
    x: &'a [f32],
    xr: Vec<(usize, usize)>,
}

impl<'a> Im2colTB<'a> {
    /// `x`: one sample [C, H, W] of the convolution `s`.
    pub fn new(s: &'a ConvShape, x: &'a [f32]) -> Im2colTB<'a> {
        Im2colTB { s, x, xr: column_ranges(s) }
    }
}

impl PackB for Im2colTB<'_> {
    fn pack(&self, p0: usize, kc: usize, j0: usize, cols: usize, nr: usize, dst: &mut [f32]) {
        // One im2col row (tap) at a time, stored with stride nr. (Measured against a
        // pixel-by-pixel gather with precomputed tap offsets: this is about 5% faster on conv2.)
        let (oy, ox) = (p0 / self.s.ow, p0 % self.s.ow);
        let mut tap = Tap::of(self.s, j0);
        for jj in 0..nr {
            if jj < cols {
                im2col_run(self.s, self.x, &self.xr, tap, oy, ox, kc, &mut dst[jj..], nr);
                tap.next(self.s);
            } else {
                for p in 0..kc {
                    dst[p * nr + jj] = 0.0;
                }
            }
        }
    }
}
