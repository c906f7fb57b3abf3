//! 2x2 max pooling with stride 2 over NCHW: [N, C, H, W] -> [N, C, H/2, W/2] (floor). The
//! forward pass returns, per output, the window position (0..4, 2*dy + dx) it took; ties go to
//! the first position in row-major order. Backward routes each gradient to that position.

use super::expect;
use crate::error::{Error, Result};
use crate::kernels::nchw::{maxpool, GradOut};
use crate::tensor::Tensor;
use std::prelude::v1::*;

const OP: &str = "maxpool2";

/// 2x2 max pool, stride 2, of x [N, C, H, W] (H, W even): y and the argmax per output.
pub fn forward(x: &Tensor) -> Result<(Tensor, Vec<u8>)> {
    let (n, c, h, w) = x.dims4(OP)?;
    if h < 2 || w < 2 {
        return Err(Error::InvalidArgument {
            op: OP,
            detail: format!("input {:?} is smaller than the 2x2 window", x.shape()),
        });
    }
    let mut y = Tensor::for_overwrite(&[n, c, h / 2, w / 2])?;
    let mut argmax = vec![0u8; y.numel()];
    maxpool::maxpool2_forward(n * c, h, w, x.data(), y.data_mut(), &mut argmax);
    Ok((y, argmax))
}

/// d_x += the output gradient routed through `argmax` (from `forward` on an input of x's
/// shape); with `GradOut::Overwrite`, d_x is overwritten instead.
pub fn backward(x_shape: &[usize], argmax: &[u8], d_y: &Tensor, d_x: GradOut<&mut Tensor>) -> Result<()> {
    let (n, c, h, w) = match *x_shape {
        [n, c, h, w] => (n, c, h, w),
        _ => return Err(Error::Shape { op: OP, expected: "a 4-d input shape".into(), got: format!("{x_shape:?}") }),
    };
    expect(OP, "output gradient", d_y, &[n, c, h / 2, w / 2])?;
    expect(OP, "input gradient", d_x.get(), x_shape)?;
    if argmax.len() != d_y.numel() || argmax.iter().any(|&a| a > 3) {
        return Err(Error::InvalidArgument {
            op: OP,
            detail: format!("argmax must hold {} window positions in 0..4", d_y.numel()),
        });
    }
    maxpool::maxpool2_backward(n * c, h, w, argmax, d_y.data(), d_x.map(|t| t.data_mut()));
    Ok(())
}
