//! The forward-only engine (no autodiff, no_std): HomographyNet in f32 or int8 over one
//! caller-provided arena, planned once ([`plan::Plan`]); the forward pass allocates nothing.
//!
//! ```text
//! let plan = Plan::new(&model.config, Precision::Int8)?;   // plan.arena_bytes
//! let mut arena = vec![0u8; plan.arena_bytes];               // a static array on a board
//! int8::forward(&model, &plan, &input, &mut arena, &mut out, Kernels::Fast)?;
//! ```

pub mod f32;
pub mod int8;
pub mod plan;

pub use plan::{Plan, Precision};
