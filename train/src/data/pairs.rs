//! The paper's training-pair generator (DeTone et al. 2016, "Data Generation"):
//!
//! 1. pick an image and a square patch position p = (x, y) at least rho (+1) pixels from every
//!    border, so that every perturbed corner stays inside the image;
//! 2. perturb the patch's 4 corners c by offsets d uniform in [-rho, rho];
//! 3. H_AB = the homography taking c to c + d (`geometry::b_to_a_from_offsets`: it maps B's
//!    pixel coordinates to A's); the image warped by H_BA = inverse(H_AB) and cropped at p
//!    again is patch B, i.e. B(q) = I(H_AB(p + q)), sampled bilinearly (only the crop window
//!    is computed, never the whole warped image);
//! 4. patch A = I cropped at p; the input is (A, B) stacked as 2 channels, the label is d.
//!
//! Sample i is a pure function of (seed, i): it draws everything from `Rng::new(seed).split(i)`,
//! so any pair can be regenerated alone and batches generate in parallel with the same bits.

use super::augment::Augment;
use super::residuals::Residuals;
use crate::error::{Error, Result};
use crate::image_io::GrayImage;
use homnet_core::geometry::{b_to_a_from_offsets, patch_corners, Homography};
use homnet_core::Rng;
use std::sync::Arc;

/// Image size, patch size and perturbation range of a data set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Preset {
    /// The preset's name (`paper-train`, `paper-test`).
    pub name: &'static str,
    /// Images are resized to width x height before pairs are cut.
    pub width: usize,
    /// Images are resized to this height.
    pub height: usize,
    /// Patch side in pixels.
    pub patch: usize,
    /// Corner perturbation in pixels: offsets uniform in [-rho, rho].
    pub rho: f32,
    /// Default number of pairs for a fixed data set (0: streamed, no fixed size).
    pub pairs: usize,
}

impl Preset {
    /// The paper's training data: 320x240 images, 128 px patches, rho = 32, streamed.
    pub const PAPER_TRAIN: Preset =
        Preset { name: "paper-train", width: 320, height: 240, patch: 128, rho: 32.0, pairs: 0 };
    /// The paper's test protocol: 640x480 images, 256 px patches, rho = 64, 5000 pairs.
    pub const PAPER_TEST: Preset =
        Preset { name: "paper-test", width: 640, height: 480, patch: 256, rho: 64.0, pairs: 5000 };

    /// The preset called `name`; an error naming the known ones otherwise.
    pub fn by_name(name: &str) -> Result<Preset> {
        match name {
            "paper-train" => Ok(Preset::PAPER_TRAIN),
            "paper-test" => Ok(Preset::PAPER_TEST),
            other => Err(Error::Config(format!("unknown preset '{other}' (known: paper-train, paper-test)"))),
        }
    }

    /// Margin kept between the patch and the image border: ceil(rho) + 1, so that corners
    /// perturbed by up to rho stay at least one pixel inside (bilinear sampling needs the pixel
    /// to the right and below).
    pub fn margin(&self) -> usize {
        self.rho.ceil() as usize + 1
    }

    /// Fails unless the patch and its margins fit the image.
    pub fn check(&self) -> Result<()> {
        if !(self.rho.is_finite() && self.rho >= 0.0) {
            return Err(Error::Config(format!("rho must be finite and >= 0, got {}", self.rho)));
        }
        if self.patch < 2 || self.patch > self.width.min(self.height) {
            return Err(Error::Config(format!(
                "patch size {} must be at least 2 and at most the image's smaller side ({}x{})",
                self.patch, self.width, self.height
            )));
        }
        if 2.0 * self.rho >= self.patch as f32 {
            return Err(Error::Config(format!(
                "rho {} must be below half the patch size {}: larger perturbations can fold the patch's corners",
                self.rho, self.patch
            )));
        }
        let need = self.patch + 2 * self.margin();
        if need > self.width || need > self.height {
            return Err(Error::Config(format!(
                "rho {} is too large for {}x{} images with {} px patches: patch plus margins need {need} px per side",
                self.rho, self.width, self.height, self.patch
            )));
        }
        Ok(())
    }
}

/// One training pair. Patches are `patch` x `patch`, row-major, values in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct Pair {
    /// Patch A, row-major, values in [0, 1].
    pub a: Vec<f32>,
    /// Patch B (the warped image cropped at the same square).
    pub b: Vec<f32>,
    /// The label: (du1, dv1, ..., du4, dv4), corners top-left, top-right, bottom-right,
    /// bottom-left.
    pub offsets: [f32; 8],
    /// Patch A's corners in the (resized) source image.
    pub corners: [[f32; 2]; 4],
    /// Which source image.
    pub image: u32,
}

/// Generates pairs from a fixed list of images; see the module docs.
#[derive(Clone)]
pub struct PairGenerator {
    images: Arc<Vec<GrayImage>>,
    preset: Preset,
    seed: u64,
    augment: Augment,
    /// For a later cascade stage: the earlier stages' measured errors ([`Residuals`]).
    residuals: Option<Arc<Residuals>>,
    /// Each pair shown as a random one of the square's eight symmetries.
    symmetry_augment: bool,
    /// Residual labels clamped to [-rho, rho] (with `residuals`).
    clip_residuals: bool,
}

impl std::fmt::Debug for PairGenerator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PairGenerator")
            .field("images", &self.images.len())
            .field("preset", &self.preset)
            .field("seed", &self.seed)
            .field("augment", &self.augment)
            .field("residuals", &self.residuals.as_ref().map(|r| (r.rows.len(), &r.source)))
            .field("symmetry_augment", &self.symmetry_augment)
            .field("clip_residuals", &self.clip_residuals)
            .finish()
    }
}

impl PairGenerator {
    /// Fails if the preset does not fit, there are no images, an image is not of the preset's
    /// size, or the augmentation settings are out of range.
    pub fn new(images: Arc<Vec<GrayImage>>, preset: Preset, seed: u64, augment: Augment) -> Result<PairGenerator> {
        preset.check()?;
        augment.check().map_err(Error::Config)?;
        if images.is_empty() {
            return Err(Error::Config("the pair generator needs at least one image".into()));
        }
        if let Some((i, g)) =
            images.iter().enumerate().find(|(_, g)| g.width != preset.width || g.height != preset.height)
        {
            return Err(Error::Config(format!(
                "image {i} is {}x{}, the preset '{}' needs {}x{}",
                g.width, g.height, preset.name, preset.width, preset.height
            )));
        }
        Ok(PairGenerator {
            images,
            preset,
            seed,
            augment,
            residuals: None,
            symmetry_augment: false,
            clip_residuals: false,
        })
    }

    /// The same generator making pairs for a later cascade stage: each pair's A is warped by an
    /// estimate with one of `residuals`' measured errors, and its label is the residual
    /// (`data::residuals`). Pair i stays a function of (seed, i).
    pub fn with_residuals(mut self, residuals: Arc<Residuals>) -> PairGenerator {
        self.residuals = Some(residuals);
        self
    }

    /// With residuals: each label clamped to [-rho, rho], as a later stage's outputs are when it
    /// runs (an earlier estimate far off can make a residual of thousands of pixels).
    pub fn with_clipped_residuals(mut self, clip: bool) -> PairGenerator {
        self.clip_residuals = clip;
        self
    }

    /// The same generator showing each pair as a random one of the eight symmetries of the
    /// square (flips and transposes, drawn from the pair's own stream): both patches
    /// transformed alike and the label conjugated to match (`symmetry::Variant::
    /// offsets_forward`). Natural images are not symmetric under these maps (gravity, light from
    /// above), so this is extra diversity, not a copy of the data. Pair i stays a function of
    /// (seed, i); `corners` still name the untransformed crop.
    pub fn with_symmetry_augment(mut self, on: bool) -> PairGenerator {
        self.symmetry_augment = on;
        self
    }

    /// The pair geometry.
    pub fn preset(&self) -> &Preset {
        &self.preset
    }

    /// The seed pairs are drawn from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The augmentations applied.
    pub fn augment(&self) -> &Augment {
        &self.augment
    }

    /// Pair number `index`.
    pub fn sample(&self, index: u64) -> Result<Pair> {
        let p = self.preset;
        let mut rng = Rng::new(self.seed).split(index);
        let img_i = rng.below(self.images.len() as u64) as usize;
        let img = &self.images[img_i];
        let m = p.margin();
        let x = m + rng.below((p.width - p.patch - 2 * m + 1) as u64) as usize;
        let y = m + rng.below((p.height - p.patch - 2 * m + 1) as u64) as usize;
        let mut d = [0.0f64; 8];
        for v in d.iter_mut() {
            *v = rng.range(-p.rho, p.rho) as f64;
        }
        let corners = patch_corners(x as f64, y as f64, p.patch as f64);
        let b_to_a = b_to_a_from_offsets(&corners, &d)?;
        let size = p.patch;
        let mut a = vec![0.0f32; size * size];
        for v in 0..size {
            a[v * size..(v + 1) * size].copy_from_slice(&img.data[(y + v) * img.width + x..][..size]);
        }
        let mut b = vec![0.0f32; size * size];
        warp_window(img, &b_to_a, x, y, size, &mut b);
        let label = match &self.residuals {
            Some(r) => {
                let label = r.apply(&mut a, size, &d, p.rho as f64, &mut rng.split(3))?;
                match self.clip_residuals {
                    true => label.map(|v| v.clamp(-p.rho as f64, p.rho as f64)),
                    false => label,
                }
            }
            None => d,
        };
        let mut ra = rng.split(1);
        let mut rb = rng.split(2);
        self.augment.apply(&mut a, size, &mut ra);
        self.augment.apply(&mut b, size, &mut rb);
        let label = if self.symmetry_augment {
            let v = crate::symmetry::Variant::SQUARE[rng.split(4).below(8) as usize];
            let (mut ta, mut tb) = (Vec::with_capacity(a.len()), Vec::with_capacity(b.len()));
            v.transform_patch(&a, size, &mut ta);
            v.transform_patch(&b, size, &mut tb);
            (a, b) = (ta, tb);
            v.offsets_forward(&label, size)?
        } else {
            label
        };
        Ok(Pair {
            a,
            b,
            offsets: label.map(|v| v as f32),
            corners: corners.map(|c| [c[0] as f32, c[1] as f32]),
            image: img_i as u32,
        })
    }

    /// Pairs `start .. start + count`, generated in parallel (same bits as one by one).
    pub fn batch(&self, start: u64, count: usize) -> Result<Vec<Pair>> {
        use rayon::prelude::*;
        (0..count as u64).into_par_iter().map(|i| self.sample(start + i)).collect()
    }
}

/// out[v][u] = img(H(x + u, y + v)) for the size x size window at (x, y): the crop of the image
/// warped by H^-1, computed with the homography's numerators stepped along each row.
fn warp_window(img: &GrayImage, h: &Homography, x: usize, y: usize, size: usize, out: &mut [f32]) {
    let m = &h.0;
    for v in 0..size {
        let (x0, yy) = (x as f64, (y + v) as f64);
        let mut nx = m[0] * x0 + m[1] * yy + m[2];
        let mut ny = m[3] * x0 + m[4] * yy + m[5];
        let mut nw = m[6] * x0 + m[7] * yy + m[8];
        let row = &mut out[v * size..(v + 1) * size];
        for o in row.iter_mut() {
            let (sx, sy) = (nx / nw, ny / nw);
            // By construction the window maps inside the image with a 1-pixel margin; the
            // general sampler (with the border rule) is kept for anything else. For the
            // non-negative coordinates of the fast path, truncation is floor (and, unlike
            // `f64::floor` on baseline x86_64, not a libm call).
            *o = if sx >= 0.0 && sy >= 0.0 && sx < (img.width - 1) as f64 && sy < (img.height - 1) as f64 {
                let (i, j) = (sx as usize, sy as usize);
                let (ax, ay) = ((sx - i as f64) as f32, (sy - j as f64) as f32);
                let r0 = &img.data[j * img.width + i..j * img.width + i + 2];
                let r1 = &img.data[(j + 1) * img.width + i..(j + 1) * img.width + i + 2];
                let top = r0[0] * (1.0 - ax) + r0[1] * ax;
                let bot = r1[0] * (1.0 - ax) + r1[1] * ax;
                top * (1.0 - ay) + bot * ay
            } else {
                homnet_core::geometry::warp::sample_bilinear(&img.data, img.width, img.height, sx, sy)
            };
            nx += m[0];
            ny += m[3];
            nw += m[6];
        }
    }
}
