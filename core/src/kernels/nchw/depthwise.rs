//! Fast depthwise convolution (one filter per channel), parallel over planes. Same contract as
//! `reference::depthwise_forward` / `depthwise_backward`: w is [C, 1, KH, KW], `s.m == s.c`.
//!
//! Each output row is the bias plus, tap by tap, a weight times a run of one input row: for
//! stride 1 the run is contiguous and the loop vectorises; the columns a tap reads from the
//! zero padding are cut off the run instead of tested per pixel. The sums run in a fixed order
//! (bias, then the taps row by row), so the bits do not depend on the thread count.

use super::{ConvShape, GradOut};
use crate::kernels::par;
use std::prelude::v1::*;

/// Output columns `ox` whose tap `k` (0-based, along one axis) reads an input inside `0..len`:
/// `ox * stride + k - pad` in range.
#[inline]
fn valid_outputs(k: usize, pad: usize, stride: usize, len: usize, out: usize) -> core::ops::Range<usize> {
    let lo = if k >= pad { 0 } else { (pad - k).div_ceil(stride) };
    // Largest ox with ox * stride + k - pad <= len - 1.
    let hi = if len + pad < k + 1 { 0 } else { ((len - 1 + pad - k) / stride + 1).min(out) };
    lo..hi.max(lo)
}

/// Lanes of the weight gradient's partial sums: a row's products go to lane `j % LANES`, so the
/// loop vectorises (one sum in order would not), and the order stays fixed.
const LANES: usize = 8;

/// acc[j % LANES] += g[j] * x[j] for the row.
#[inline]
fn lanes_dot(acc: &mut [f32; LANES], g: &[f32], x: &[f32]) {
    let mut gc = g.chunks_exact(LANES);
    let mut xc = x.chunks_exact(LANES);
    for (a, b) in (&mut gc).zip(&mut xc) {
        for i in 0..LANES {
            acc[i] += a[i] * b[i];
        }
    }
    for (i, (a, b)) in gc.remainder().iter().zip(xc.remainder()).enumerate() {
        acc[i] += a * b;
    }
}

/// acc[j % LANES] += g[j] * x_j for the row, `x` an iterator over the row's strided inputs.
#[inline]
fn lanes_dot_iter<'a>(acc: &mut [f32; LANES], g: &[f32], mut x: impl Iterator<Item = &'a f32>) {
    let mut gc = g.chunks_exact(LANES);
    for a in &mut gc {
        for (i, &ai) in a.iter().enumerate() {
            acc[i] += ai * x.next().copied().unwrap_or(0.0);
        }
    }
    for (i, (a, b)) in gc.remainder().iter().zip(x).enumerate() {
        acc[i] += a * b;
    }
}

/// The lanes summed in a fixed order.
#[inline]
fn reduce(acc: &[f32; LANES]) -> f32 {
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// y = depthwise(x, w) + b (module docs).
pub fn depthwise_forward(s: &ConvShape, x: &[f32], w: &[f32], b: Option<&[f32]>, y: &mut [f32]) {
    assert!(s.m == s.c, "depthwise: one output channel per input channel");
    let (plane_in, plane_out, taps) = (s.h * s.w, s.oh * s.ow, s.kh * s.kw);
    assert!(x.len() == s.n * s.c * plane_in && y.len() == s.n * s.c * plane_out && w.len() == s.c * taps);
    par::for_each_chunk_mut(y, plane_out, |p, yp| {
        let c = p % s.c;
        let xp = &x[p * plane_in..(p + 1) * plane_in];
        let wc = &w[c * taps..(c + 1) * taps];
        yp.fill(b.map_or(0.0, |b| b[c]));
        for oy in 0..s.oh {
            let yr = &mut yp[oy * s.ow..(oy + 1) * s.ow];
            for ky in 0..s.kh {
                let iy = (oy * s.stride + ky) as isize - s.pad as isize;
                if iy < 0 || iy >= s.h as isize {
                    continue;
                }
                let xr = &xp[iy as usize * s.w..(iy as usize + 1) * s.w];
                for kx in 0..s.kw {
                    let wk = wc[ky * s.kw + kx];
                    let cols = valid_outputs(kx, s.pad, s.stride, s.w, s.ow);
                    if cols.is_empty() {
                        continue;
                    }
                    let first = cols.start * s.stride + kx - s.pad;
                    if s.stride == 1 {
                        let n = cols.len();
                        for (o, &v) in yr[cols].iter_mut().zip(&xr[first..first + n]) {
                            *o += wk * v;
                        }
                    } else {
                        let n = cols.len();
                        let xs = xr[first..first + (n - 1) * s.stride + 1].iter().step_by(s.stride);
                        for (o, &v) in yr[cols].iter_mut().zip(xs) {
                            *o += wk * v;
                        }
                    }
                }
            }
        }
    });
}

/// Gradients of `depthwise_forward`: dx (if given) += or = dL/dx, dw += dL/dw, db (if given)
/// += dL/db.
pub fn depthwise_backward(
    s: &ConvShape,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    dx: Option<GradOut<&mut [f32]>>,
    dw: &mut [f32],
    db: Option<&mut [f32]>,
) {
    assert!(s.m == s.c, "depthwise: one output channel per input channel");
    let (plane_in, plane_out, taps) = (s.h * s.w, s.oh * s.ow, s.kh * s.kw);
    assert!(x.len() == s.n * s.c * plane_in && dy.len() == s.n * s.c * plane_out);
    assert!(w.len() == s.c * taps && dw.len() == s.c * taps);
    if let Some(db) = db {
        assert!(db.len() == s.c);
        par::for_each_chunk_mut(db, 1, |c, d| {
            let mut acc = 0.0f32;
            for n in 0..s.n {
                acc += dy[(n * s.c + c) * plane_out..(n * s.c + c + 1) * plane_out].iter().sum::<f32>();
            }
            d[0] += acc;
        });
    }
    // dw[c, ky, kx] = sum over n, oy and the valid ox of dy[n, c, oy, ox] x[n, c, iy, ix].
    par::for_each_chunk_mut(dw, taps, |c, dwc| {
        for ky in 0..s.kh {
            for kx in 0..s.kw {
                let cols = valid_outputs(kx, s.pad, s.stride, s.w, s.ow);
                if cols.is_empty() {
                    continue;
                }
                let first = cols.start * s.stride + kx - s.pad;
                let mut acc = [0.0f32; LANES];
                for n in 0..s.n {
                    let p = n * s.c + c;
                    let (xp, gp) = (&x[p * plane_in..(p + 1) * plane_in], &dy[p * plane_out..(p + 1) * plane_out]);
                    for oy in 0..s.oh {
                        let iy = (oy * s.stride + ky) as isize - s.pad as isize;
                        if iy < 0 || iy >= s.h as isize {
                            continue;
                        }
                        let xr = &xp[iy as usize * s.w..(iy as usize + 1) * s.w];
                        let gr = &gp[oy * s.ow..(oy + 1) * s.ow];
                        if s.stride == 1 {
                            lanes_dot(&mut acc, &gr[cols.clone()], &xr[first..first + cols.len()]);
                        } else {
                            let n = cols.len();
                            let xs = xr[first..first + (n - 1) * s.stride + 1].iter().step_by(s.stride);
                            lanes_dot_iter(&mut acc, &gr[cols.clone()], xs);
                        }
                    }
                }
                dwc[ky * s.kw + kx] += reduce(&acc);
            }
        }
    });
    if let Some(dx) = dx {
        let overwrite = dx.is_overwrite();
        let dx = dx.into_inner();
        assert!(dx.len() == x.len());
        par::for_each_chunk_mut(dx, plane_in, |p, dxp| {
            if overwrite {
                dxp.fill(0.0);
            }
            let c = p % s.c;
            let (wc, gp) = (&w[c * taps..(c + 1) * taps], &dy[p * plane_out..(p + 1) * plane_out]);
            for oy in 0..s.oh {
                let gr = &gp[oy * s.ow..(oy + 1) * s.ow];
                for ky in 0..s.kh {
                    let iy = (oy * s.stride + ky) as isize - s.pad as isize;
                    if iy < 0 || iy >= s.h as isize {
                        continue;
                    }
                    let dr = &mut dxp[iy as usize * s.w..(iy as usize + 1) * s.w];
                    for kx in 0..s.kw {
                        let wk = wc[ky * s.kw + kx];
                        let cols = valid_outputs(kx, s.pad, s.stride, s.w, s.ow);
                        if cols.is_empty() {
                            continue;
                        }
                        let first = cols.start * s.stride + kx - s.pad;
                        if s.stride == 1 {
                            let n = cols.len();
                            for (d, &g) in dr[first..first + n].iter_mut().zip(&gr[cols]) {
                                *d += wk * g;
                            }
                        } else {
                            let n = cols.len();
                            let ds = dr[first..first + (n - 1) * s.stride + 1].iter_mut().step_by(s.stride);
                            for (d, &g) in ds.zip(&gr[cols]) {
                                *d += wk * g;
                            }
                        }
                    }
                }
            }
        });
    }
}
