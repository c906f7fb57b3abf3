//! Models built from the core's layers.

pub mod homographynet;

pub use homographynet::{HomographyNet, NetConfig};
