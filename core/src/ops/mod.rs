//! The training ops at tensor level: shape-checked forward and backward functions over
//! [`Tensor`]s, one file per op. They validate and then call the fast kernels in
//! [`crate::kernels`]; the tape (`autodiff`) records them. Backward functions *accumulate* into
//! the gradient tensors they are given (`+=`), and `d_` names a gradient.
//!
//! Values are checked for NaN/Inf where they enter a computation (tape inputs, targets and
//! parameters) and where they leave it (the loss and every parameter gradient): finite inputs can
//! only turn non-finite inside by overflow, which then surfaces in the loss. The op functions
//! themselves check shapes and arguments, not values, so the hot path reads each tensor once.

pub mod avgpool;
pub mod batchnorm;
pub mod conv2d;
pub mod depthwise;
pub mod dropout;
pub mod linear;
pub mod loss;
pub mod maxpool;
pub mod relu;

use crate::error::{shape_str, Error, Result};
use crate::kernels::nchw::ElemGrad;
use crate::tensor::Tensor;
use std::prelude::v1::*;

/// Fails with a shape error unless `t` has exactly `shape`.
/// The ops take tensors; the kernels take slices.
impl<'a> ElemGrad<'a, Tensor> {
    /// The same buffers as slices.
    pub fn into_slices(self) -> ElemGrad<'a, [f32]> {
        match self {
            ElemGrad::Apart { dy, dx } => ElemGrad::Apart { dy: dy.data(), dx: dx.map(|t| t.data_mut()) },
            ElemGrad::InPlace(g) => ElemGrad::InPlace(g.data_mut()),
        }
    }

    /// Shape of the output gradient and, apart, of the input gradient.
    pub fn shapes(&self) -> (&[usize], &[usize]) {
        match self {
            ElemGrad::Apart { dy, dx } => (dy.shape(), dx.get().shape()),
            ElemGrad::InPlace(g) => (g.shape(), g.shape()),
        }
    }
}

/// Checks an element-wise backward's gradient buffers against the forward's shape.
pub(crate) fn check_grad(op: &'static str, shape: &[usize], grad: &ElemGrad<'_, Tensor>) -> Result<()> {
    match grad {
        ElemGrad::Apart { dy, dx } => {
            expect(op, "output gradient", dy, shape)?;
            expect(op, "input gradient", dx.get(), shape)
        }
        ElemGrad::InPlace(g) => expect(op, "output gradient", g, shape),
    }
}

pub(crate) fn expect(op: &'static str, what: &str, t: &Tensor, shape: &[usize]) -> Result<()> {
    if t.shape() == shape {
        Ok(())
    } else {
        Err(Error::Shape { op, expected: format!("{what} of shape {}", shape_str(shape)), got: shape_str(t.shape()) })
    }
}
