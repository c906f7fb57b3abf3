//! The normalised DLT for N >= 4 correspondences (Hartley & Zisserman, Alg. 4.2): Hartley
//! normalisation of both point sets, the 2N x 9 system A h = 0, h = the right singular vector of
//! the smallest singular value (nalgebra's SVD), denormalised. Plus an optional refinement of the
//! reprojection error sum_i ||H(src_i) - dst_i||^2 by Levenberg-Marquardt, which is what OpenCV's
//! `findHomography(method = 0)` does after its own DLT.

// `!(x > t)` rather than `x <= t` throughout: a NaN fails every such check, as it must.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::four_point::hartley;
use super::{Homography, Point};
use crate::error::{Error, Result};
use nalgebra::{DMatrix, SMatrix, SVector};
use std::prelude::v1::*;

fn check_points(op: &'static str, src: &[Point], dst: &[Point]) -> Result<()> {
    if src.len() != dst.len() || src.len() < 4 {
        return Err(Error::InvalidArgument {
            op,
            detail: format!(
                "need N >= 4 correspondences with as many sources as destinations, got {} and {}",
                src.len(),
                dst.len()
            ),
        });
    }
    if src.iter().chain(dst).flatten().any(|v| !v.is_finite()) {
        return Err(Error::Degenerate { op, detail: "non-finite coordinates".into() });
    }
    Ok(())
}

/// The least-squares (algebraic) homography mapping `src` to `dst`, h33 = 1. Fails on fewer
/// than 4 points, non-finite input, or a degenerate configuration (rank of A below 8, e.g. all
/// points collinear).
pub fn find_homography_dlt(src: &[Point], dst: &[Point]) -> Result<Homography> {
    const OP: &str = "find_homography_dlt";
    check_points(OP, src, dst)?;
    let (ts, _) = hartley(src);
    let (td, td_inv) = hartley(dst);
    let n = src.len();
    // At least 9 rows so the SVD returns all 9 right singular vectors (N = 4 gives 8 rows; the
    // extra zero row changes nothing).
    let rows = (2 * n).max(9);
    let mut a = DMatrix::<f64>::zeros(rows, 9);
    for i in 0..n {
        let p = ts.apply(src[i])?;
        let q = td.apply(dst[i])?;
        let (x, y, u, v) = (p[0], p[1], q[0], q[1]);
        let r1 = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u];
        let r2 = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v];
        for c in 0..9 {
            a[(2 * i, c)] = r1[c];
            a[(2 * i + 1, c)] = r2[c];
        }
    }
    // Coordinates near the limits of f64 (tiny spreads blown up by the normalisation, outliers
    // far beyond the mean spread) overflow here or inside the SVD, whose norms square the
    // entries; nalgebra's SVD panics on NaN, so refuse them first. Entries of a usable system
    // are O(1) to O(1e4) after normalisation; 1e150 keeps every square finite.
    if a.iter().any(|v| !(v.abs() <= 1e150)) || !ts.0.iter().chain(&td.0).all(|v| v.is_finite()) {
        return Err(Error::Degenerate {
            op: OP,
            detail: "coordinates overflow after normalisation (points nearly coincident, or too large)".into(),
        });
    }
    // Unordered: the ordered variant sorts with a panic on NaN; we order (and check) ourselves.
    let svd = a
        .try_svd_unordered(false, true, f64::EPSILON, 10_000)
        .ok_or_else(|| Error::Degenerate { op: OP, detail: "SVD did not converge".into() })?;
    let v_t =
        svd.v_t.ok_or_else(|| Error::Degenerate { op: OP, detail: "SVD returned no right singular vectors".into() })?;
    let sv = &svd.singular_values;
    if sv.iter().chain(v_t.iter()).any(|v| !v.is_finite()) {
        return Err(Error::Degenerate { op: OP, detail: "SVD of the normalised system is not finite".into() });
    }
    let mut order: Vec<usize> = (0..sv.len()).collect();
    order.sort_by(|&i, &j| sv[i].total_cmp(&sv[j]));
    // Rank check: the second-smallest singular value must be clearly non-zero.
    if !(sv[order[1]] > 1e-10 * sv[order[sv.len() - 1]]) {
        return Err(Error::Degenerate {
            op: OP,
            detail: format!("correspondences do not determine a homography (singular values {:?})", sv.as_slice()),
        });
    }
    let h = v_t.row(order[0]);
    let hn = Homography([h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]]);
    td_inv.then_after(&hn.then_after(&ts)).normalized_h33()
}

/// Sum of squared reprojection errors of `h` (with h33 = 1 parameters p).
fn residuals(p: &SVector<f64, 8>, src: &[Point], dst: &[Point]) -> Option<(f64, Vec<f64>, Vec<SVector<f64, 8>>)> {
    let mut cost = 0.0;
    let mut r = Vec::with_capacity(2 * src.len());
    let mut jac = Vec::with_capacity(2 * src.len());
    for (s, d) in src.iter().zip(dst) {
        let (x, y) = (s[0], s[1]);
        let w = p[6] * x + p[7] * y + 1.0;
        if !(w.abs() > 1e-12) {
            return None;
        }
        let u = (p[0] * x + p[1] * y + p[2]) / w;
        let v = (p[3] * x + p[4] * y + p[5]) / w;
        let (ru, rv) = (u - d[0], v - d[1]);
        cost += ru * ru + rv * rv;
        r.push(ru);
        r.push(rv);
        jac.push(SVector::<f64, 8>::from_column_slice(&[x / w, y / w, 1.0 / w, 0.0, 0.0, 0.0, -u * x / w, -u * y / w]));
        jac.push(SVector::<f64, 8>::from_column_slice(&[0.0, 0.0, 0.0, x / w, y / w, 1.0 / w, -v * x / w, -v * y / w]));
    }
    Some((cost, r, jac))
}

/// The homography minimising the reprojection error in `dst`: normalised DLT, then up to
/// `iterations` Levenberg-Marquardt steps (stopping when the cost stops improving). The
/// equivalent of OpenCV's `findHomography(src, dst, 0)`.
pub fn find_homography_least_squares(src: &[Point], dst: &[Point], iterations: usize) -> Result<Homography> {
    let h0 = find_homography_dlt(src, dst)?;
    let mut p = SVector::<f64, 8>::from_column_slice(&h0.0[..8]);
    let Some((mut cost, _, _)) = residuals(&p, src, dst) else { return Ok(h0) };
    let mut lambda = 1e-3;
    for _ in 0..iterations {
        let Some((_, r, jac)) = residuals(&p, src, dst) else { break };
        let mut jtj = SMatrix::<f64, 8, 8>::zeros();
        let mut jtr = SVector::<f64, 8>::zeros();
        for (ri, ji) in r.iter().zip(&jac) {
            jtj += ji * ji.transpose();
            jtr += ji * *ri;
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut damped = jtj;
            for k in 0..8 {
                damped[(k, k)] *= 1.0 + lambda;
            }
            let Some(step) = damped.lu().solve(&(-jtr)) else { break };
            let cand = p + step;
            if let Some((c, _, _)) = residuals(&cand, src, dst) {
                if c < cost {
                    p = cand;
                    improved = cost - c > 1e-15 * (1.0 + cost);
                    cost = c;
                    lambda = (lambda * 0.1).max(1e-12);
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let h = Homography([p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], 1.0]);
    if h.0.iter().all(|v| v.is_finite()) {
        Ok(h)
    } else {
        Ok(h0)
    }
}
