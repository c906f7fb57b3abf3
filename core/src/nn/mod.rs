//! Layers with parameters, their initialisation, and the optimiser.
//!
//! Parameters of a whole model live in one [`ParamStore`](crate::autodiff::ParamStore) (named
//! tensors in a fixed order: the layout the weights file, the trainer and the inference engine
//! share; it sits in `autodiff`, the lowest layer that reads it). Layers hold
//! [`ParamId`](crate::autodiff::ParamId)s into it plus their non-trainable state (BatchNorm's
//! running statistics).

pub mod adam;
pub mod layers;
pub mod optimizer;
pub mod schedule;
pub mod sgd;

pub use adam::Adam;
pub use layers::{BatchNorm2d, Conv2d, DepthwiseConv2d, Dropout, Linear};
pub use optimizer::Optimizer;
pub use schedule::{CosineLr, Schedule, StepLr};
pub use sgd::Sgd;
