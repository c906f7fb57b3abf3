//! The forward-only engine (no autodiff, no_std): HomographyNet in f32 or int8 over one
//! caller-provided arena, planned once ([`plan::Plan`]); the forward pass allocates nothing.
//!
//! ```text
//! let plan = Plan::new(&model.config, Precision::Int8)?;   // plan.arena_bytes
//! let mut arena = vec![0u8; plan.arena_bytes];               // a static array on a board
//! int8::forward(&model, &plan, &input, &mut arena, &mut out, Kernels::Fast)?;  // or f32::forward
//! ```

pub mod cascade;
pub mod f32;
pub mod fold;
pub mod int8;
pub mod plan;

pub use plan::{Plan, Precision};

/// Which kernels to run: the plain loops on the calling thread (the specification), or the
/// fastest this CPU has. With the `rayon` feature, the fast kernels spread over the threads of
/// the rayon pool the forward pass is called from (`pool.install(|| forward(..))`); called from
/// outside any pool they run on the calling thread. Both kinds, on any number of threads, give
/// the same bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    Reference,
    Fast,
}
