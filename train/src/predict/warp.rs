//! Warping A by an estimate and composing a residual onto it: the two steps every refinement
//! (a cascade stage, an extra pass, a later stage's training pair) takes.

use crate::error::Result;
use homnet_core::geometry::warp::warp_inverse_f32;
use homnet_core::geometry::Homography;

/// The input of one refinement step: A warped into B's frame by the current A-to-B estimate
/// `h` of the network's input, A'(x) = A(H_ba(x)) (values as given; 0 outside A).
pub fn warp_a_by_estimate(a: &[f32], side: usize, h: &Homography, out: &mut [f32]) -> Result<()> {
    Ok(homnet_core::geometry::refine::stage_a(a, side, Some(h), out)?)
}

/// The estimate after one refinement step: the residual A' -> B composed after `h`.
pub fn compose_refinement(residual: &Homography, h: &Homography) -> Result<Homography> {
    Ok(residual.then_after(h).normalized_h33()?)
}

/// Image `a` resampled into a `w` x `h` frame by `b_to_a` (frame pixels to A's): out(x) =
/// A(b_to_a(x)), bilinear, 0 outside A; and per frame pixel whether b_to_a(x) falls inside A
/// (where the sample is A's own, not the border's zeros). What every comparison of A warped by
/// an estimate with B starts from.
pub fn warp_into_frame(
    a: &crate::image_io::GrayImage,
    b_to_a: &Homography,
    w: usize,
    h: usize,
) -> Result<(Vec<f32>, Vec<bool>)> {
    let mut out = vec![0.0f32; w * h];
    warp_inverse_f32(&a.data, a.width, a.height, b_to_a, &mut out, w, h)?;
    let (xmax, ymax) = ((a.width - 1) as f64, (a.height - 1) as f64);
    let m = &b_to_a.0;
    let mut covered = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (xf, yf) = (x as f64, y as f64);
            let d = m[6] * xf + m[7] * yf + m[8];
            let (sx, sy) = ((m[0] * xf + m[1] * yf + m[2]) / d, (m[3] * xf + m[4] * yf + m[5]) / d);
            covered.push(d > 0.0 && (0.0..=xmax).contains(&sx) && (0.0..=ymax).contains(&sy));
        }
    }
    Ok((out, covered))
}

/// The image resized by `s` (< 1; 1 or more returns it as it is) and the map from its own pixels
/// to the resized one's, x' = s (x + 0.5) - 0.5 per axis (pixel centres kept; the actual ratio of
/// the rounded sizes per axis).
pub fn scaled(img: &crate::image_io::GrayImage, s: f64) -> Result<(crate::image_io::GrayImage, Homography)> {
    if s >= 1.0 {
        return Ok((img.clone(), Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])));
    }
    let (w, h) = (((img.width as f64 * s).round() as usize).max(2), ((img.height as f64 * s).round() as usize).max(2));
    let (sx, sy) = (w as f64 / img.width as f64, h as f64 / img.height as f64);
    Ok((img.resized(w, h)?, Homography([sx, 0.0, 0.5 * sx - 0.5, 0.0, sy, 0.5 * sy - 0.5, 0.0, 0.0, 1.0])))
}
