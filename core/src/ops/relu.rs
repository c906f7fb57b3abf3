//! ReLU: y = max(x, 0); backward passes the gradient where y > 0 (subgradient 0 at 0).

use super::expect;
use crate::error::Result;
use crate::kernels::nchw::pointwise;
use crate::tensor::Tensor;

const OP: &str = "relu";

pub fn forward(x: &Tensor) -> Result<Tensor> {
    let mut y = Tensor::for_overwrite(x.shape())?;
    pointwise::relu_forward(x.data(), y.data_mut());
    Ok(y)
}

/// d_x += d_y * [y > 0], from the forward *output* y.
pub fn backward(y: &Tensor, d_y: &Tensor, d_x: &mut Tensor) -> Result<()> {
    expect(OP, "output gradient", d_y, y.shape())?;
    expect(OP, "input gradient", d_x, y.shape())?;
    pointwise::relu_backward(y.data(), d_y.data(), d_x.data_mut());
    Ok(())
}

/// Backward into a fresh input gradient: d_y becomes d_x in place.
pub fn backward_inplace(y: &Tensor, d_y_to_d_x: &mut Tensor) -> Result<()> {
    expect(OP, "output gradient", d_y_to_d_x, y.shape())?;
    pointwise::relu_backward_inplace(y.data(), d_y_to_d_x.data_mut());
    Ok(())
}
