//! Pictures a person judges an alignment by: A warped into B's frame, the two blended (A in
//! magenta, B in green: grey where they agree, coloured fringes where they do not), a mosaic of
//! both on one canvas, and A | B side by side with A's outline mapped into B.

use crate::error::{Error, Result};
use crate::image_io::GrayImage;
use crate::predict::warp::warp_into_frame;
use crate::viz::{Canvas, GREEN};
use homnet_core::geometry::Homography;
use std::path::{Path, PathBuf};

fn rgb_canvas(w: usize, h: usize, px: impl Fn(usize, usize) -> [u8; 3]) -> Canvas {
    let mut rgb = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            rgb.extend_from_slice(&px(x, y));
        }
    }
    Canvas { width: w, height: h, rgb }
}

fn u8v(v: f32) -> u8 {
    crate::image_io::to_u8(v)
}

/// A | B with A's outline mapped into B by `a_to_b` (green), as `estimate --viz` draws it.
pub fn outline(a: &GrayImage, b: &GrayImage, a_to_b: &Homography, out: &Path) -> Result<()> {
    let gap = 12;
    let mut c = Canvas::side_by_side(&[a, b], gap);
    let (w, h) = (a.width as f64, a.height as f64);
    let q = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]].map(|p| a_to_b.apply(p).unwrap_or([f64::NAN; 2]));
    c.quad(&q, (a.width + gap) as f64, GREEN);
    c.save_png(out)
}

/// Each image's levels mapped to mean 0.5 and standard deviation 0.2 over the covered pixels,
/// so a change of exposure does not tint the overlay.
fn normalised(v: &[f32], covered: &[bool]) -> Vec<f32> {
    let (mut n, mut s, mut ss) = (0.0f64, 0.0f64, 0.0f64);
    for (x, &c) in v.iter().zip(covered) {
        if c {
            n += 1.0;
            s += *x as f64;
            ss += (*x as f64) * (*x as f64);
        }
    }
    let mean = s / n.max(1.0);
    let std = (ss / n.max(1.0) - mean * mean).max(1e-8).sqrt();
    v.iter().map(|x| (0.5 + 0.2 * ((*x as f64 - mean) / std)) as f32).collect()
}

fn overlay_canvas(warped: &[f32], covered: &[bool], b: &GrayImage) -> Canvas {
    let w = b.width;
    let (na, nb) = (normalised(warped, covered), normalised(&b.data, covered));
    rgb_canvas(w, b.height, |x, y| {
        let i = y * w + x;
        let (va, vb) = (u8v(na[i]), u8v(nb[i]));
        if !covered[i] {
            [vb / 2, vb / 2, vb / 2]
        } else {
            [va, vb, va]
        }
    })
}

/// A warped into B's frame by `a_to_b` over B, A in magenta and B in green (grey where they
/// agree; B darkened where A has no content), written as a PNG.
pub fn overlay(a: &GrayImage, b: &GrayImage, a_to_b: &Homography, out: &Path) -> Result<()> {
    let (warped, covered) = warp_into_frame(a, &a_to_b.inverse()?, b.width, b.height)?;
    overlay_canvas(&warped, &covered, b).save_png(out)
}

/// Writes `warped.png` (A in B's frame), `overlay.png` (A magenta over B green) and
/// `mosaic.png` (B with A's content added where B has none, on a canvas holding both) into
/// `dir`; returns the paths written.
pub fn write_alignment(a: &GrayImage, b: &GrayImage, a_to_b: &Homography, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let b_to_a = a_to_b.inverse()?;
    let (w, h) = (b.width, b.height);
    let (warped, covered) = warp_into_frame(a, &b_to_a, w, h)?;
    let mut written = Vec::new();
    let path = dir.join("warped.png");
    rgb_canvas(w, h, |x, y| {
        let v = u8v(warped[y * w + x]);
        [v, v, v]
    })
    .save_png(&path)?;
    written.push(path);
    let path = dir.join("overlay.png");
    overlay_canvas(&warped, &covered, b).save_png(&path)?;
    written.push(path);
    // The mosaic's canvas: B's frame grown to hold A's corners (at most 4x B's size each way).
    let (aw, ah) = (a.width as f64, a.height as f64);
    let mut xs = vec![0.0, w as f64];
    let mut ys = vec![0.0, h as f64];
    for p in [[0.0, 0.0], [aw, 0.0], [aw, ah], [0.0, ah]] {
        if let Ok(q) = a_to_b.apply(p) {
            if q[0].is_finite() && q[1].is_finite() {
                xs.push(q[0].clamp(-3.0 * w as f64, 4.0 * w as f64));
                ys.push(q[1].clamp(-3.0 * h as f64, 4.0 * h as f64));
            }
        }
    }
    let (x0, x1) =
        (xs.iter().cloned().fold(f64::MAX, f64::min).floor(), xs.iter().cloned().fold(f64::MIN, f64::max).ceil());
    let (y0, y1) =
        (ys.iter().cloned().fold(f64::MAX, f64::min).floor(), ys.iter().cloned().fold(f64::MIN, f64::max).ceil());
    let (mw, mh) = ((x1 - x0) as usize, (y1 - y0) as usize);
    let shift = Homography([1.0, 0.0, x0, 0.0, 1.0, y0, 0.0, 0.0, 1.0]); // mosaic pixel -> B pixel
    let (mosaic_a, mosaic_covered) = warp_into_frame(a, &b_to_a.then_after(&shift), mw, mh)?;
    let path = dir.join("mosaic.png");
    rgb_canvas(mw, mh, |x, y| {
        let (bx, by) = (x as f64 + x0, y as f64 + y0);
        if bx >= 0.0 && by >= 0.0 && (bx as usize) < w && (by as usize) < h {
            let v = u8v(b.data[by as usize * w + bx as usize]);
            [v, v, v]
        } else if mosaic_covered[y * mw + x] {
            let v = u8v(mosaic_a[y * mw + x]);
            [v, v, v]
        } else {
            [255, 255, 255]
        }
    })
    .save_png(&path)?;
    written.push(path);
    Ok(written)
}
