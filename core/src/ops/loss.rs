//! The two losses of HomographyNet's heads, and exactly how they are normalised.
//!
//! - **L2 (regression head)**: `mse(pred [N, D], target [N, D]) = (1 / (N*D)) * sum (p - t)^2`,
//!   the mean over every element (PyTorch's `MSELoss(reduction="mean")`). For the 8 corner
//!   offsets (D = 8) this is the mean squared coordinate error.
//! - **Softmax cross-entropy (classification head)**: logits [N, G*K] hold G groups of K classes
//!   (G = 8 coordinates, K = 21 bins); labels \[N*G\] are class indices.
//!   `L = (1 / (N*G)) * sum_{n,g} -log softmax(z_{n,g})[label_{n,g}]`, the mean over every group
//!   (PyTorch's `CrossEntropyLoss` on logits reshaped to [N*G, K]).
//!
//! Both return the loss as f32 (accumulated in f64) and the backward functions scale by the
//! upstream gradient `g` (1 for a loss at the root of the tape).

use super::expect;
use crate::error::{Error, Result};
use crate::kernels::reference;
use crate::tensor::Tensor;
use std::prelude::v1::*;

/// Mean squared error over every element of `pred` against `target` (same shape, finite).
pub fn mse(pred: &Tensor, target: &Tensor) -> Result<f32> {
    expect("mse_loss", "target", target, pred.shape())?;
    pred.check_nonempty("mse_loss", "prediction")?;
    target.check_finite("mse_loss", "target")?;
    Ok(reference::mse_loss(pred.data(), target.data()) as f32)
}

/// d_pred += g * 2 (p - t) / (N*D).
pub fn mse_backward(pred: &Tensor, target: &Tensor, g: f32, d_pred: &mut Tensor) -> Result<()> {
    expect("mse_loss", "target", target, pred.shape())?;
    expect("mse_loss", "prediction gradient", d_pred, pred.shape())?;
    reference::mse_loss_backward(pred.data(), target.data(), g, d_pred.data_mut());
    Ok(())
}

/// Validates logits [N, groups*classes] against labels (N*groups entries in 0..classes) and
/// returns the number of rows N*groups.
fn ce_rows(logits: &Tensor, labels: &[u32], groups: usize, classes: usize) -> Result<usize> {
    const OP: &str = "softmax_cross_entropy";
    let (n, width) = logits.dims2(OP)?;
    if groups == 0 || classes == 0 || n == 0 || width != groups * classes {
        return Err(Error::Shape {
            op: OP,
            expected: format!("non-empty logits [N, {groups} groups * {classes} classes]"),
            got: format!("{:?}", logits.shape()),
        });
    }
    if labels.len() != n * groups {
        return Err(Error::Shape {
            op: OP,
            expected: format!("{} labels (N * groups)", n * groups),
            got: format!("{} labels", labels.len()),
        });
    }
    if let Some((index, &label)) = labels.iter().enumerate().find(|(_, &l)| l as usize >= classes) {
        return Err(Error::Label { op: OP, index, label, classes });
    }
    Ok(n * groups)
}

/// Returns the loss and the softmax probabilities (same shape as the logits).
pub fn softmax_cross_entropy(logits: &Tensor, labels: &[u32], groups: usize, classes: usize) -> Result<(f32, Tensor)> {
    let rows = ce_rows(logits, labels, groups, classes)?;
    let mut probs = Tensor::for_overwrite(logits.shape())?;
    let l = reference::softmax_ce(rows, classes, logits.data(), labels, probs.data_mut());
    Ok((l as f32, probs))
}

/// d_logits += g * (softmax - onehot) / (N*G), from the probabilities of the forward pass.
pub fn softmax_cross_entropy_backward(
    probs: &Tensor,
    labels: &[u32],
    groups: usize,
    classes: usize,
    g: f32,
    d_logits: &mut Tensor,
) -> Result<()> {
    let rows = ce_rows(probs, labels, groups, classes)?;
    expect("softmax_cross_entropy", "logit gradient", d_logits, probs.shape())?;
    reference::softmax_ce_backward(rows, classes, probs.data(), labels, g, d_logits.data_mut());
    Ok(())
}
