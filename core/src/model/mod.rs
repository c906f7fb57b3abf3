//! Models built from the core's layers: the architecture description and presets
//! ([`config`]), the heads' conventions ([`heads`]), and the training graph
//! ([`homographynet`], with the `autodiff` feature).

pub mod config;
pub mod heads;
#[cfg(feature = "autodiff")]
pub mod homographynet;

pub use config::NetConfig;
#[cfg(feature = "autodiff")]
pub use homographynet::HomographyNet;
