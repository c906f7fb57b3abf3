//! The Rust entry point for estimation: load a model once (one stage or a cascade, f32 or int8),
//! then estimate as many pairs as you like, from files, from [`GrayImage`]s, from the `image`
//! crate's 8-bit grey buffers, from `ndarray` views (`[row][column]` u8 arrays of any strides) or
//! from u8 slices with a width, a height and a row stride. Every input is copied once into the
//! network's f32 input (values / 255), so its layout costs nothing extra.
//!
//! ```no_run
//! use homnet_train::estimator::Estimator;
//! let mut est = Estimator::load(&[
//!     "models/compact-regression.int8.safetensors",
//!     "models/compact-regression-stage2.int8.safetensors",
//!     "models/compact-regression-stage3.int8.safetensors",
//! ])?;
//! let e = est.estimate_files("a.png".as_ref(), "b.png".as_ref())?;
//! println!("H (A -> B) = {:?}, offsets at A's corners = {:?}", e.a_to_b.0, e.offsets);
//! # Ok::<(), homnet_train::Error>(())
//! ```

use crate::data::{load_image, GrayImage};
use crate::error::{Error, Result};
use crate::predict::cascade::Cascade;
use crate::predict::estimate::{estimate_stages_averaged, Estimate, Fit};
use crate::symmetry::Variant;
use ndarray::ArrayView2;
use std::path::{Path, PathBuf};

/// A loaded model or cascade, ready to estimate pairs.
pub struct Estimator {
    cascade: Cascade,
    passes: Vec<usize>,
    fit: Fit,
    variants: Vec<Variant>,
}

impl Estimator {
    /// Loads the stage files in order (stage 1 first); one file is a one-stage model. The files'
    /// checksums, formats and configurations are checked; stages that disagree on the network or
    /// the precision are refused naming the stage.
    pub fn load<P: AsRef<Path>>(stages: &[P]) -> Result<Estimator> {
        let paths: Vec<PathBuf> = stages.iter().map(|p| p.as_ref().to_path_buf()).collect();
        let cascade = Cascade::load(&paths)?;
        let passes = cascade.passes(0);
        Ok(Estimator { cascade, passes, fit: Fit::Resize, variants: vec![Variant::IDENTITY] })
    }

    /// How images become the network's square input (default: the whole image resized).
    pub fn with_fit(mut self, fit: Fit) -> Estimator {
        self.fit = fit;
        self
    }

    /// Runs the last stage this many extra times on what is left (beyond the paper).
    pub fn with_extra_passes(mut self, extra: usize) -> Estimator {
        self.passes = self.cascade.passes(extra);
        self
    }

    /// Averages every estimate over the first `k` symmetry variants of the pair (1, 2, 4, 8 or
    /// 16; `k` passes per pair; 8, the flips and transposes, measured best: docs/eval.md).
    pub fn with_symmetries(mut self, k: usize) -> Result<Estimator> {
        self.variants = Variant::first(k)?;
        Ok(self)
    }

    /// The stages' names (file stems), stage 1 first.
    pub fn name(&self) -> String {
        self.cascade.name()
    }

    /// The homography from A to B and the offsets at A's corners (the label convention).
    pub fn estimate(&mut self, a: &GrayImage, b: &GrayImage) -> Result<Estimate> {
        estimate_stages_averaged(&self.cascade.stages, &self.passes, a, b, self.fit, &self.variants)
    }

    /// [`Estimator::estimate`] on two image files (any format `image` reads; colour is
    /// converted to grey).
    pub fn estimate_files(&mut self, a: &Path, b: &Path) -> Result<Estimate> {
        let (ia, ib) = (load_image(a)?, load_image(b)?);
        self.estimate(&ia, &ib)
    }

    /// [`Estimator::estimate`] on two 8-bit grey images given as slices: `width` x `height`
    /// pixels, rows `stride` bytes apart (stride >= width).
    pub fn estimate_u8(&mut self, a: GraySlice<'_>, b: GraySlice<'_>) -> Result<Estimate> {
        let (ia, ib) = (a.to_image().map_err(|e| named("A", e))?, b.to_image().map_err(|e| named("B", e))?);
        self.estimate(&ia, &ib)
    }

    /// [`Estimator::estimate`] on two `image` crate grey buffers (8 bits per pixel).
    pub fn estimate_luma(&mut self, a: &image::GrayImage, b: &image::GrayImage) -> Result<Estimate> {
        fn slice(im: &image::GrayImage) -> GraySlice<'_> {
            let width = im.width() as usize;
            GraySlice { pixels: im.as_raw(), width, height: im.height() as usize, stride: width }
        }
        self.estimate_u8(slice(a), slice(b))
    }

    /// [`Estimator::estimate`] on two 8-bit grey images as `ndarray` views of shape
    /// `[height, width]` (row `y`, column `x`); any strides, negative ones included (a flipped
    /// view is a flipped image).
    pub fn estimate_arrays(&mut self, a: ArrayView2<'_, u8>, b: ArrayView2<'_, u8>) -> Result<Estimate> {
        let (ia, ib) = (array_image(a).map_err(|e| named("A", e))?, array_image(b).map_err(|e| named("B", e))?);
        self.estimate(&ia, &ib)
    }
}

/// A copy of a `[height, width]` u8 view as a [`GrayImage`] (values / 255, logical order).
pub fn array_image(a: ArrayView2<'_, u8>) -> Result<GrayImage> {
    let (h, w) = a.dim();
    if w == 0 || h == 0 {
        return Err(Error::Config(format!("a {w}x{h} image (array of shape [{h}, {w}])")));
    }
    GrayImage::new(w, h, a.iter().map(|&v| v as f32 / 255.0).collect())
}

fn named(which: &str, e: Error) -> Error {
    Error::Config(format!("image {which}: {e}"))
}

/// An 8-bit grey image in a caller's buffer.
#[derive(Debug, Clone, Copy)]
pub struct GraySlice<'a> {
    /// The pixels, row after row.
    pub pixels: &'a [u8],
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Bytes from one row's start to the next's.
    pub stride: usize,
}

impl GraySlice<'_> {
    /// A copy as a [`GrayImage`] (values / 255); an error naming the size when the buffer is too
    /// short or the stride below the width.
    pub fn to_image(&self) -> Result<GrayImage> {
        let (w, h, s) = (self.width, self.height, self.stride);
        if w == 0 || h == 0 || s < w {
            return Err(Error::Config(format!("a {w}x{h} image with a row stride of {s} bytes")));
        }
        let need = (h - 1).checked_mul(s).and_then(|v| v.checked_add(w));
        if need.is_none_or(|n| n > self.pixels.len()) {
            return Err(Error::Config(format!(
                "a {w}x{h} image at stride {s} needs {} bytes, the buffer has {}",
                need.map_or("too many".to_string(), |n| n.to_string()),
                self.pixels.len()
            )));
        }
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            data.extend(self.pixels[y * s..y * s + w].iter().map(|&v| v as f32 / 255.0));
        }
        GrayImage::new(w, h, data)
    }
}
