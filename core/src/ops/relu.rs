//! ReLU: y = max(x, 0); backward passes the gradient where y > 0 (subgradient 0 at 0).

use super::check_grad;
use crate::error::Result;
use crate::kernels::nchw::{pointwise, ElemGrad};
use crate::tensor::Tensor;

const OP: &str = "relu";

/// y = max(x, 0), element-wise; x must be finite.
pub fn forward(x: &Tensor) -> Result<Tensor> {
    let mut y = Tensor::for_overwrite(x.shape())?;
    pointwise::relu_forward(x.data(), y.data_mut());
    Ok(y)
}

/// d_x = d_y * \[y > 0\], from the forward *output* y, stored as `grad`'s mode says.
pub fn backward(y: &Tensor, grad: ElemGrad<'_, Tensor>) -> Result<()> {
    check_grad(OP, y.shape(), &grad)?;
    pointwise::relu_backward(y.data(), grad.into_slices());
    Ok(())
}
