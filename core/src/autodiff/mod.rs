//! Reverse-mode autodiff by tape. Forward ops record a [`tape::Op`] each (one closed list);
//! [`Tape::backward`] sweeps the list in reverse, with no recursion, accumulating gradients,
//! and returns them as [`Gradients`]. Parameters live outside the tape in a
//! [`ParamStore`], which the tape borrows for one step.

pub mod grads;
pub mod params;
pub mod tape;
pub mod var;

pub use grads::Gradients;
pub use params::{ParamId, ParamStore};
pub use tape::{NodeTime, Op, Tape, Var, FUSED_BATCHNORM_RELU};
