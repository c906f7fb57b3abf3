//! Depthwise 2-d convolution: one filter per channel. x [N, C, H, W], w [C, 1, KH, KW], b \[C\]
//! -> y [N, C, OH, OW] with OH = (H + 2 pad - KH) / stride + 1 (floor), zero padding. See
//! `kernels::reference::depthwise_forward` for the formula.

use super::expect;
use crate::error::{Error, Result};
use crate::kernels::nchw::{depthwise, ConvShape, GradOut};
use crate::tensor::Tensor;
use std::prelude::v1::*;

const OP: &str = "depthwise_conv2d";

/// Validates the shapes and returns the geometry (`m == c`).
pub fn shape(x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: usize, pad: usize) -> Result<ConvShape> {
    let (n, c, h, wd) = x.dims4(OP)?;
    let (wc, one, kh, kw) = w.dims4(OP)?;
    if wc != c || one != 1 {
        return Err(Error::Shape {
            op: OP,
            expected: format!("weight [{c}, 1, KH, KW] (input is {:?})", x.shape()),
            got: format!("weight {:?}", w.shape()),
        });
    }
    if let Some(b) = b {
        expect(OP, "bias", b, &[c])?;
    }
    ConvShape::new(n, c, h, wd, c, kh, kw, stride, pad)
}

/// y = depthwise(x, w) + b; shapes checked, then the fast kernel.
pub fn forward(x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: usize, pad: usize) -> Result<Tensor> {
    let s = shape(x, w, b, stride, pad)?;
    let mut y = Tensor::for_overwrite(&[s.n, s.c, s.oh, s.ow])?;
    depthwise::depthwise_forward(&s, x.data(), w.data(), b.map(|b| b.data()), y.data_mut());
    Ok(y)
}

/// Accumulates d_x (if given; overwritten instead with `GradOut::Overwrite`), d_w and d_b (if
/// given) from the output gradient d_y.
#[allow(clippy::too_many_arguments)]
pub fn backward(
    x: &Tensor,
    w: &Tensor,
    stride: usize,
    pad: usize,
    d_y: &Tensor,
    d_x: Option<GradOut<&mut Tensor>>,
    d_w: &mut Tensor,
    d_b: Option<&mut Tensor>,
) -> Result<()> {
    let s = shape(x, w, None, stride, pad)?;
    super::conv2d::check_grads(OP, &s, x, w, d_y, d_x.as_ref(), d_w, d_b.as_deref())?;
    depthwise::depthwise_backward(
        &s,
        x.data(),
        w.data(),
        d_y.data(),
        d_x.map(|d| d.map(|t| t.data_mut())),
        d_w.data_mut(),
        d_b.map(|t| t.data_mut()),
    );
    Ok(())
}
