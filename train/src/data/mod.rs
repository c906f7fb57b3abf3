//! The data pipeline: photographs in, training pairs out.
//!
//! - images are read by [`crate::image_io`] (re-exported here): decode JPEG/PNG/PNM with
//!   limits, convert to grayscale, resize with an anti-aliasing filter, scan directories.
//! - [`pairs`]: the paper's pair generator, a pure function of (seed, index).
//! - [`augment`]: optional photometric augmentations (off by default).
//! - [`dataset`]: fixed data sets on disk (safetensors) and their reader.
//! - [`residuals`]: pairs for a later cascade stage (A warped by a sampled earlier estimate);
//!   [`stage_errors`]: the earlier stages' errors they sample, measured with `predict`.
//! - [`tone_pairs`]: real pairs changed only in tone (ground truth: the identity).

pub mod augment;
pub mod dataset;
pub mod moved_pairs;
pub mod pairs;
pub mod residuals;
pub mod stage_errors;
pub mod tone_pairs;

pub use crate::image_io::{decode_image, load_dir, load_image, scan_dir, GrayImage, LoadReport};
pub use pairs::{Pair, PairGenerator, Preset};
