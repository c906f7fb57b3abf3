//! Inverted dropout: in training each element is zeroed with probability p and the survivors are
//! scaled by 1/(1-p), so eval mode is the identity. The mask is a pure function of the given
//! `Rng` (element i uses stream i / 16384 of it), whatever the thread count.

use super::expect;
use crate::error::{Error, Result};
use crate::kernels::nchw::pointwise;
use crate::rng::Rng;
use crate::tensor::Tensor;
use std::prelude::v1::*;

const OP: &str = "dropout";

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
    pointwise::mul_mask(x.data(), &mask, y.data_mut(), false);
    Ok((y, mask))
}

/// d_x += d_y * mask.
pub fn backward(mask: &[f32], d_y: &Tensor, d_x: &mut Tensor) -> Result<()> {
    expect(OP, "input gradient", d_x, d_y.shape())?;
    if mask.len() != d_y.numel() {
        return Err(Error::Shape {
            op: OP,
            expected: format!("a mask of {} elements", d_y.numel()),
            got: format!("{} elements", mask.len()),
        });
    }
    pointwise::mul_mask(d_y.data(), mask, d_x.data_mut(), true);
    Ok(())
}

/// Backward into a fresh input gradient: d_y becomes d_x = d_y * mask in place.
pub fn backward_inplace(mask: &[f32], d_y_to_d_x: &mut Tensor) -> Result<()> {
    if mask.len() != d_y_to_d_x.numel() {
        return Err(Error::Shape {
            op: OP,
            expected: format!("a mask of {} elements", d_y_to_d_x.numel()),
            got: format!("{} elements", mask.len()),
        });
    }
    pointwise::mul_mask_inplace(mask, d_y_to_d_x.data_mut());
    Ok(())
}
