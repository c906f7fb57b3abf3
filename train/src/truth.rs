//! Ground-truth homographies of real pairs: the file layout (Oxford / HPatches `H1toNp`) and
//! the corner error of an estimate against one.

use crate::error::{Error, Result};
use homnet_core::geometry::Homography;

/// Reads a ground-truth homography: 9 whitespace-separated numbers, row-major (the Oxford /
/// HPatches `H1toNp` layout, mapping image 1's pixels to image N's).
pub fn read_homography(path: &std::path::Path) -> Result<Homography> {
    let bytes = crate::limits::read_limited(path, crate::limits::MAX_HOMOGRAPHY_FILE_BYTES)?;
    let text = String::from_utf8(bytes)
        .map_err(|_| Error::Dataset { path: path.into(), detail: "not text (a 3x3 matrix of numbers)".into() })?;
    let bad = |detail: String| Error::Dataset { path: path.into(), detail };
    let nums: Vec<f64> = text
        .split_whitespace()
        .map(|t| t.parse::<f64>().map_err(|_| bad(format!("'{t}' is not a number"))))
        .collect::<Result<_>>()?;
    if nums.len() != 9 {
        return Err(bad(format!("expected 9 numbers (a 3x3 matrix), found {}", nums.len())));
    }
    let h = Homography::new(std::array::from_fn(|i| nums[i])).map_err(|e| bad(e.to_string()))?;
    h.inverse().map_err(|e| bad(format!("the matrix is singular: {e}")))?;
    Ok(h)
}

/// Mean distance between where two A -> B homographies send A's four corners (W x H image).
pub fn corner_error(est: &Homography, truth: &Homography, width: usize, height: usize) -> Result<f64> {
    let (w, h) = (width as f64, height as f64);
    let mut total = 0.0;
    for c in [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]] {
        let (p, q) = (est.apply(c)?, truth.apply(c)?);
        total += (p[0] - q[0]).hypot(p[1] - q[1]);
    }
    let e = total / 4.0;
    if e.is_finite() {
        Ok(e)
    } else {
        Err(Error::Config("a corner maps to infinity".into()))
    }
}
