//! # homnet-train
//!
//! The std side of homnet: image loading and the paper's pair generator ([`data`]), fixed data
//! sets, the trainer ([`trainer`]), evaluation and baselines ([`eval`]), cascades ([`cascade`]),
//! the benchmarks ([`bench`](mod@bench)) and the `homnet` command line ([`cli`]; the binary only parses and
//! reports). [`estimator::Estimator`] is the entry point for estimating pairs from Rust.

#![warn(missing_docs)]

pub mod atomic;
pub mod bench;
pub mod bundled;
pub mod cascade;
pub mod checkpoint;
pub mod cli;
pub mod collective;
pub mod data;
pub mod demo;
pub mod error;
pub mod estimate;
pub mod estimator;
pub mod eval;
pub mod limits;
pub mod peak;
pub mod plot;
pub mod provenance;
pub mod quantize;
pub mod symmetry;
pub mod trace;
pub mod trainer;
pub mod viz;
pub mod widen;

pub use error::{Error, Result};
