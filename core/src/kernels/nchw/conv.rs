//! Fast 2-d convolution as GEMM, parallel over samples (forward) and over fixed chunks of samples
//! (backward). Same contract as `reference::conv2d_forward` / `conv2d_backward`.
//!
//! - Forward: 3x3 same convs with 16+ channels and rows of 16 or a multiple of 32 pixels by Winograd
//!   F(2x2, 3x3) on AVX-512F (`winograd`; `HOMNET_NO_WINOGRAD` turns it off); otherwise
//!   y_n[M, P] = W[M, K] * im2col(x_n)[K, P]. With a SIMD kernel the im2col operand is
//!   packed straight from the image (`im2col::Im2colB`); otherwise it is materialised and the
//!   portable GEMM runs.
//! - Weight gradient: dW[M, K] += dY_n[M, P] * im2col(x_n)^T[P, K]: where the forward pass is
//!   Winograd (and M is a multiple of 4), in its transformed domain
//!   (`winograd::transformed_weight_grad`: the chunks' dU summed, then folded into dW once);
//!   else for "same" convolutions with rows of whole AVX-512 registers read straight from the
//!   image (`weight_grad`); otherwise as a GEMM on `im2col::Im2colTB`.
//! - Input gradient: for "same" convolutions (stride 1, odd kernel, pad = (k-1)/2) it is itself a
//!   convolution of dY with the flipped, transposed kernel, run by the forward path (Winograd
//!   included); otherwise dcol = W^T dY followed by `col2im`.
//!
//! Determinism: every output sample is computed by one task from its own inputs; the weight and
//! bias gradients are summed per chunk of `BWD_CHUNK` samples (a constant) and the chunk partials
//! added in chunk order, so the bits do not depend on the thread count.

use super::gemm::{sgemm, sgemm_packed};
use super::im2col::{col2im, im2col, Im2colB, Im2colTB};
use super::{weight_grad, winograd, ConvShape, GradOut};
use crate::buffers::Scratch;
use crate::kernels::par;
use std::prelude::v1::*;

/// Samples per backward chunk (one weight-gradient partial each).
pub const BWD_CHUNK: usize = 4;
/// Output pixels per task when a single sample's GEMM is split across threads: about an eighth
/// of the image, a multiple of every micro-kernel's width (16, 48), at most 384. A function of
/// the shape only; any split gives the same bits anyway (see `gemm`).
fn fwd_cols_per_task(pixels: usize) -> usize {
    (pixels / 8).next_multiple_of(48).clamp(48, 384)
}

fn is_pointwise(s: &ConvShape) -> bool {
    s.kh == 1 && s.kw == 1 && s.stride == 1 && s.pad == 0
}

/// Stride 1, odd square-or-rectangular kernel, pad (k-1)/2 on both axes: output size = input size.
fn is_same(s: &ConvShape) -> bool {
    s.stride == 1 && s.kh % 2 == 1 && s.kw % 2 == 1 && s.pad == (s.kh - 1) / 2 && s.pad == (s.kw - 1) / 2
}

/// Makes sure `col` holds at least `len` floats (only the portable fallback needs it).
fn ensure(col: &mut Scratch, len: usize) {
    if col.len() < len {
        *col = Scratch::new(len);
    }
}

/// out[M, P] (+)= W[M, K] * im2col(x)[K, P] for one sample.
fn conv_gemm(
    s: &ConvShape,
    x: &[f32],
    w: &[f32],
    out: &mut [f32],
    accumulate: bool,
    col: &mut Scratch,
    cols_per_task: usize,
) {
    let (k, p) = (s.k(), s.pixels());
    if is_pointwise(s) {
        super::gemm::sgemm_par_cols(s.m, p, k, w, k, 1, x, p, 1, out, p, accumulate, cols_per_task);
        return;
    }
    let src = Im2colB::new(s, x);
    if sgemm_packed(s.m, p, k, w, k, 1, &src, out, p, accumulate, cols_per_task) {
        return;
    }
    ensure(col, k * p);
    im2col(s, x, col);
    super::gemm::sgemm_par_cols(s.m, p, k, w, k, 1, col, p, 1, out, p, accumulate, cols_per_task);
}

/// dW[M, K] (+)= dY[M, P] * im2col(x)^T[P, K] for one sample.
fn conv_weight_grad(s: &ConvShape, x: &[f32], dy: &[f32], dw: &mut [f32], accumulate: bool, col: &mut Scratch) {
    let (k, p) = (s.k(), s.pixels());
    if is_pointwise(s) {
        sgemm(s.m, k, p, dy, p, 1, x, 1, p, dw, k, accumulate);
        return;
    }
    if weight_grad::eligible(s) {
        weight_grad::weight_grad(s, x, dy, dw, accumulate);
        return;
    }
    let src = Im2colTB::new(s, x);
    if sgemm_packed(s.m, k, p, dy, p, 1, &src, dw, k, accumulate, usize::MAX) {
        return;
    }
    ensure(col, k * p);
    im2col(s, x, col);
    sgemm(s.m, k, p, dy, p, 1, col, 1, p, dw, k, accumulate);
}

/// y [N, M, OH, OW] = conv(x [N, C, H, W], w [M, C, KH, KW]) + b.
pub fn conv2d_forward(s: &ConvShape, x: &[f32], w: &[f32], b: Option<&[f32]>, y: &mut [f32]) {
    let in_len = s.c * s.h * s.w;
    let out_len = s.m * s.pixels();
    assert!(x.len() == s.n * in_len && w.len() == s.m * s.k() && y.len() == s.n * out_len);
    if s.n == 1 {
        // One sample (inference): parallelise the GEMM over fixed blocks of output pixels.
        conv_gemm(s, x, w, y, false, &mut Scratch::new(0), fwd_cols_per_task(s.pixels()));
        add_bias(s.pixels(), b, y);
        return;
    }
    let route = Route::new(s, w);
    par::for_each_chunk_mut_init(
        y,
        out_len,
        || Scratch::new(0),
        |col, n, yn| {
            route.run(s, &x[n * in_len..(n + 1) * in_len], w, yn, false, col);
            add_bias(s.pixels(), b, yn);
        },
    );
}

/// How a batch's per-sample convolutions run: Winograd with its transformed weights (computed
/// once per call), or the GEMM.
enum Route {
    Winograd(winograd::Weights),
    Gemm,
}

impl Route {
    /// Winograd where `winograd::eligible` (with `w`, [M, C, KH, KW], transformed), else GEMM.
    fn new(s: &ConvShape, w: &[f32]) -> Route {
        let one = ConvShape { n: 1, ..*s };
        if winograd::eligible(&one) {
            Route::Winograd(winograd::Weights::new(&one, w))
        } else {
            Route::Gemm
        }
    }

    /// out[M, P] (+)= conv(x, w) for one sample, in one task.
    fn run(&self, s: &ConvShape, x: &[f32], w: &[f32], out: &mut [f32], accumulate: bool, col: &mut Scratch) {
        match self {
            Route::Winograd(u) => winograd::conv(&ConvShape { n: 1, ..*s }, u, x, out, accumulate, col),
            Route::Gemm => conv_gemm(s, x, w, out, accumulate, col, usize::MAX),
        }
    }
}

/// The single-sample convolution that is a same conv's input gradient: dY [M, OH, OW] in, dX
/// [C, H, W] out.
fn input_grad_shape(s: &ConvShape) -> ConvShape {
    ConvShape { n: 1, c: s.m, h: s.oh, w: s.ow, m: s.c, ..*s }
}

/// True if `s`'s weight gradient is computed in the Winograd domain.
fn transformed_weight_grad(s: &ConvShape) -> bool {
    winograd::weight_grad_eligible(&ConvShape { n: 1, ..*s })
}

/// The kernel the trainer runs for `s`'s forward pass, or with `input_grad` its input gradient:
/// `"winograd"` or `"gemm"` (for the bench's kernel report; [`weight_grad_route`] for the third
/// product).
pub fn route_name(s: &ConvShape, input_grad: bool) -> &'static str {
    let t = match input_grad {
        false => ConvShape { n: 1, ..*s },
        true if is_same(s) => input_grad_shape(s),
        true => return "gemm",
    };
    if winograd::eligible(&t) {
        "winograd"
    } else {
        "gemm"
    }
}

/// The kernel of `s`'s weight gradient: `"winograd"`, `"direct"` (`weight_grad`) or `"gemm"`.
pub fn weight_grad_route(s: &ConvShape) -> &'static str {
    if transformed_weight_grad(s) {
        "winograd"
    } else if weight_grad::eligible(s) {
        "direct"
    } else {
        "gemm"
    }
}

fn add_bias(p: usize, b: Option<&[f32]>, y: &mut [f32]) {
    if let Some(b) = b {
        for (row, &bm) in y.chunks_exact_mut(p).zip(b) {
            row.iter_mut().for_each(|v| *v += bm);
        }
    }
}

/// The kernel of the input-gradient convolution of a "same" conv: wt[c, m, ky, kx] =
/// w[m, c, kh-1-ky, kw-1-kx].
fn flip_transpose(s: &ConvShape, w: &[f32]) -> Vec<f32> {
    let mut wt = vec![0.0f32; w.len()];
    for m in 0..s.m {
        for c in 0..s.c {
            for ky in 0..s.kh {
                for kx in 0..s.kw {
                    wt[((c * s.m + m) * s.kh + ky) * s.kw + kx] =
                        w[((m * s.c + c) * s.kh + (s.kh - 1 - ky)) * s.kw + (s.kw - 1 - kx)];
                }
            }
        }
    }
    wt
}

/// Gradients of `conv2d_forward`: dx += dL/dx (or dx = dL/dx with `GradOut::Overwrite`), if
/// asked; dw += dL/dw; db += dL/db, if asked.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_backward(
    s: &ConvShape,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    dx: Option<GradOut<&mut [f32]>>,
    dw: &mut [f32],
    db: Option<&mut [f32]>,
) {
    let (k, p) = (s.k(), s.pixels());
    let in_len = s.c * s.h * s.w;
    let out_len = s.m * p;
    assert!(x.len() == s.n * in_len && w.len() == s.m * k && dy.len() == s.n * out_len && dw.len() == s.m * k);
    let chunks = s.n.div_ceil(BWD_CHUNK);
    // partials[ci] = [dw partial (M*K; for the Winograd route the transformed dU, M*C*16, folded
    // into dW once, after the chunks are summed) | db partial (M)]
    let one = ConvShape { n: 1, ..*s };
    let transformed = transformed_weight_grad(s);
    let wlen = if transformed { s.m * s.c * 16 } else { s.m * k };
    let part_len = wlen + s.m;
    let mut partials = vec![0.0f32; chunks * part_len];
    // The input gradient of a same conv is the conv of dY with this kernel, [C, M, KH, KW].
    let same = is_same(s);
    let wt = if same && dx.is_some() { flip_transpose(s, w) } else { Vec::new() };
    let overwrite = dx.as_ref().is_some_and(|d| d.is_overwrite());
    let ts = input_grad_shape(s);
    let dgrad = if same && dx.is_some() { Route::new(&ts, &wt) } else { Route::Gemm };

    let work = |col: &mut Scratch, ci: usize, part: &mut [f32], mut dxc: Option<&mut [f32]>| {
        let (dwp, dbp) = part.split_at_mut(wlen);
        for (j, n) in (ci * BWD_CHUNK..((ci + 1) * BWD_CHUNK).min(s.n)).enumerate() {
            let xn = &x[n * in_len..(n + 1) * in_len];
            let dyn_ = &dy[n * out_len..(n + 1) * out_len];
            if transformed {
                winograd::transformed_weight_grad(&one, xn, dyn_, dwp, j > 0, col);
            } else {
                conv_weight_grad(s, xn, dyn_, dwp, j > 0, col);
            }
            for (m, row) in dyn_.chunks_exact(p).enumerate() {
                dbp[m] += sum_f32(row);
            }
            if let Some(dxc) = dxc.as_deref_mut() {
                let dxn = &mut dxc[j * in_len..(j + 1) * in_len];
                if same {
                    dgrad.run(&ts, dyn_, &wt, dxn, !overwrite, col);
                } else if is_pointwise(s) {
                    // dx[C, P] += W^T[C, M] * dY[M, P]
                    sgemm(k, p, s.m, w, 1, k, dyn_, p, 1, dxn, p, !overwrite);
                } else {
                    // dcol[K, P] = W^T[K, M] * dY[M, P], then scatter back.
                    ensure(col, k * p);
                    sgemm(k, p, s.m, w, 1, k, dyn_, p, 1, col, p, false);
                    if overwrite {
                        dxn.fill(0.0);
                    }
                    col2im(s, col, dxn);
                }
            }
        }
    };
    let init = || Scratch::new(0);
    match dx {
        Some(dx) => {
            let dx = dx.into_inner();
            assert!(dx.len() == s.n * in_len);
            let dx_chunks: Vec<&mut [f32]> = dx.chunks_mut(BWD_CHUNK * in_len).collect();
            let mut jobs: Vec<(&mut [f32], &mut [f32])> = partials.chunks_mut(part_len).zip(dx_chunks).collect();
            par::for_each_chunk_mut_init(&mut jobs, 1, init, |col, ci, job| {
                let (part, dxc) = &mut job[0];
                work(col, ci, part, Some(dxc));
            });
        }
        None => par::for_each_chunk_mut_init(&mut partials, part_len, init, |col, ci, part| work(col, ci, part, None)),
    }
    // Reduce in chunk order (fixed), then accumulate into the caller's buffers.
    let mut total = vec![0.0f32; part_len];
    for part in partials.chunks_exact(part_len) {
        for (t, v) in total.iter_mut().zip(part) {
            *t += *v;
        }
    }
    if transformed {
        winograd::fold_weight_grad(s, &total[..wlen], dw);
    } else {
        for (d, t) in dw.iter_mut().zip(&total[..wlen]) {
            *d += *t;
        }
    }
    if let Some(db) = db {
        for (d, t) in db.iter_mut().zip(&total[wlen..]) {
            *d += *t;
        }
    }
}

/// Sum with 16 independent f32 lanes combined in f64: fixed order, vectorisable.
pub fn sum_f32(v: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 16];
    let mut it = v.chunks_exact(16);
    for c in &mut it {
        for (l, x) in lanes.iter_mut().zip(c) {
            *l += *x;
        }
    }
    let mut total: f64 = it.remainder().iter().map(|&x| x as f64).sum();
    for l in lanes {
        total += l as f64;
    }
    total as f32
}
