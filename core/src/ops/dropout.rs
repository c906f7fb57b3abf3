//! Inverted dropout: in training each element is zeroed with probability p and the survivors are
//! scaled by 1/(1-p), so eval mode is the identity. The mask is a pure function of the given
//! `Rng` (element i uses stream i / 16384 of it), whatever the thread count.

use super::check_grad;
use crate::error::{Error, Result};
use crate::kernels::nchw::{pointwise, ElemGrad};
use crate::rng::Rng;
use crate::tensor::Tensor;
use std::prelude::v1::*;

const OP: &str = "dropout";

/// Accepts a drop probability in [0, 1).
pub fn check_p(p: f32) -> Result<()> {
    if (0.0..1.0).contains(&p) {
        Ok(())
    } else {
        Err(Error::InvalidArgument { op: OP, detail: format!("drop probability must be in [0, 1), got {p}") })
    }
}

/// Returns y and the scaled mask (0 or 1/(1-p) per element).
pub fn forward(x: &Tensor, p: f32, rng: &Rng) -> Result<(Tensor, Vec<f32>)> {
    check_p(p)?;
    let mut mask = vec![0.0f32; x.numel()];
    pointwise::dropout_mask(p, rng, &mut mask);
    let mut y = Tensor::for_overwrite(x.shape())?;
    pointwise::mul_mask(x.data(), &mask, y.data_mut());
    Ok((y, mask))
}

/// d_x = d_y * mask, stored as `grad`'s mode says.
pub fn backward(mask: &[f32], grad: ElemGrad<'_, Tensor>) -> Result<()> {
    let (dy_shape, _) = grad.shapes();
    let n: usize = dy_shape.iter().product();
    check_grad(OP, dy_shape, &grad)?;
    if mask.len() != n {
        return Err(Error::Shape {
            op: OP,
            expected: format!("a mask of {n} elements"),
            got: format!("{} elements", mask.len()),
        });
    }
    pointwise::mask_backward(mask, grad.into_slices());
    Ok(())
}
