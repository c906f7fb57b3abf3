//! The network's refinement of an A -> B estimate on a real pair, at the images' own
//! resolution: A is warped into B's frame by the estimate, square tiles of the network's input
//! size are cut at the same places of both (where the warped A has content and both have
//! texture), the network estimates each tile's residual (its four corner offsets), and a robust
//! fit over every tile's four corner correspondences gives the refined homography.
//!
//! Directions (`homnet_core::geometry`): for a tile whose corners in B are c_i, the network's
//! offsets d_i say the content at A'-pixel c_i + d_i appears at B-pixel c_i (A' = A warped by
//! the estimate H), so A-pixel H^-1(c_i + d_i) corresponds to B-pixel c_i.
//!
//! A level `scale` < 1 runs the same on both images resized by it (for residuals larger than
//! the network's range at full resolution); the fit is mapped back to full-resolution pixels.

use crate::error::{Error, Result};
use crate::image_io::GrayImage;
use crate::predict::warp::{scaled, warp_into_frame};
use crate::predict::Model;
use homnet_core::geometry::{
    find_homography_least_squares, find_homography_ransac, patch_corners, Homography, RansacParams,
};
use homnet_core::model::heads::push_pair_input;
use homnet_core::Tensor;

/// Settings of one refinement pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineParams {
    /// Resolution of the pass as a fraction of the images' own (1: full).
    pub scale: f64,
    /// Tile stride as a fraction of the tile side.
    pub stride: f64,
    /// A tile needs this standard deviation of grey level (0..1) in both images.
    pub min_texture: f32,
    /// RANSAC threshold over the tiles' corner correspondences, pixels of the pass's level.
    pub threshold: f64,
}

impl Default for RefineParams {
    fn default() -> RefineParams {
        RefineParams { scale: 1.0, stride: 0.5, min_texture: 0.03, threshold: 2.0 }
    }
}

/// A refined estimate and how well the tiles agreed on it.
#[derive(Debug, Clone, PartialEq)]
pub struct Refined {
    /// A's pixels to B's, full resolution.
    pub a_to_b: Homography,
    /// Tiles the network ran on.
    pub tiles: usize,
    /// Corner correspondences (4 per tile) within the threshold of the fit.
    pub inliers: usize,
    /// RMS distance of the inliers to the fit, pixels of the level.
    pub rms: f64,
}

fn std_dev(v: &[f32]) -> f32 {
    let n = v.len() as f32;
    let mean = v.iter().sum::<f32>() / n;
    (v.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / n).sqrt()
}

fn crop(img: &[f32], width: usize, x: usize, y: usize, side: usize, out: &mut Vec<f32>) {
    out.clear();
    for r in 0..side {
        out.extend_from_slice(&img[(y + r) * width + x..][..side]);
    }
}

/// One refinement pass of `a_to_b` (full-resolution pixels) by `model` (module docs). None
/// when fewer than 2 tiles qualify or the fit fails: the estimate is left as it was.
pub fn refine(
    model: &Model,
    a: &GrayImage,
    b: &GrayImage,
    a_to_b: &Homography,
    p: &RefineParams,
) -> Result<Option<Refined>> {
    let side = model.config.input;
    if model.bins.is_some() {
        return Err(Error::Config("the refinement needs a regression model".into()));
    }
    let (la, na) = scaled(a, p.scale)?;
    let (lb, nb) = scaled(b, p.scale)?;
    if lb.width < side || lb.height < side {
        return Ok(None);
    }
    // The estimate at the level: N_b H N_a^-1.
    let h = nb.then_after(&a_to_b.then_after(&na.inverse()?)).normalized_h33()?;
    let b_to_a = h.inverse()?;
    let (warped, covered) = warp_into_frame(&la, &b_to_a, lb.width, lb.height)?;

    let stride = ((side as f64 * p.stride).round() as usize).max(1);
    let span = |len: usize| -> Vec<usize> {
        let last = len - side;
        let mut v: Vec<usize> = (0..=last).step_by(stride).collect();
        if *v.last().unwrap() != last {
            v.push(last);
        }
        v
    };
    let (mut tiles, mut input) = (Vec::new(), Vec::new());
    let (mut ta, mut tb) = (Vec::new(), Vec::new());
    for &y in &span(lb.height) {
        for &x in &span(lb.width) {
            if (y..y + side).any(|r| covered[r * lb.width + x..][..side].iter().any(|&c| !c)) {
                continue;
            }
            crop(&warped, lb.width, x, y, side, &mut ta);
            crop(&lb.data, lb.width, x, y, side, &mut tb);
            if std_dev(&ta) < p.min_texture || std_dev(&tb) < p.min_texture {
                continue;
            }
            push_pair_input(&ta, &tb, &mut input);
            tiles.push((x, y));
        }
    }
    if tiles.len() < 2 {
        return Ok(None);
    }
    let offsets = model.predict(Tensor::new(&[tiles.len(), 2, side, side], input)?)?;
    let (mut src, mut dst) = (Vec::with_capacity(4 * tiles.len()), Vec::with_capacity(4 * tiles.len()));
    for (&(x, y), d) in tiles.iter().zip(&offsets) {
        for (i, c) in patch_corners(x as f64, y as f64, side as f64).iter().enumerate() {
            let moved = [c[0] + d[2 * i] as f64, c[1] + d[2 * i + 1] as f64];
            src.push(b_to_a.apply(moved)?); // A-pixel (level)
            dst.push(*c); // B-pixel (level)
        }
    }
    let ransac = RansacParams { threshold: p.threshold, max_iterations: 5000, ..RansacParams::default() };
    let Ok(fit) = find_homography_ransac(&src, &dst, &ransac) else { return Ok(None) };
    let (isrc, idst): (Vec<_>, Vec<_>) =
        src.iter().zip(&dst).zip(&fit.inliers).filter(|(_, &k)| k).map(|((s, d), _)| (*s, *d)).unzip();
    if isrc.len() < 8 {
        return Ok(None);
    }
    let Ok(hl) = find_homography_least_squares(&isrc, &idst, 10) else { return Ok(None) };
    let mut sq = 0.0;
    for (s, d) in isrc.iter().zip(&idst) {
        let q = hl.apply(*s)?;
        sq += (q[0] - d[0]).powi(2) + (q[1] - d[1]).powi(2);
    }
    let rms = (sq / isrc.len() as f64).sqrt();
    let full = nb.inverse()?.then_after(&hl.then_after(&na)).normalized_h33()?;
    Ok(Some(Refined { a_to_b: full, tiles: tiles.len(), inliers: isrc.len(), rms }))
}
