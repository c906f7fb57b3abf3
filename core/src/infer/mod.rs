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
pub mod load;
pub mod mobile;
pub mod mobile_int8;
pub mod plan;
pub mod trace;

/// Kernel choice by measurement ([`int8::tune`]).
#[cfg(feature = "std")]
pub use int8::tune;
pub use plan::{Plan, Precision};

/// Which kernels to run: the plain loops on the calling thread (the specification), the fastest
/// this CPU has that give the same bits (the exact mode), or, for f32, a fast mode that trades
/// the bits for speed. With the `rayon` feature, the fast kernels spread over the threads of the
/// rayon pool the forward pass is called from (`pool.install(|| forward(..))`); called from
/// outside any pool they run on the calling thread. The f32 convs and the int8 channel and dot
/// kernels spread a layer over as many threads as the plan holds scratch slots for
/// ([`Plan::for_workers`]; [`Plan::new`] holds one: those layers then run on the calling thread,
/// for callers that run several passes at once); Winograd, taps and the FC layers split anyway.
///
/// | | f32 | int8 |
/// |---|---|---|
/// | `Reference` | the specification | the specification |
/// | `Fast` (exact mode) | the reference's bits, on any CPU and thread count: what a board computes | the reference's bits |
/// | `FastFma` (fast mode) | FMA and another summation order where AVX-512F exists (`kernels::nhwc::winograd_f32`, Winograd F(2x2, 3x3), for the 3x3 convs it is eligible for, `kernels::nhwc::channels_f32` for the others, `kernels::nhwc::gemv_f32` for the FC layers; `F32Model::fast_kernels` names each conv's), else `Fast`; within rounding of the reference (tests: 1e-4 of the output scale), the same bits on 1 or N threads of one CPU | as `Fast` (integer sums are exact in any order) |
///
/// `homnet eval`, `estimate`, `demo`, `quantize` (calibration) and the firmware profiles use the
/// exact mode; `homnet bench infer` times all three.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernels {
    /// The plain loops: the specification.
    Reference,
    /// The exact mode: the reference's bits, fast.
    Fast,
    /// The f32 fast mode: FMA and another summation order where AVX-512F exists.
    FastFma,
}
