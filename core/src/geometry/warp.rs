//! Bilinear warps of grayscale images by a homography, by inverse mapping.
//!
//! Images are row-major, one channel, width `w`, height `h`; pixel (i, j) has its centre at
//! (x, y) = (i, j). Output pixel (x, y) takes the value of the source at `dst_to_src(x, y)`,
//! interpolated bilinearly from the 4 surrounding pixels.
//!
//! **Border rule**: constant 0 outside the source. A neighbour outside [0, w-1] x [0, h-1]
//! contributes 0 to the interpolation (OpenCV's `BORDER_CONSTANT` with value 0), so a sample
//! half a pixel outside the edge gets half the edge value; points mapped to infinity give 0.

use super::Homography;
use crate::error::{Error, Result};
use std::prelude::v1::*;

fn check_image(op: &'static str, len: usize, w: usize, h: usize) -> Result<()> {
    if w == 0 || h == 0 || w.checked_mul(h) != Some(len) {
        return Err(Error::Shape {
            op,
            expected: format!("a {w}x{h} image ({} pixels)", w.saturating_mul(h)),
            got: format!("{len} pixels"),
        });
    }
    Ok(())
}

/// The bilinear sample of `img` at (x, y) with the constant-0 border. `x`, `y` must be finite.
///
/// The window's corner is (floor x, floor y); a window with no pixel of the image (floor x
/// outside (-2, w + 1), or y's) gives 0. That test is made on x and y themselves (floor x is in
/// (-2, w + 1) exactly when x is in [-1, w + 1); a NaN fails both), and the floors are then
/// taken by truncation to an integer and one down where that rounded up, which is exact in
/// that range: the same values as `libm::floor` and a 64-bit conversion, without their cost on
/// 32-bit boards (a software floor and a library call per coordinate and pixel there; the
/// reference is kept in the tests).
#[inline]
pub fn sample_bilinear(img: &[f32], w: usize, h: usize, x: f64, y: f64) -> f32 {
    if !(x >= -1.0 && y >= -1.0 && x < w as f64 + 1.0 && y < h as f64 + 1.0) {
        return 0.0;
    }
    let (x0, y0) = (floor_in_range(x), floor_in_range(y));
    let (ax, ay) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let (wi, hi) = (w as isize, h as isize);
    let px = |i: isize, j: isize| -> f32 {
        if i < 0 || j < 0 || i >= wi || j >= hi {
            0.0
        } else {
            img[j as usize * w + i as usize]
        }
    };
    let top = px(x0, y0) * (1.0 - ax) + px(x0 + 1, y0) * ax;
    let bot = px(x0, y0 + 1) * (1.0 - ax) + px(x0 + 1, y0 + 1) * ax;
    top * (1.0 - ay) + bot * ay
}

/// floor(v) for v in [-1, isize::MAX): the truncation toward zero, less one where it rounded up
/// (a negative non-integer).
#[inline]
fn floor_in_range(v: f64) -> isize {
    let t = v as isize;
    if t as f64 > v {
        t - 1
    } else {
        t
    }
}

/// Fills `out` (out_w x out_h) with `src` sampled at `dst_to_src(x, y)` for every output pixel.
pub fn warp_inverse_f32(
    src: &[f32],
    w: usize,
    h: usize,
    dst_to_src: &Homography,
    out: &mut [f32],
    out_w: usize,
    out_h: usize,
) -> Result<()> {
    check_image("warp_inverse_f32", src.len(), w, h)?;
    check_image("warp_inverse_f32", out.len(), out_w, out_h)?;
    let m = Homography::new(dst_to_src.0)?.0;
    for y in 0..out_h {
        for x in 0..out_w {
            let (xf, yf) = (x as f64, y as f64);
            let wq = m[6] * xf + m[7] * yf + m[8];
            let sx = (m[0] * xf + m[1] * yf + m[2]) / wq;
            let sy = (m[3] * xf + m[4] * yf + m[5]) / wq;
            out[y * out_w + x] =
                if sx.is_finite() && sy.is_finite() { sample_bilinear(src, w, h, sx, sy) } else { 0.0 };
        }
    }
    Ok(())
}

/// `src` warped by `src_to_dst` into an out_w x out_h image (OpenCV's `warpPerspective(src, M)`
/// with M = src_to_dst, bilinear, constant-0 border). Fails if the matrix is singular.
pub fn warp_perspective_f32(
    src: &[f32],
    w: usize,
    h: usize,
    src_to_dst: &Homography,
    out_w: usize,
    out_h: usize,
) -> Result<Vec<f32>> {
    let inv = src_to_dst.inverse()?;
    let mut out = vec![0.0f32; out_w.checked_mul(out_h).unwrap_or(0)];
    warp_inverse_f32(src, w, h, &inv, &mut out, out_w, out_h)?;
    Ok(out)
}

/// The u8 version of `warp_perspective_f32`: interpolates in f32 and rounds half away from zero
/// to the nearest level (values stay in 0..=255 by construction).
pub fn warp_perspective_u8(
    src: &[u8],
    w: usize,
    h: usize,
    src_to_dst: &Homography,
    out_w: usize,
    out_h: usize,
) -> Result<Vec<u8>> {
    let f: Vec<f32> = src.iter().map(|&v| v as f32).collect();
    let out = warp_perspective_f32(&f, w, h, src_to_dst, out_w, out_h)?;
    Ok(out.iter().map(|&v| libm::roundf(v).clamp(0.0, 255.0) as u8).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sample as first written: `libm::floor`, the range test on the floors, 64-bit indices.
    fn sample_reference(img: &[f32], w: usize, h: usize, x: f64, y: f64) -> f32 {
        let (fx, fy) = (libm::floor(x), libm::floor(y));
        if !(fx > -2.0 && fy > -2.0 && fx < w as f64 + 1.0 && fy < h as f64 + 1.0) {
            return 0.0;
        }
        let (ax, ay) = ((x - fx) as f32, (y - fy) as f32);
        let (x0, y0) = (fx as i64, fy as i64);
        let px = |i: i64, j: i64| -> f32 {
            if i < 0 || j < 0 || i >= w as i64 || j >= h as i64 {
                0.0
            } else {
                img[j as usize * w + i as usize]
            }
        };
        let top = px(x0, y0) * (1.0 - ax) + px(x0 + 1, y0) * ax;
        let bot = px(x0, y0 + 1) * (1.0 - ax) + px(x0 + 1, y0 + 1) * ax;
        top * (1.0 - ay) + bot * ay
    }

    #[test]
    fn the_sample_equals_the_floor_reference_bit_for_bit() {
        let (w, h) = (13usize, 7usize);
        let mut rng = crate::Rng::new(3);
        let img: Vec<f32> = (0..w * h).map(|_| rng.uniform()).collect();
        let below = |v: f64| f64::from_bits(v.to_bits() - 1);
        let mut edges = alloc::vec![0.0, -0.0, -1.0, -2.0, 1.0, 0.5, -0.5, -1.5, -1e-300, 1e-300];
        for v in [-1.0, -2.0, 0.0, 1.0, w as f64, w as f64 + 1.0, h as f64, h as f64 + 1.0, 6.0, 12.0] {
            edges.extend([v, below(v), v + 1e-9, v - 1e-9]);
        }
        edges.extend([f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300, -1e300]);
        let mut points: Vec<(f64, f64)> = Vec::new();
        for &x in &edges {
            for &y in &edges {
                points.push((x, y));
            }
        }
        for _ in 0..20_000 {
            points.push((rng.range(-3.0, w as f32 + 3.0) as f64, rng.range(-3.0, h as f32 + 3.0) as f64));
        }
        for (x, y) in points {
            let (a, b) = (sample_bilinear(&img, w, h, x, y), sample_reference(&img, w, h, x, y));
            assert_eq!(a.to_bits(), b.to_bits(), "({x}, {y}): {a} vs {b}");
        }
    }
}
