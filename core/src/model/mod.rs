//! Models built from the core's layers.

pub mod heads;
pub mod homographynet;

pub use homographynet::{HomographyNet, NetConfig};
