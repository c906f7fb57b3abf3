//! 2-d convolution. x [N, C, H, W], w [M, C, KH, KW], b \[M\] -> y [N, M, OH, OW] with
//! OH = (H + 2 pad - KH) / stride + 1 (floor), zero padding. See `kernels::reference` for the
//! formula.

use super::expect;
use crate::error::Result;
use crate::kernels::nchw::{conv, ConvShape, GradOut};
use crate::tensor::Tensor;
use std::prelude::v1::*;

const OP: &str = "conv2d";

/// Validates the shapes and returns the geometry.
pub fn shape(x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: usize, pad: usize) -> Result<ConvShape> {
    let (n, c, h, wd) = x.dims4(OP)?;
    let (m, wc, kh, kw) = w.dims4(OP)?;
    if wc != c {
        return Err(crate::Error::Shape {
            op: OP,
            expected: format!("weight with {c} input channels (input is {:?})", x.shape()),
            got: format!("weight {:?}", w.shape()),
        });
    }
    if let Some(b) = b {
        expect(OP, "bias", b, &[m])?;
    }
    ConvShape::new(n, c, h, wd, m, kh, kw, stride, pad)
}

/// y = conv(x, w) + b for x [N, C, H, W], w [M, C, KH, KW], b \[M\]; shapes checked, then the im2col + GEMM kernel.
pub fn forward(x: &Tensor, w: &Tensor, b: Option<&Tensor>, stride: usize, pad: usize) -> Result<Tensor> {
    let s = shape(x, w, b, stride, pad)?;
    let mut y = Tensor::for_overwrite(&[s.n, s.m, s.oh, s.ow])?;
    conv::conv2d_forward(&s, x.data(), w.data(), b.map(|b| b.data()), y.data_mut());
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
    check_grads(OP, &s, x, w, d_y, d_x.as_ref(), d_w, d_b.as_deref())?;
    conv::conv2d_backward(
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

/// Checks a convolution's gradient buffers against its geometry (output, weight, input and bias
/// gradients; the last two when given). Shared by [`super::depthwise`].
#[allow(clippy::too_many_arguments)]
pub(crate) fn check_grads(
    op: &'static str,
    s: &ConvShape,
    x: &Tensor,
    w: &Tensor,
    d_y: &Tensor,
    d_x: Option<&GradOut<&mut Tensor>>,
    d_w: &Tensor,
    d_b: Option<&Tensor>,
) -> Result<()> {
    expect(op, "output gradient", d_y, &[s.n, s.m, s.oh, s.ow])?;
    expect(op, "weight gradient", d_w, w.shape())?;
    if let Some(d) = d_x {
        expect(op, "input gradient", d.get(), x.shape())?;
    }
    if let Some(d) = d_b {
        expect(op, "bias gradient", d, &[s.m])?;
    }
    Ok(())
}
