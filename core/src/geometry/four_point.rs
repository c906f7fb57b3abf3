//! The 4-point parameterisation and the exact 4-correspondence solve (the equivalent of
//! OpenCV's `getPerspectiveTransform`).

// `!(x > t)` rather than `x <= t` throughout: a NaN fails every such check, as it must.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::{Corners, Homography, Offsets, Point};
use crate::error::{Error, Result};
use std::prelude::v1::*;

/// The corners of the square patch of side `size` at (x, y): (x, y), (x+size, y),
/// (x+size, y+size), (x, y+size).
pub fn patch_corners(x: f64, y: f64, size: f64) -> Corners {
    [[x, y], [x + size, y], [x + size, y + size], [x, y + size]]
}

fn cross(o: Point, a: Point, b: Point) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Fails if any coordinate is non-finite or any three of the four points are (nearly)
/// collinear — which includes two coincident points. "Nearly": the triangle's doubled area is
/// below 1e-9 of the squared extent of the points.
pub fn check_quad(op: &'static str, what: &str, q: &Corners) -> Result<()> {
    if q.iter().flatten().any(|v| !v.is_finite()) {
        return Err(Error::Degenerate { op, detail: format!("{what} has non-finite coordinates {q:?}") });
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in q {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    if !(extent > 0.0) {
        return Err(Error::Degenerate { op, detail: format!("{what}: all four points coincide at {:?}", q[0]) });
    }
    for (i, j, k) in [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)] {
        if cross(q[i], q[j], q[k]).abs() <= 1e-9 * extent * extent {
            return Err(Error::Degenerate {
                op,
                detail: format!(
                    "{what}: points {i}, {j}, {k} ({:?}, {:?}, {:?}) are collinear or coincident",
                    q[i], q[j], q[k]
                ),
            });
        }
    }
    Ok(())
}

/// Translation and scale moving the points' centroid to 0 and their mean distance to sqrt 2
/// (Hartley normalisation): returns T and T^-1.
pub(crate) fn hartley(points: &[Point]) -> (Homography, Homography) {
    let n = points.len() as f64;
    let (cx, cy) = (points.iter().map(|p| p[0]).sum::<f64>() / n, points.iter().map(|p| p[1]).sum::<f64>() / n);
    let mean_d = points.iter().map(|p| libm::hypot(p[0] - cx, p[1] - cy)).sum::<f64>() / n;
    let s = if mean_d > 0.0 { core::f64::consts::SQRT_2 / mean_d } else { 1.0 };
    let t = Homography([s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0]);
    let t_inv = Homography([1.0 / s, 0.0, cx, 0.0, 1.0 / s, cy, 0.0, 0.0, 1.0]);
    (t, t_inv)
}

/// Solves the 8x8 system in place by Gaussian elimination with partial pivoting.
fn solve8(a: &mut [[f64; 9]; 8]) -> Option<[f64; 8]> {
    for col in 0..8 {
        let piv = (col..8).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if !(a[piv][col].abs() > 1e-12) {
            return None;
        }
        a.swap(col, piv);
        let pivot = a[col];
        for row in a.iter_mut().skip(col + 1) {
            let f = row[col] / pivot[col];
            for (v, p) in row[col..].iter_mut().zip(&pivot[col..]) {
                *v -= f * p;
            }
        }
    }
    let mut x = [0.0; 8];
    for r in (0..8).rev() {
        let s: f64 = (r + 1..8).map(|c| a[r][c] * x[c]).sum();
        x[r] = (a[r][8] - s) / a[r][r];
    }
    Some(x)
}

/// The homography H with H(src_i) = dst_i exactly, i = 1..4, scaled to h33 = 1. Solved on
/// Hartley-normalised points for conditioning. Fails on collinear or coincident points in
/// either quadrilateral, non-finite input, or a singular system.
pub fn homography_from_4(src: &Corners, dst: &Corners) -> Result<Homography> {
    const OP: &str = "homography_from_4";
    check_quad(OP, "source points", src)?;
    check_quad(OP, "destination points", dst)?;
    let (ts, _) = hartley(src);
    let (td, td_inv) = hartley(dst);
    let mut a = [[0.0f64; 9]; 8];
    for i in 0..4 {
        let p = ts.apply(src[i])?;
        let q = td.apply(dst[i])?;
        let (x, y, u, v) = (p[0], p[1], q[0], q[1]);
        a[2 * i] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, u];
        a[2 * i + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, v];
    }
    let h = solve8(&mut a)
        .ok_or_else(|| Error::Degenerate { op: OP, detail: format!("singular system for {src:?} -> {dst:?}") })?;
    let hn = Homography([h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0]);
    td_inv.then_after(&hn.then_after(&ts)).normalized_h33()
}

fn add_offsets(c: &Corners, d: &Offsets) -> Corners {
    let mut out = *c;
    for (i, p) in out.iter_mut().enumerate() {
        p[0] += d[2 * i];
        p[1] += d[2 * i + 1];
    }
    out
}

/// The label's homography: maps patch B's pixel coordinates to patch A's (corners c -> c + d;
/// see the module docs of `geometry` for why this is B -> A).
pub fn b_to_a_from_offsets(corners: &Corners, offsets: &Offsets) -> Result<Homography> {
    homography_from_4(corners, &add_offsets(corners, offsets))
}

/// The homography mapping A's pixels to B's: the inverse of `b_to_a_from_offsets`.
pub fn a_to_b_from_offsets(corners: &Corners, offsets: &Offsets) -> Result<Homography> {
    homography_from_4(&add_offsets(corners, offsets), corners)
}

/// The offsets of a B -> A homography at the given corners: d_i = H(c_i) - c_i.
pub fn offsets_from_b_to_a(b_to_a: &Homography, corners: &Corners) -> Result<Offsets> {
    let mut d = [0.0; 8];
    for (i, c) in corners.iter().enumerate() {
        let p = b_to_a.apply(*c)?;
        d[2 * i] = p[0] - c[0];
        d[2 * i + 1] = p[1] - c[1];
    }
    Ok(d)
}
