//! The one place where numbers are computed. The training ops (`ops/`, which add the tape) and
//! any forward-only engine call these kernels, so there is one conv, not two to keep in step.
//!
//! - [`reference`]: plain loops, the specification and the auditor's copy of every op.
//! - [`gemm`]: the GEMM behind convolution and linear layers (own AVX-512 kernel where the CPU
//!   has it, `matrixmultiply` otherwise).
//! - [`im2col`]: the lowering of convolution to GEMM, and its adjoint `col2im`.
//! - [`int8_taps`]: direct int8 conv tap by tap for narrow inputs (the first layer).
//! - [`winograd`]: exact integer Winograd F(2x2, 3x3) for the int8 engine's convolutions.
//! - [`conv`], [`norm`], [`pool`], [`pointwise`]: the fast kernels, parallel over disjoint
//!   outputs with a work split that does not depend on the thread count.
//!
//! Every kernel here works on plain slices whose sizes the caller has validated (the `ops/`
//! layer checks shapes and returns errors); kernels assert their preconditions with
//! `debug_assert!` and index-checked slicing, so a bug is a panic, never a wrong number.

/// The register-tile walk every dot kernel shares: tiles of up to 4 weight rows x 2 columns over
/// a rows x cols output, calling `tile::<R, C ...>(args)` with the tile's constant size (so
/// its accumulators stay in registers). `(r, c)` name the tile's corner in `args`; the tokens
/// in brackets follow `R, C` in the generic list (e.g. `[, NONNEG]`). Expands inside the
/// caller, so the tile calls inherit its `#[target_feature]`s and inline; the caller wraps it in
/// `unsafe` when the tiles are unsafe.
#[allow(unused_macros)] // no dot kernel of its kind on some targets (32-bit Arm)
macro_rules! tiles_4x2 {
    ($rows:expr, $cols:expr, ($r:ident, $c:ident) => $tile:ident [$($gen:tt)*] ($($arg:expr),* $(,)?)) => {{
        let (rows, cols) = ($rows, $cols);
        let mut $c = 0;
        while $c < cols {
            let cn = (cols - $c).min(2);
            let mut $r = 0;
            while $r < rows {
                let rn = (rows - $r).min(4);
                match (rn, cn) {
                    (4, 2) => $tile::<4, 2 $($gen)*>($($arg),*),
                    (4, _) => $tile::<4, 1 $($gen)*>($($arg),*),
                    (3, 2) => $tile::<3, 2 $($gen)*>($($arg),*),
                    (3, _) => $tile::<3, 1 $($gen)*>($($arg),*),
                    (2, 2) => $tile::<2, 2 $($gen)*>($($arg),*),
                    (2, _) => $tile::<2, 1 $($gen)*>($($arg),*),
                    (_, 2) => $tile::<1, 2 $($gen)*>($($arg),*),
                    _ => $tile::<1, 1 $($gen)*>($($arg),*),
                }
                $r += rn;
            }
            $c += cn;
        }
    }};
}

pub mod conv;
pub mod dots_f32;
pub mod gemm;
pub mod im2col;
pub mod int8;
pub mod int8_taps;
pub mod norm;
pub mod par;
pub mod pointwise;
pub mod pool;
pub mod reference;
pub mod simd;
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
    pub fn is_overwrite(&self) -> bool {
        matches!(self, GradOut::Overwrite(_))
    }

    pub fn get(&self) -> &T {
        match self {
            GradOut::Accumulate(t) | GradOut::Overwrite(t) => t,
        }
    }

    pub fn into_inner(self) -> T {
        match self {
            GradOut::Accumulate(t) | GradOut::Overwrite(t) => t,
        }
    }

    pub fn map<U>(self, f: impl FnOnce(T) -> U) -> GradOut<U> {
        match self {
            GradOut::Accumulate(t) => GradOut::Accumulate(f(t)),
            GradOut::Overwrite(t) => GradOut::Overwrite(f(t)),
        }
    }
}

/// The geometry of a 2-d convolution over NCHW input with an [M, C, KH, KW] weight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvShape {
    pub n: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub m: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: usize,
    pub pad: usize,
    pub oh: usize,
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
