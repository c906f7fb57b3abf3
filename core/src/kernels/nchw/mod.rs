//! The training side's kernels (`ops/` wraps them with shape checks, `autodiff/` records them):
//! f32 NCHW batches, each op forward and backward, parallel over disjoint outputs with a work
//! split that does not depend on the thread count. Each has a plain-loop twin in
//! [`super::reference`].
//!
//! - [`conv`]: convolution by [`im2col`] + [`gemm`] (own AVX-512 / AVX2 micro-kernels where the
//!   CPU has them, `matrixmultiply` otherwise), and its backward pass; [`weight_grad`]: a "same"
//!   conv's weight gradient read straight from the image (AVX-512F).
//! - [`norm`]: BatchNorm statistics, normalisation and backward; [`maxpool`]: 2x2 max pool;
//!   [`pointwise`]: ReLU, dropout masks and other element-wise passes.

pub mod avgpool;
pub mod conv;
pub mod depthwise;
pub mod gemm;
pub mod im2col;
pub mod maxpool;
pub mod norm;
pub mod pointwise;
pub mod weight_grad;
pub mod winograd;

use crate::error::{Error, Result};
use std::prelude::v1::*;

/// How a backward kernel writes an input gradient.
#[derive(Debug)]
pub enum GradOut<T> {
    /// Add into the existing values (`+=`), the general case.
    Accumulate(T),
    /// Write every element, ignoring the prior contents: for a gradient nobody has started yet,
    /// so the buffer needs no zeroing pass.
    Overwrite(T),
}

impl<T> GradOut<T> {
    /// True for `Overwrite`.
    pub fn is_overwrite(&self) -> bool {
        matches!(self, GradOut::Overwrite(_))
    }

    /// The buffer, whichever the mode.
    pub fn get(&self) -> &T {
        match self {
            GradOut::Accumulate(t) | GradOut::Overwrite(t) => t,
        }
    }

    /// The buffer, the mode dropped.
    pub fn into_inner(self) -> T {
        match self {
            GradOut::Accumulate(t) | GradOut::Overwrite(t) => t,
        }
    }

    /// The same mode over `f` of the buffer.
    pub fn map<U>(self, f: impl FnOnce(T) -> U) -> GradOut<U> {
        match self {
            GradOut::Accumulate(t) => GradOut::Accumulate(f(t)),
            GradOut::Overwrite(t) => GradOut::Overwrite(f(t)),
        }
    }
}

/// The gradient buffers of a shape-preserving (element-wise) backward pass: the output gradient
/// and the input gradient apart, dx written as its [`GradOut`] says; or the output gradient's own
/// buffer turned into the input gradient in place, for an input whose gradient nobody has started
/// (the tape hands its buffer over and saves an allocation and a pass). One mechanism for every
/// element-wise op: each has one kernel, and the three modes differ only in how a value is stored.
#[derive(Debug)]
pub enum ElemGrad<'a, T: ?Sized> {
    /// dy read, dx accumulated or overwritten.
    Apart {
        /// The output gradient.
        dy: &'a T,
        /// The input gradient, accumulated or overwritten.
        dx: GradOut<&'a mut T>,
    },
    /// The buffer holds dy on entry and dx on return.
    InPlace(&'a mut T),
}

/// The geometry of a 2-d convolution over NCHW input with an [M, C, KH, KW] weight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvShape {
    /// Batch.
    pub n: usize,
    /// Input channels.
    pub c: usize,
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Output channels.
    pub m: usize,
    /// Kernel height.
    pub kh: usize,
    /// Kernel width.
    pub kw: usize,
    /// Stride in both directions.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
    /// Output height.
    pub oh: usize,
    /// Output width.
    pub ow: usize,
}

impl ConvShape {
    /// Validates the geometry: positive sizes, stride >= 1, and a kernel that fits the padded
    /// input. Output size is `(h + 2 pad - kh) / stride + 1` (floor), as in PyTorch.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        n: usize,
        c: usize,
        h: usize,
        w: usize,
        m: usize,
        kh: usize,
        kw: usize,
        stride: usize,
        pad: usize,
    ) -> Result<ConvShape> {
        let op = "conv2d";
        if n == 0 || c == 0 || h == 0 || w == 0 || m == 0 || kh == 0 || kw == 0 {
            return Err(Error::Empty { op, what: "input or weight (a dimension is zero)" });
        }
        if stride == 0 {
            return Err(Error::InvalidArgument { op, detail: "stride must be at least 1".into() });
        }
        if h + 2 * pad < kh || w + 2 * pad < kw {
            return Err(Error::InvalidArgument {
                op,
                detail: format!("kernel {kh}x{kw} is larger than the padded input {}x{}", h + 2 * pad, w + 2 * pad),
            });
        }
        if pad >= kh.max(kw) {
            return Err(Error::InvalidArgument {
                op,
                detail: format!("padding {pad} must be smaller than the kernel {kh}x{kw}"),
            });
        }
        let oh = (h + 2 * pad - kh) / stride + 1;
        let ow = (w + 2 * pad - kw) / stride + 1;
        Ok(ConvShape { n, c, h, w, m, kh, kw, stride, pad, oh, ow })
    }

    /// Rows of the im2col matrix: C * KH * KW.
    pub fn k(&self) -> usize {
        self.c * self.kh * self.kw
    }

    /// Output pixels per sample: OH * OW.
    pub fn pixels(&self) -> usize {
        self.oh * self.ow
    }

    /// Multiply-adds * 2 of the forward pass.
    pub fn flops(&self) -> f64 {
        2.0 * (self.n * self.m * self.pixels() * self.k()) as f64
    }
}
