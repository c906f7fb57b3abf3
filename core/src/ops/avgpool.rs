//! Global average pooling over NCHW: [N, C, H, W] -> [N, C, 1, 1], each plane's mean.

use super::expect;
use crate::error::{Error, Result};
use crate::kernels::nchw::{avgpool, GradOut};
use crate::tensor::Tensor;
use std::prelude::v1::*;

const OP: &str = "global_avg_pool";

/// The mean of every plane of x [N, C, H, W], as [N, C, 1, 1].
pub fn forward(x: &Tensor) -> Result<Tensor> {
    let (n, c, h, w) = x.dims4(OP)?;
    if h * w == 0 {
        return Err(Error::InvalidArgument { op: OP, detail: format!("input {:?} has empty planes", x.shape()) });
    }
    let mut y = Tensor::for_overwrite(&[n, c, 1, 1])?;
    avgpool::global_avg_pool_forward(n * c, h * w, x.data(), y.data_mut());
    Ok(y)
}

/// d_x (+)= d_y spread evenly over each plane of an input of shape `x_shape`.
pub fn backward(x_shape: &[usize], d_y: &Tensor, d_x: GradOut<&mut Tensor>) -> Result<()> {
    let (n, c, h, w) = match *x_shape {
        [n, c, h, w] if h * w > 0 => (n, c, h, w),
        _ => return Err(Error::Shape { op: OP, expected: "a 4-d input shape".into(), got: format!("{x_shape:?}") }),
    };
    expect(OP, "output gradient", d_y, &[n, c, 1, 1])?;
    expect(OP, "input gradient", d_x.get(), x_shape)?;
    avgpool::global_avg_pool_backward(n * c, h * w, d_y.data(), d_x.map(|t| t.data_mut()));
    Ok(())
}
