//! Conversions between [`Tensor`] and `ndarray` arrays (feature `ndarray`).
//!
//! A `Tensor` is always contiguous and row-major (NCHW for 4-d), which is ndarray's standard
//! layout, so:
//!
//! | from | to | cost |
//! |---|---|---|
//! | `&Tensor` | [`ArrayViewD`] ([`Tensor::view`]) | none: a view of the same memory |
//! | `&mut Tensor` | [`ArrayViewMutD`] ([`Tensor::view_mut`]) | none |
//! | `Tensor` | [`ArrayD`] ([`Tensor::into_ndarray`]) | none: the buffer moves |
//! | [`ArrayD`] in standard layout, no offset | `Tensor` ([`Tensor::from_ndarray`]) | none: the buffer moves |
//! | any other [`ArrayD`], or an [`ArrayViewD`] | `Tensor` ([`Tensor::from_ndarray`], [`Tensor::from_view`]) | one copy, in logical (row-major) order |
//!
//! A `Tensor` owns its buffer, so building one from a view always copies; the checks of
//! [`Tensor::new`] (element limit) apply to every conversion into a `Tensor`.

use super::Tensor;
use crate::error::{Error, Result};
use ndarray::{ArrayD, ArrayViewD, ArrayViewMutD, IxDyn};
use std::prelude::v1::*;

fn layout_error(detail: String) -> Error {
    Error::InvalidArgument { op: "tensor::ndarray", detail }
}

impl Tensor {
    /// A zero-copy view of the tensor as an n-d array of its shape.
    pub fn view(&self) -> ArrayViewD<'_, f32> {
        ArrayViewD::from_shape(IxDyn(self.shape()), self.data()).expect("a Tensor's length matches its shape")
    }

    /// A zero-copy mutable view of the tensor as an n-d array of its shape.
    pub fn view_mut(&mut self) -> ArrayViewMutD<'_, f32> {
        let shape = IxDyn(self.shape());
        ArrayViewMutD::from_shape(shape, self.data_mut()).expect("a Tensor's length matches its shape")
    }

    /// The tensor as an owned n-d array, moving its buffer (no copy).
    pub fn into_ndarray(self) -> ArrayD<f32> {
        let shape = IxDyn(self.shape());
        ArrayD::from_shape_vec(shape, self.into_data()).expect("a Tensor's length matches its shape")
    }

    /// A tensor from an owned n-d array: the buffer moves when the array is in standard
    /// (row-major, contiguous) layout and starts at its buffer's first element; otherwise the
    /// elements are copied in logical order.
    pub fn from_ndarray(a: ArrayD<f32>) -> Result<Tensor> {
        let shape: Vec<usize> = a.shape().to_vec();
        if a.is_standard_layout() {
            let (data, offset) = a.into_raw_vec_and_offset();
            match offset {
                Some(0) | None if data.len() == shape.iter().product::<usize>() => return Tensor::new(&shape, data),
                _ => {
                    // A sliced array in standard layout: copy the visible part.
                    let off = offset.unwrap_or(0);
                    let n: usize = shape.iter().product();
                    let part = data.get(off..off + n).ok_or_else(|| {
                        layout_error(format!(
                            "array of shape {shape:?} at offset {off} outside its {} elements",
                            data.len()
                        ))
                    })?;
                    return Tensor::new(&shape, part.to_vec());
                }
            }
        }
        Tensor::from_view(a.view())
    }

    /// A tensor holding a copy of the view's elements, in logical (row-major) order.
    pub fn from_view(v: ArrayViewD<'_, f32>) -> Result<Tensor> {
        let shape: Vec<usize> = v.shape().to_vec();
        super::numel_checked("Tensor::from_view", &shape)?;
        let data: Vec<f32> = match v.as_slice() {
            Some(s) => s.to_vec(),
            None => v.iter().copied().collect(),
        };
        Tensor::new(&shape, data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{s, Array, Axis};

    fn sample() -> Tensor {
        Tensor::from_fn(&[2, 3, 4, 5], |i| i as f32 * 0.5 - 7.0).unwrap()
    }

    #[test]
    fn views_share_memory_and_index_as_nchw() {
        let mut t = sample();
        let v = t.view();
        assert_eq!(v.shape(), &[2, 3, 4, 5]);
        assert_eq!(v.as_ptr(), t.data().as_ptr());
        // NCHW row-major: [n][c][h][w] at ((n * C + c) * H + h) * W + w.
        assert_eq!(v[[1, 2, 3, 4]], t.data()[((3 + 2) * 4 + 3) * 5 + 4]);
        t.view_mut()[[0, 1, 2, 3]] = 99.0;
        assert_eq!(t.data()[(4 + 2) * 5 + 3], 99.0);
    }

    #[test]
    fn owned_round_trip_moves_the_buffer() {
        let t = sample();
        let (ptr, expected) = (t.data().as_ptr(), t.data().to_vec());
        let a = t.into_ndarray();
        assert_eq!(a.as_ptr(), ptr);
        let back = Tensor::from_ndarray(a).unwrap();
        assert_eq!(back.data().as_ptr(), ptr);
        assert_eq!(back.data(), &expected[..]);
        assert_eq!(back.shape(), &[2, 3, 4, 5]);
    }

    #[test]
    fn non_standard_layouts_are_copied_in_logical_order() {
        let a = Array::from_shape_fn((3, 4), |(i, j)| (10 * i + j) as f32);
        // Transposed: column-major memory.
        let t = Tensor::from_ndarray(a.t().to_owned().into_dyn()).unwrap();
        assert_eq!(t.shape(), &[4, 3]);
        assert_eq!(t.data()[..4], [0.0, 10.0, 20.0, 1.0]);
        let t = Tensor::from_view(a.t().into_dyn()).unwrap();
        assert_eq!(t.data()[..4], [0.0, 10.0, 20.0, 1.0]);
        // A strided slice and a sliced owned array with an offset.
        let t = Tensor::from_view(a.slice(s![.., 1..;2]).into_dyn()).unwrap();
        assert_eq!(t.data(), &[1.0, 3.0, 11.0, 13.0, 21.0, 23.0]);
        let mut owned = a.clone().into_dyn();
        owned.slice_axis_inplace(Axis(0), (1..).into());
        let t = Tensor::from_ndarray(owned).unwrap();
        assert_eq!(t.shape(), &[2, 4]);
        assert_eq!(t.data()[0], 10.0);
        assert_eq!(t.data()[7], 23.0);
    }
}
