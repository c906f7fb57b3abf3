//! Fully connected layer: x [N, I], w [O, I] (PyTorch layout), b \[O\] -> y [N, O] = x w^T + b.
//! The GEMMs split the large dimension (O or I) across threads in fixed blocks.

use super::expect;
use crate::error::Result;
use crate::kernels::nchw::gemm::{sgemm_par_cols, sgemv};
use crate::kernels::par;
use crate::tensor::Tensor;
use std::prelude::v1::*;

const OP: &str = "linear";
/// Up to this batch size the forward pass runs as matrix-vector products.
const GEMV_MAX_BATCH: usize = 2;
/// Columns of the output per parallel task.
const COLS_PER_TASK: usize = 96;

fn dims(x: &Tensor, w: &Tensor) -> Result<(usize, usize, usize)> {
    let (n, i) = x.dims2(OP)?;
    let (o, wi) = w.dims2(OP)?;
    if wi != i || n == 0 || i == 0 || o == 0 {
        return Err(crate::Error::Shape {
            op: OP,
            expected: format!("non-empty input [N, I] and weight [O, I] with the same I (input {:?})", x.shape()),
            got: format!("weight {:?}", w.shape()),
        });
    }
    Ok((n, i, o))
}

/// y = x w^T + b for x [N, I], w [O, I], b \[O\]; shapes checked.
pub fn forward(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    let (n, i, o) = dims(x, w)?;
    if let Some(b) = b {
        expect(OP, "bias", b, &[o])?;
    }
    let mut y = Tensor::for_overwrite(&[n, o])?;
    if n <= GEMV_MAX_BATCH {
        // A few samples: one matrix-vector product each, streaming w once per sample.
        for (xs, ys) in x.data().chunks_exact(i).zip(y.data_mut().chunks_exact_mut(o)) {
            sgemv(o, i, w.data(), xs, ys, false);
        }
    } else {
        // y[N, O] = x[N, I] * w^T[I, O]
        sgemm_par_cols(n, o, i, x.data(), i, 1, w.data(), 1, i, y.data_mut(), o, false, COLS_PER_TASK);
    }
    if let Some(b) = b {
        par::for_each_chunk_mut(y.data_mut(), o, |_, row| {
            for (v, &bv) in row.iter_mut().zip(b.data()) {
                *v += bv;
            }
        });
    }
    Ok(y)
}

/// Accumulates d_x (if given), d_w and d_b (if given).
pub fn backward(
    x: &Tensor,
    w: &Tensor,
    d_y: &Tensor,
    d_x: Option<&mut Tensor>,
    d_w: &mut Tensor,
    d_b: Option<&mut Tensor>,
) -> Result<()> {
    let (n, i, o) = dims(x, w)?;
    expect(OP, "output gradient", d_y, &[n, o])?;
    expect(OP, "weight gradient", d_w, w.shape())?;
    if let Some(d_x) = d_x {
        expect(OP, "input gradient", d_x, x.shape())?;
        // d_x[N, I] += d_y[N, O] * w[O, I]
        sgemm_par_cols(n, i, o, d_y.data(), o, 1, w.data(), i, 1, d_x.data_mut(), i, true, COLS_PER_TASK * 4);
    }
    // d_w[O, I] += d_y^T[O, N] * x[N, I]
    sgemm_par_cols(o, i, n, d_y.data(), 1, o, x.data(), i, 1, d_w.data_mut(), i, true, COLS_PER_TASK * 4);
    if let Some(d_b) = d_b {
        expect(OP, "bias gradient", d_b, &[o])?;
        for (j, db) in d_b.data_mut().iter_mut().enumerate() {
            let mut acc = 0.0f64;
            for s in 0..n {
                acc += d_y.data()[s * o + j] as f64;
            }
            *db += acc as f32;
        }
    }
    Ok(())
}
