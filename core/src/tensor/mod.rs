//! `Tensor`: a shape and a contiguous row-major `Vec<f32>`. Nothing clever: no strides, no views
//! that alias, no lazy ops. 4-d tensors are NCHW.

use crate::error::{shape_str, Error, Result};
use std::prelude::v1::*;

#[cfg(feature = "ndarray")]
pub mod ndarray;

/// Largest number of elements a tensor may hold (2^32 - 1): indices fit in u32 everywhere, and a
/// hostile shape cannot ask for unbounded memory.
pub const MAX_ELEMENTS: usize = u32::MAX as usize;

/// A shape and a contiguous row-major f32 buffer (see the module docs).
#[derive(Debug, PartialEq)]
pub struct Tensor {
    shape: Vec<usize>,
    data: Vec<f32>,
}

impl Clone for Tensor {
    fn clone(&self) -> Tensor {
        let mut data = crate::buffers::take_scratch(self.data.len());
        data.copy_from_slice(&self.data);
        Tensor { shape: self.shape.clone(), data }
    }
}

/// Large buffers go back to the cache in `crate::buffers` instead of the allocator.
impl Drop for Tensor {
    fn drop(&mut self) {
        crate::buffers::give(core::mem::take(&mut self.data));
    }
}

/// Number of elements of `shape`, or an error if it overflows or exceeds `MAX_ELEMENTS`.
pub fn numel_checked(op: &'static str, shape: &[usize]) -> Result<usize> {
    let mut n: usize = 1;
    for &d in shape {
        n = n.checked_mul(d).ok_or_else(|| Error::InvalidArgument {
            op,
            detail: format!("shape {} overflows usize", shape_str(shape)),
        })?;
    }
    if n > MAX_ELEMENTS {
        return Err(Error::InvalidArgument {
            op,
            detail: format!("shape {} has {n} elements, above the limit {MAX_ELEMENTS}", shape_str(shape)),
        });
    }
    Ok(n)
}

impl Tensor {
    /// A tensor of `shape` holding `data` (row-major). Fails if the lengths disagree.
    pub fn new(shape: &[usize], data: Vec<f32>) -> Result<Tensor> {
        let n = numel_checked("Tensor::new", shape)?;
        if n != data.len() {
            return Err(Error::Shape {
                op: "Tensor::new",
                expected: format!("{n} elements for shape {}", shape_str(shape)),
                got: format!("{} elements", data.len()),
            });
        }
        Ok(Tensor { shape: shape.to_vec(), data })
    }

    /// A tensor of `shape` filled with zeros.
    pub fn zeros(shape: &[usize]) -> Result<Tensor> {
        let n = numel_checked("Tensor::zeros", shape)?;
        Ok(Tensor { shape: shape.to_vec(), data: crate::buffers::take_zeroed(n) })
    }

    /// A tensor of `shape` whose contents are unspecified (finite but arbitrary): for kernels
    /// that overwrite every element. Reuses cached buffers (see `crate::buffers`).
    pub fn for_overwrite(shape: &[usize]) -> Result<Tensor> {
        let n = numel_checked("Tensor::for_overwrite", shape)?;
        Ok(Tensor { shape: shape.to_vec(), data: crate::buffers::take_scratch(n) })
    }

    /// A tensor of `shape` filled with `value`.
    pub fn full(shape: &[usize], value: f32) -> Result<Tensor> {
        let mut t = Tensor::zeros(shape)?;
        t.data.fill(value);
        Ok(t)
    }

    /// Element i (row-major) is `f(i)`.
    pub fn from_fn(shape: &[usize], f: impl FnMut(usize) -> f32) -> Result<Tensor> {
        let n = numel_checked("Tensor::from_fn", shape)?;
        Ok(Tensor { shape: shape.to_vec(), data: (0..n).map(f).collect() })
    }

    /// The shape.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Number of dimensions.
    pub fn rank(&self) -> usize {
        self.shape.len()
    }

    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.data.len()
    }

    /// The elements, row-major.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The elements, row-major, writable.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// The buffer, moved out.
    pub fn into_data(mut self) -> Vec<f32> {
        core::mem::take(&mut self.data)
    }

    /// The four dimensions of an NCHW tensor, or a shape error naming `op`.
    pub fn dims4(&self, op: &'static str) -> Result<(usize, usize, usize, usize)> {
        match self.shape[..] {
            [n, c, h, w] => Ok((n, c, h, w)),
            _ => Err(Error::Shape { op, expected: "a 4-d NCHW tensor".into(), got: shape_str(&self.shape) }),
        }
    }

    /// The two dimensions of a [rows, cols] tensor, or a shape error naming `op`.
    pub fn dims2(&self, op: &'static str) -> Result<(usize, usize)> {
        match self.shape[..] {
            [r, c] => Ok((r, c)),
            _ => Err(Error::Shape { op, expected: "a 2-d [rows, cols] tensor".into(), got: shape_str(&self.shape) }),
        }
    }

    /// The same data under another shape with the same element count.
    pub fn reshape(mut self, shape: &[usize]) -> Result<Tensor> {
        // (self is consumed; its buffer moves into the result.)
        let n = numel_checked("Tensor::reshape", shape)?;
        if n != self.data.len() {
            return Err(Error::Shape {
                op: "Tensor::reshape",
                expected: format!("{} elements", self.data.len()),
                got: format!("shape {} with {n} elements", shape_str(shape)),
            });
        }
        self.shape = shape.to_vec();
        Ok(self)
    }

    /// Fails with `NonFinite` naming `op` if any element is NaN or infinite.
    pub fn check_finite(&self, op: &'static str, what: &'static str) -> Result<()> {
        crate::error::check_finite(op, what, &self.data)
    }

    /// Fails with `Empty` naming `op` if the tensor has no elements.
    pub fn check_nonempty(&self, op: &'static str, what: &'static str) -> Result<()> {
        if self.data.is_empty() {
            Err(Error::Empty { op, what })
        } else {
            Ok(())
        }
    }

    /// `self += other`, element-wise; shapes must match.
    pub fn add_assign(&mut self, other: &Tensor) -> Result<()> {
        crate::error::expect_shape("Tensor::add_assign", &other.shape, &self.shape)?;
        for (a, b) in self.data.iter_mut().zip(&other.data) {
            *a += *b;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shape_checks_are_errors() {
        assert!(Tensor::new(&[2, 3], vec![0.0; 5]).is_err());
        assert!(Tensor::zeros(&[usize::MAX, 2]).is_err());
        assert!(Tensor::zeros(&[1 << 20, 1 << 13]).is_err());
        let t = Tensor::zeros(&[2, 3]).unwrap();
        assert!(t.dims4("x").is_err());
        assert!(t.clone().reshape(&[7]).is_err());
        assert_eq!(t.reshape(&[3, 2]).unwrap().shape(), &[3, 2]);
        let mut bad = Tensor::zeros(&[3]).unwrap();
        bad.data_mut()[1] = f32::NAN;
        let e = bad.check_finite("op", "input").unwrap_err();
        assert!(matches!(e, Error::NonFinite { index: 1, .. }));
    }
}
