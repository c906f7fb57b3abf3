//! # homnet-core
//!
//! The deep-learning core of homnet, written from scratch so every number can be audited:
//! tensors, kernels with naive references, tape autodiff, layers and the optimiser.
//!
//! ## Contract
//! - **Layout.** Tensors are f32, row-major and contiguous; 4-d tensors are NCHW. Linear weights
//!   are [out, in], conv weights [out, in, kh, kw] (PyTorch's layouts, so weights carry over).
//! - **Errors are values.** Public functions return [`Result`]; bad shapes, empty tensors,
//!   NaN/Inf where they enter or leave a computation and out-of-range labels are errors naming
//!   the op and the values. Kernels (`kernels::*`) take pre-validated slices and panic only on
//!   a caller bug.
//! - **Determinism.** One seeded [`Rng`], no global state; parallel work is split by problem
//!   size, never by thread count, so 1 and N threads give the same bits.
//! - **References.** Every fast kernel has a plain-loop twin in [`kernels::reference`]; the tests
//!   hold them equal.
//!
//! ## Features
//! | feature | default | adds |
//! |---|---|---|
//! | `std` | yes | `std::error::Error`, run-time CPU detection (AVX-512 GEMM, matrixmultiply's AVX-512 kernel), thread-local packing buffers |
//! | `rayon` | yes (implies `std`) | parallel kernels |
//! | `autodiff` | yes | the tape ([`autodiff`]), layers with gradients ([`nn`]), SGD |
//!
//! Without default features the crate is `#![no_std]` + `alloc` and builds for bare-metal
//! targets (CI builds it for `thumbv7em-none-eabihf`).

#![no_std]
#![forbid(unsafe_op_in_unsafe_fn)]

extern crate alloc;
extern crate no_std_compat as std;

pub mod error;
pub mod format;
pub mod geometry;
pub mod infer;
pub mod kernels;
pub mod model;
pub mod ops;
pub mod pool;
pub mod quant;
pub mod rng;
pub mod tensor;

#[cfg(feature = "autodiff")]
pub mod autodiff;
#[cfg(feature = "autodiff")]
pub mod nn;

pub use error::{Error, Result};
pub use rng::Rng;
pub use tensor::Tensor;
