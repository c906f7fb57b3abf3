//! # homnet-train
//!
//! The std side of homnet: for now the `homnet` command-line program and its benchmarks
//! ([`bench`]); the image pipeline, pair generator, trainer and evaluation land here next.

pub mod bench;
pub mod peak;
