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
//! ## Where each part lives, and the layering rule
//! Modules form layers; a module names (`use crate::...`) only modules of **lower** layers,
//! never one beside or above it (`tests/tests/layering.rs` reads the source and enforces this).
//! A type lives in the lowest layer that needs it.
//!
//! | layer | modules | what |
//! |---|---|---|
//! | 0 | [`error`], [`rng`], [`buffers`], [`list`] | the error type, the seeded generator, the buffer cache, inline lists (loading without allocation) |
//! | 1 | [`kernels`], [`tensor`], [`format`], [`geometry`] | every computed number (`kernels::reference`, `kernels::nchw` for training, `kernels::nhwc` for the engine, `kernels::simd`); the tensor type; file formats (no_std reader, checksum); 4-point, DLT, RANSAC, warps |
//! | 2 | [`ops`] | tensor-level ops with shape checks, forward and backward |
//! | 3 | `autodiff` | the tape and the parameter store it reads |
//! | 4 | `nn` | layers with parameters, SGD, Adam, schedules |
//! | 5 | [`model`] | HomographyNet: its config (parsed from a file's metadata here), heads, presets, the training graph |
//! | 6 | [`infer`] | the planned forward engine, f32 and int8, BatchNorm folding at load |
//! | 7 | [`quant`] | calibration and quantisation into an int8 file (runs the f32 engine) |
//!
//! ## Features
//! | feature | default | adds |
//! |---|---|---|
//! | `std` | yes | `std::error::Error`, run-time CPU detection (AVX-512 GEMM, matrixmultiply's AVX-512 kernel), thread-local packing buffers |
//! | `rayon` | yes (implies `std`) | parallel kernels |
//! | `ndarray` | no (homnet-train turns it on) | zero-copy views between [`Tensor`] and `ndarray` arrays (`tensor::ndarray`); no_std-compatible |
//! | `autodiff` | yes | the tape ([`autodiff`]), layers with gradients ([`nn`]), SGD |
//!
//! Without default features the crate is `#![no_std]` + `alloc` and builds for bare-metal
//! targets (CI builds it for `thumbv7em-none-eabihf`).

#![no_std]
#![forbid(unsafe_op_in_unsafe_fn)]
#![warn(missing_docs)]

extern crate alloc;
extern crate no_std_compat as std;

pub mod buffers;
pub mod error;
pub mod format;
pub mod geometry;
pub mod infer;
pub mod kernels;
pub mod list;
pub mod model;
pub mod ops;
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
