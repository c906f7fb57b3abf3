//! Starting a wider network from a narrower one's weights without changing what it computes
//! (`homnet train --init-from` with `--convs` / `--fc` wider than the source file's).
//!
//! A tensor of the wider network whose every dimension is at least the source's takes the source
//! in its leading block. For a weight `[O, I, ...]` (conv `[M, C, 3, 3]`, linear `[out, in]`):
//!
//! - `a < o, b < i`: the source's value;
//! - `a < o, b >= i` (an old output reading a new input channel or feature): zero, so every old
//!   unit still sees exactly what it saw;
//! - `a >= o` (a new unit): the fresh initialisation, so that new units differ from each other
//!   and learn from the first step on (their outgoing weights start at zero and grow from the
//!   gradient, which is the new unit's activation times the error).
//!
//! Vectors (biases, BatchNorm's gamma, beta and running statistics) take the source in their
//! leading entries and keep their fresh values beyond. The flattened FC1 input is channel-major
//! (`c * side * side + y * side + x`), so a wider last conv appends whole channels and the
//! leading-block rule holds there too, as long as the side is the same.
//!
//! The wider network's old outputs are then the narrower network's outputs (up to the order of
//! the summation, which the added zero terms may change), in training and in eval mode.

use homnet_core::Tensor;

/// Why a tensor cannot take a source tensor.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// Another rank, a smaller dimension, or a trailing dimension (a kernel) that differs.
    Shape,
}

/// Writes `src` into `dst` by the rule of the module documentation; `dst` holds the fresh
/// initialisation on entry. Equal shapes copy the whole tensor.
pub fn embed(dst: &mut Tensor, src: &Tensor) -> Result<(), Refusal> {
    let (ds, ss) = (dst.shape().to_vec(), src.shape().to_vec());
    if ds.len() != ss.len() || ds.iter().zip(&ss).any(|(d, s)| d < s) {
        return Err(Refusal::Shape);
    }
    let out = dst.data_mut();
    match ds.len() {
        0 => out.copy_from_slice(src.data()),
        1 => out[..ss[0]].copy_from_slice(src.data()),
        _ => {
            if ds[2..] != ss[2..] {
                return Err(Refusal::Shape);
            }
            let inner: usize = ds[2..].iter().product();
            let (o, i, big_i) = (ss[0], ss[1], ds[1]);
            for a in 0..o {
                let row = &mut out[a * big_i * inner..(a + 1) * big_i * inner];
                row[..i * inner].copy_from_slice(&src.data()[a * i * inner..(a + 1) * i * inner]);
                row[i * inner..].fill(0.0);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_weight_keeps_old_rows_zeroes_their_new_inputs_and_leaves_new_rows_fresh() {
        let src = Tensor::new(&[2, 2], vec![1.0, 2.0, 3.0, 4.0]).unwrap();
        let mut dst = Tensor::full(&[3, 3], 9.0).unwrap();
        embed(&mut dst, &src).unwrap();
        assert_eq!(dst.data(), &[1.0, 2.0, 0.0, 3.0, 4.0, 0.0, 9.0, 9.0, 9.0]);
    }

    #[test]
    fn a_conv_weight_keeps_its_kernels_whole() {
        let src = Tensor::new(&[1, 1, 1, 2], vec![5.0, 6.0]).unwrap();
        let mut dst = Tensor::full(&[2, 2, 1, 2], 9.0).unwrap();
        embed(&mut dst, &src).unwrap();
        assert_eq!(dst.data(), &[5.0, 6.0, 0.0, 0.0, 9.0, 9.0, 9.0, 9.0]);
    }

    #[test]
    fn a_vector_keeps_its_fresh_tail() {
        let src = Tensor::new(&[2], vec![1.0, 2.0]).unwrap();
        let mut dst = Tensor::full(&[4], 7.0).unwrap();
        embed(&mut dst, &src).unwrap();
        assert_eq!(dst.data(), &[1.0, 2.0, 7.0, 7.0]);
    }

    #[test]
    fn narrower_other_rank_or_another_kernel_is_refused() {
        let src = Tensor::full(&[2, 2, 3, 3], 1.0).unwrap();
        for shape in [&[1usize, 2, 3, 3][..], &[2, 2, 3], &[2, 2, 1, 1]] {
            let mut dst = Tensor::full(shape, 0.0).unwrap();
            assert_eq!(embed(&mut dst, &src), Err(Refusal::Shape), "{shape:?}");
        }
    }
}
