//! Models: a model file read and parsed once ([`model`]: the f32 or the int8 engine), cascades
//! of them ([`cascade`]), a user's pair brought to a model's input and its estimate mapped back
//! ([`estimate`], with the symmetry mean), and warping A by an estimate ([`warp`]).
//!
//! This is the one home of "a model": `data` (a later stage's training pairs), `eval`, the
//! real-pair pipeline, the [`crate::estimator::Estimator`], the CLI and the C ABI ask it for
//! estimates. It uses only the files layer below it (`image_io`, `checkpoint`, `limits`) and
//! `symmetry`.

pub mod cascade;
pub mod estimate;
pub mod model;
pub mod warp;

pub use cascade::Cascade;
pub use estimate::{Estimate, Fit};
pub use model::{load_model, Engine, Model};
