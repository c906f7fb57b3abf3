//! Homography estimation on a user's own image pair with a trained model.
//!
//! Each image is brought to the network's square input by [`Fit`] (a resize of the whole image,
//! or a centre crop then a resize); the map from image pixels to input pixels is
//! N(x) = s (x - o + 0.5) - 0.5 per axis (pixel centres at integers, `o` the crop origin). The
//! network's offsets d at the input's corners c give H_ba = homography_from_4(c, c + d) (the
//! label's direction, see `homnet_core::geometry`), so A -> B in input pixels is its inverse,
//! and in the images' own pixels H_ab = N_b^-1 H_ab,net N_a.
//!
//! `refine` > 0 repeats the estimate on A warped by the current estimate (beyond the paper):
//! the residual A' -> B is composed onto H_ab.

use super::model::Model;
use super::warp::{compose_refinement, warp_a_by_estimate};
use crate::error::{Error, Result};
use crate::image_io::GrayImage;
use crate::symmetry::{mean_offsets, Variant};
use homnet_core::geometry::{a_to_b_from_offsets, offsets_from_b_to_a, patch_corners, Homography};
use homnet_core::model::heads::push_pair_input;
use homnet_core::Tensor;

/// How an image becomes the network's square input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fit {
    /// The whole image resized (aspect ratio not kept).
    Resize,
    /// The largest centred square, resized.
    CenterCrop,
}

/// Smallest image side accepted: below this there is nothing to align.
pub const MIN_SIDE: usize = 16;

/// The network input for an image and the map from image pixels to input pixels.
pub fn to_network_input(img: &GrayImage, side: usize, fit: Fit) -> Result<(GrayImage, Homography)> {
    if img.width < MIN_SIDE || img.height < MIN_SIDE {
        return Err(Error::Config(format!(
            "the image is {}x{}; both sides must be at least {MIN_SIDE} px",
            img.width, img.height
        )));
    }
    let (ox, oy, w, h) = match fit {
        Fit::Resize => (0, 0, img.width, img.height),
        Fit::CenterCrop => {
            let m = img.width.min(img.height);
            ((img.width - m) / 2, (img.height - m) / 2, m, m)
        }
    };
    let input = if (w, h) == (img.width, img.height) {
        img.resized(side, side)?
    } else {
        let mut data = Vec::with_capacity(w * h);
        for y in oy..oy + h {
            data.extend_from_slice(&img.data[y * img.width + ox..y * img.width + ox + w]);
        }
        GrayImage::new(w, h, data)?.resized(side, side)?
    };
    let (sx, sy) = (side as f64 / w as f64, side as f64 / h as f64);
    let n = Homography([sx, 0.0, sx * (0.5 - ox as f64) - 0.5, 0.0, sy, sy * (0.5 - oy as f64) - 0.5, 0.0, 0.0, 1.0]);
    Ok((input, n))
}

/// What the model says about a pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Maps A's pixels to B's (row-major, h33 = 1).
    pub a_to_b: Homography,
    /// The same in network-input pixels.
    pub a_to_b_input: Homography,
    /// The 4-point parameterisation at A's own corners (0,0), (W,0), (W,H), (0,H), in the
    /// data set's label convention: d_i = H_ba(c_i) - c_i, pixels of the images.
    pub offsets: [f64; 8],
    /// Classification head: per corner, the product of its two coordinates' top probabilities
    /// (of the first pass).
    pub confidence: Option<[f32; 4]>,
    /// Classification head: the softmax per coordinate, 8 x bins (first pass).
    pub probabilities: Option<Vec<f32>>,
}

/// The network's A -> B estimate on two input-sized images (values in [0, 1]).
fn pass(model: &Model, a: &[f32], b: &[f32], side: usize) -> Result<InputEstimate> {
    let mut data = Vec::with_capacity(2 * side * side);
    push_pair_input(a, b, &mut data);
    let (offsets, decoded) = model.predict_detailed(Tensor::new(&[1, 2, side, side], data)?)?;
    let c = patch_corners(0.0, 0.0, side as f64);
    let h = a_to_b_from_offsets(&c, &offsets[0].map(|v| v as f64))?;
    Ok((h, decoded.into_iter().next().map(|d| (d.corner_confidence, d.probabilities))))
}

/// Estimates the homography from A to B (images of any size, each mapped by `fit`).
pub fn estimate_pair(model: &Model, a: &GrayImage, b: &GrayImage, fit: Fit, refine: usize) -> Result<Estimate> {
    estimate_stages(std::slice::from_ref(model), &vec![0; 1 + refine], a, b, fit)
}

/// [`estimate_pair`] with a cascade: `passes` index into `stages` (stage 1 first; then each
/// later stage estimates the residual of A warped by the estimate so far).
pub fn estimate_stages(stages: &[Model], passes: &[usize], a: &GrayImage, b: &GrayImage, fit: Fit) -> Result<Estimate> {
    estimate_stages_averaged(stages, passes, a, b, fit, &[Variant::IDENTITY])
}

/// The A -> B estimate of the network's input pair (stages as in [`estimate_stages`]), and the
/// first pass's classification outputs.
type InputEstimate = (Homography, Option<([f32; 4], Vec<f32>)>);

fn input_estimate(stages: &[Model], passes: &[usize], a: &[f32], b: &[f32], side: usize) -> Result<InputEstimate> {
    let (first, later) = passes.split_first().ok_or_else(|| Error::Config("no stage to run".into()))?;
    let (mut h, extra) = pass(&stages[*first], a, b, side)?;
    let mut warped = vec![0.0f32; side * side];
    for &k in later {
        warp_a_by_estimate(a, side, &h, &mut warped)?;
        let (residual, _) = pass(&stages[k], &warped, b, side)?;
        h = compose_refinement(&residual, &h)?;
    }
    Ok((h, extra))
}

/// [`estimate_stages`] averaged over symmetry variants of the pair (`symmetry` module; beyond
/// the paper): the model runs once per variant and the estimates' offsets are averaged. The
/// classification outputs are those of the pair as given (the first variant must be the
/// identity, as [`Variant::first`] gives).
pub fn estimate_stages_averaged(
    stages: &[Model],
    passes: &[usize],
    a: &GrayImage,
    b: &GrayImage,
    fit: Fit,
    variants: &[Variant],
) -> Result<Estimate> {
    let side = stages[0].config.input;
    // The two resizes are independent (and, for full-size photographs, cost more than the
    // network): one per thread where there are two.
    let (ra, rb) = rayon::join(|| to_network_input(a, side, fit), || to_network_input(b, side, fit));
    let (ia, na) = ra.map_err(|e| Error::Config(format!("image A: {e}")))?;
    let (ib, nb) = rb.map_err(|e| Error::Config(format!("image B: {e}")))?;
    if variants.first() != Some(&Variant::IDENTITY) {
        return Err(Error::Config("symmetries: the first variant must be the pair as given".into()));
    }
    let (mut h, extra) = input_estimate(stages, passes, &ia.data, &ib.data, side)?;
    if variants.len() > 1 {
        let corners = patch_corners(0.0, 0.0, side as f64);
        let to_offsets = |h: &Homography| -> Result<[f32; 8]> {
            Ok(offsets_from_b_to_a(&h.inverse()?, &corners)?.map(|v| v as f32))
        };
        let mut each = vec![to_offsets(&h)?];
        for v in &variants[1..] {
            let (sa, sb) = v.transform_pair(&ia.data, &ib.data);
            let (mut va, mut vb) = (Vec::with_capacity(side * side), Vec::with_capacity(side * side));
            v.transform_patch(sa, side, &mut va);
            v.transform_patch(sb, side, &mut vb);
            each.push(to_offsets(&input_estimate(stages, passes, &va, &vb, side)?.0)?);
        }
        let mean = mean_offsets(variants, &each, side)?;
        h = a_to_b_from_offsets(&corners, &mean.map(|v| v as f64))?;
    }
    let a_to_b = nb.inverse()?.then_after(&h.then_after(&na)).normalized_h33()?;
    let b_to_a = a_to_b.inverse()?;
    let corners = [[0.0, 0.0], [a.width as f64, 0.0], [a.width as f64, a.height as f64], [0.0, a.height as f64]];
    let mut offsets = [0.0; 8];
    for (i, c) in corners.iter().enumerate() {
        let p = b_to_a.apply(*c)?;
        offsets[2 * i] = p[0] - c[0];
        offsets[2 * i + 1] = p[1] - c[1];
    }
    let (confidence, probabilities) = match extra {
        Some((c, p)) => (Some(c), Some(p)),
        None => (None, None),
    };
    Ok(Estimate { a_to_b, a_to_b_input: h, offsets, confidence, probabilities })
}
