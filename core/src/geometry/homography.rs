//! The 3x3 homography: apply, invert, compose, normalise, rescale.

// `!(x > t)` rather than `x <= t` throughout: a NaN fails every such check, as it must.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::Point;
use crate::error::{Error, Result};
use std::prelude::v1::*;

/// A row-major 3x3 homography; see the module docs for the conventions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Homography(pub [f64; 9]);

/// |w'| below this (relative to the matrix scale) counts as a point mapped to infinity.
const W_EPS: f64 = 1e-12;

impl Homography {
    /// The identity map.
    pub const IDENTITY: Homography = Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);

    /// From a row-major array; fails on NaN/Inf or an all-zero matrix.
    pub fn new(m: [f64; 9]) -> Result<Homography> {
        let h = Homography(m);
        h.check("Homography::new")?;
        Ok(h)
    }

    fn check(&self, op: &'static str) -> Result<()> {
        if self.0.iter().any(|v| !v.is_finite()) {
            return Err(Error::Degenerate { op, detail: format!("matrix has non-finite entries {:?}", self.0) });
        }
        if self.scale() == 0.0 {
            return Err(Error::Degenerate { op, detail: "matrix is all zeros".into() });
        }
        Ok(())
    }

    fn scale(&self) -> f64 {
        self.0.iter().fold(0.0f64, |a, v| a.max(v.abs()))
    }

    /// The determinant.
    pub fn det(&self) -> f64 {
        let m = &self.0;
        m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) + m[2] * (m[3] * m[7] - m[4] * m[6])
    }

    /// H (x, y, 1), dehomogenised. Fails if the point maps to (or near) infinity.
    pub fn apply(&self, p: Point) -> Result<Point> {
        let m = &self.0;
        let (x, y) = (p[0], p[1]);
        let w = m[6] * x + m[7] * y + m[8];
        let u = m[0] * x + m[1] * y + m[2];
        let v = m[3] * x + m[4] * y + m[5];
        let scale = self.scale() * (1.0 + x.abs() + y.abs());
        if !(w.abs() > W_EPS * scale) || !x.is_finite() || !y.is_finite() {
            return Err(Error::Degenerate {
                op: "Homography::apply",
                detail: format!("point ({x}, {y}) maps to infinity (w = {w:e})"),
            });
        }
        Ok([u / w, v / w])
    }

    /// The inverse, scaled so that it maps back exactly (adjugate / determinant). Fails if the
    /// matrix is singular (|det| tiny relative to its scale cubed) or non-finite.
    pub fn inverse(&self) -> Result<Homography> {
        self.check("Homography::inverse")?;
        let m = &self.0;
        let det = self.det();
        let s = self.scale();
        if !(det.abs() > 1e-14 * s * s * s) {
            return Err(Error::Degenerate {
                op: "Homography::inverse",
                detail: format!("matrix is singular (det = {det:e})"),
            });
        }
        let inv = [
            (m[4] * m[8] - m[5] * m[7]) / det,
            (m[2] * m[7] - m[1] * m[8]) / det,
            (m[1] * m[5] - m[2] * m[4]) / det,
            (m[5] * m[6] - m[3] * m[8]) / det,
            (m[0] * m[8] - m[2] * m[6]) / det,
            (m[2] * m[3] - m[0] * m[5]) / det,
            (m[3] * m[7] - m[4] * m[6]) / det,
            (m[1] * m[6] - m[0] * m[7]) / det,
            (m[0] * m[4] - m[1] * m[3]) / det,
        ];
        Homography::new(inv)
    }

    /// `self ∘ first`: the homography that applies `first`, then `self` (matrix product
    /// self * first).
    pub fn then_after(&self, first: &Homography) -> Homography {
        let (a, b) = (&self.0, &first.0);
        let mut c = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                c[i * 3 + j] = (0..3).map(|k| a[i * 3 + k] * b[k * 3 + j]).sum();
            }
        }
        Homography(c)
    }

    /// Scaled so that h33 = 1. Fails if h33 is (near) zero: such a homography maps the origin
    /// to infinity and has no h33 = 1 form.
    pub fn normalized_h33(&self) -> Result<Homography> {
        self.check("Homography::normalized_h33")?;
        let h33 = self.0[8];
        if !(h33.abs() > 1e-12 * self.scale()) {
            return Err(Error::Degenerate {
                op: "Homography::normalized_h33",
                detail: format!("h33 = {h33:e} is zero"),
            });
        }
        Ok(Homography(self.0.map(|v| v / h33)))
    }

    /// Scaled to unit Frobenius norm, with the sign chosen so that h33 >= 0 (or, if h33 = 0,
    /// the first non-zero entry is positive): a canonical form for comparing up to scale.
    pub fn normalized_unit(&self) -> Result<Homography> {
        self.check("Homography::normalized_unit")?;
        let norm = libm::sqrt(self.0.iter().map(|v| v * v).sum::<f64>());
        let pivot = if self.0[8] != 0.0 { self.0[8] } else { *self.0.iter().find(|v| **v != 0.0).unwrap_or(&1.0) };
        let s = if pivot < 0.0 { -norm } else { norm };
        Ok(Homography(self.0.map(|v| v / s)))
    }

    /// The same mapping expressed in resized pixel coordinates: if image A is resized by
    /// (sx_a, sy_a) and image B by (sx_b, sy_b), the result maps resized-A pixels to resized-B
    /// pixels: S_b H S_a^-1 with S(x, y) = (sx (x + 0.5) - 0.5, sy (y + 0.5) - 0.5), the resize
    /// map for pixel centres at integer coordinates. (Corner *offsets* simply scale by s.)
    pub fn rescaled(&self, sx_a: f64, sy_a: f64, sx_b: f64, sy_b: f64) -> Result<Homography> {
        if ![sx_a, sy_a, sx_b, sy_b].iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(Error::Degenerate {
                op: "Homography::rescaled",
                detail: format!("scale factors must be positive and finite, got {sx_a}, {sy_a}, {sx_b}, {sy_b}"),
            });
        }
        let resize = |sx: f64, sy: f64| Homography([sx, 0.0, 0.5 * sx - 0.5, 0.0, sy, 0.5 * sy - 0.5, 0.0, 0.0, 1.0]);
        let sa_inv = resize(1.0 / sx_a, 1.0 / sy_a);
        let sb = resize(sx_b, sy_b);
        let h = sb.then_after(&self.then_after(&sa_inv));
        h.check("Homography::rescaled")?;
        Ok(h)
    }

    /// True if the two agree up to scale within `tol` (after unit normalisation).
    pub fn approx_eq_up_to_scale(&self, other: &Homography, tol: f64) -> bool {
        match (self.normalized_unit(), other.normalized_unit()) {
            (Ok(a), Ok(b)) => a.0.iter().zip(&b.0).all(|(x, y)| (x - y).abs() <= tol),
            _ => false,
        }
    }
}
