//! # homnet-train
//!
//! The std side of homnet: image loading and the paper's pair generator ([`data`]), fixed data
//! sets, the trainer ([`trainer`]), evaluation and baselines ([`eval`]), models and cascades ([`predict`]: a model file read once, one engine per precision),
//! the benchmarks ([`bench`](mod@bench)) and the `homnet` command line ([`cli`]; the binary only parses and
//! reports). [`estimator::Estimator`] is the entry point for estimating pairs from Rust.

#![warn(missing_docs)]

pub mod align;
pub mod atomic;
pub mod bench;
pub mod bundled;
pub mod checkpoint;
pub mod cli;
pub mod collective;
pub mod data;
pub mod demo;
pub mod error;
pub mod estimator;
pub mod eval;
pub mod image_io;
pub mod import;
pub mod limits;
pub mod orb;
pub mod peak;
pub mod plot;
pub mod predict;
pub mod provenance;
pub mod quantize;
pub mod resize;
pub mod symmetry;
pub mod trace;
pub mod trainer;
pub mod truth;
pub mod viz;
pub mod widen;

pub use error::{Error, Result};
