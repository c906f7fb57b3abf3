//! Fast 2-d convolution: im2col + GEMM, parallel over samples (forward) and over fixed chunks of
//! samples (backward). Same contract as `reference::conv2d_forward` / `conv2d_backward`.
//!
//! Determinism: every output sample is computed by one task from its own inputs; the weight and
//! bias gradients are summed per chunk of `BWD_CHUNK` samples (a constant) and the chunk partials
//! are added in chunk order, so the bits do not depend on the thread count.

use super::gemm::{sgemm, sgemm_par_cols};
use super::im2col::{col2im, im2col};
use super::{par, ConvShape};
use crate::pool::Scratch;
use std::prelude::v1::*;

/// Samples per backward chunk (one weight-gradient partial each).
pub const BWD_CHUNK: usize = 4;

fn is_pointwise(s: &ConvShape) -> bool {
    s.kh == 1 && s.kw == 1 && s.stride == 1 && s.pad == 0
}

/// y [N, M, OH, OW] = conv(x [N, C, H, W], w [M, C, KH, KW]) + b.
pub fn conv2d_forward(s: &ConvShape, x: &[f32], w: &[f32], b: Option<&[f32]>, y: &mut [f32]) {
    let (k, p) = (s.k(), s.pixels());
    let in_len = s.c * s.h * s.w;
    let out_len = s.m * p;
    assert!(x.len() == s.n * in_len && w.len() == s.m * k && y.len() == s.n * out_len);
    let scratch_len = if is_pointwise(s) { 0 } else { k * p };
    if s.n == 1 {
        // One sample (inference): parallelise the GEMM over fixed blocks of output pixels.
        let mut col = Scratch::new(scratch_len);
        let colv: &[f32] = if is_pointwise(s) {
            x
        } else {
            im2col(s, x, &mut col);
            &col
        };
        sgemm_par_cols(
            s.m,
            p,
            k,
            w,
            k,
            1,
            colv,
            p,
            1,
            y,
            p,
            false,
            FWD_COLS_PER_TASK,
        );
        add_bias(p, b, y);
        return;
    }
    par::for_each_chunk_mut_init(
        y,
        out_len,
        || Scratch::new(scratch_len),
        |col, n, yn| {
            let xn = &x[n * in_len..(n + 1) * in_len];
            let colv: &[f32] = if is_pointwise(s) {
                xn
            } else {
                im2col(s, xn, col);
                col
            };
            sgemm(s.m, p, k, w, k, 1, colv, p, 1, yn, p, false);
            add_bias(p, b, yn);
        },
    );
}

/// Output pixels per task when a single sample's GEMM is split across threads.
const FWD_COLS_PER_TASK: usize = 48 * 8;

fn add_bias(p: usize, b: Option<&[f32]>, y: &mut [f32]) {
    if let Some(b) = b {
        for (row, &bm) in y.chunks_exact_mut(p).zip(b) {
            row.iter_mut().for_each(|v| *v += bm);
        }
    }
}

/// Gradients of `conv2d_forward`, accumulated: dx += dL/dx (if asked), dw += dL/dw,
/// db += dL/db (if asked).
#[allow(clippy::too_many_arguments)]
pub fn conv2d_backward(
    s: &ConvShape,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    dx: Option<&mut [f32]>,
    dw: &mut [f32],
    db: Option<&mut [f32]>,
) {
    let (k, p) = (s.k(), s.pixels());
    let in_len = s.c * s.h * s.w;
    let out_len = s.m * p;
    assert!(
        x.len() == s.n * in_len
            && w.len() == s.m * k
            && dy.len() == s.n * out_len
            && dw.len() == s.m * k
    );
    let chunks = s.n.div_ceil(BWD_CHUNK);
    // partials[ci] = [dw partial (M*K) | db partial (M)]
    let part_len = s.m * k + s.m;
    let mut partials = vec![0.0f32; chunks * part_len];
    let scratch_len = k * p;

    let work = |col: &mut Scratch, ci: usize, part: &mut [f32], mut dxc: Option<&mut [f32]>| {
        let (dwp, dbp) = part.split_at_mut(s.m * k);
        for (j, n) in (ci * BWD_CHUNK..((ci + 1) * BWD_CHUNK).min(s.n)).enumerate() {
            let xn = &x[n * in_len..(n + 1) * in_len];
            let dyn_ = &dy[n * out_len..(n + 1) * out_len];
            let colv: &[f32] = if is_pointwise(s) {
                xn
            } else {
                im2col(s, xn, col);
                col
            };
            // dW[M, K] += dY[M, P] * col^T[P, K]
            sgemm(s.m, k, p, dyn_, p, 1, colv, 1, p, dwp, k, j > 0);
            for (m, row) in dyn_.chunks_exact(p).enumerate() {
                dbp[m] += sum_f32(row);
            }
            if let Some(dxc) = dxc.as_deref_mut() {
                let dxn = &mut dxc[j * in_len..(j + 1) * in_len];
                if is_pointwise(s) {
                    // dx[C, P] += W^T[C, M] * dY[M, P]
                    sgemm(k, p, s.m, w, 1, k, dyn_, p, 1, dxn, p, true);
                } else {
                    // dcol[K, P] = W^T[K, M] * dY[M, P], then scatter back.
                    sgemm(k, p, s.m, w, 1, k, dyn_, p, 1, col, p, false);
                    col2im(s, col, dxn);
                }
            }
        }
    };
    let init = || Scratch::new(if is_pointwise(s) { 0 } else { scratch_len });
    match dx {
        Some(dx) => {
            assert!(dx.len() == s.n * in_len);
            let dx_chunks: Vec<&mut [f32]> = dx.chunks_mut(BWD_CHUNK * in_len).collect();
            let mut jobs: Vec<(&mut [f32], &mut [f32])> =
                partials.chunks_mut(part_len).zip(dx_chunks).collect();
            par::for_each_chunk_mut_init(&mut jobs, 1, init, |col, ci, job| {
                let (part, dxc) = &mut job[0];
                work(col, ci, part, Some(dxc));
            });
        }
        None => par::for_each_chunk_mut_init(&mut partials, part_len, init, |col, ci, part| {
            work(col, ci, part, None)
        }),
    }
    // Reduce in chunk order (fixed), then accumulate into the caller's buffers.
    let mut total = vec![0.0f32; part_len];
    for part in partials.chunks_exact(part_len) {
        for (t, v) in total.iter_mut().zip(part) {
            *t += *v;
        }
    }
    for (d, t) in dw.iter_mut().zip(&total[..s.m * k]) {
        *d += *t;
    }
    if let Some(db) = db {
        for (d, t) in db.iter_mut().zip(&total[s.m * k..]) {
            *d += *t;
        }
    }
}

/// Sum with 16 independent f32 lanes combined pairwise in f64: fixed order, vectorisable.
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
