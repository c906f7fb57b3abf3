//! Batch normalisation over the channels of an NCHW tensor (PyTorch's BatchNorm2d semantics).
//!
//! Training mode: statistics of the batch over (N, H, W): mean and *biased* variance; the running
//! statistics are updated as running = (1 - momentum) running + momentum batch, with the
//! *unbiased* variance (times count / (count - 1)), as PyTorch does. Eval mode: the running
//! statistics are used as constants. y = gamma (x - mean) / sqrt(var + eps) + beta.

use super::{check_grad, expect};
use crate::error::{Error, Result};
use crate::kernels::nchw::{norm, ElemGrad};
use crate::tensor::Tensor;
use std::prelude::v1::*;

const OP: &str = "batchnorm2d";

/// Per-channel statistics used by a forward pass (and needed by its backward).
#[derive(Debug, Clone, PartialEq)]
pub struct Stats {
    /// Mean per channel.
    pub mean: Vec<f32>,
    /// Biased variance in training mode; the running variance in eval mode.
    pub var: Vec<f32>,
}

fn dims(x: &Tensor, gamma: &Tensor, beta: &Tensor) -> Result<(usize, usize, usize)> {
    let (n, c, h, w) = x.dims4(OP)?;
    x.check_nonempty(OP, "input")?;
    expect(OP, "gamma", gamma, &[c])?;
    expect(OP, "beta", beta, &[c])?;
    Ok((n, c, h * w))
}

fn check_eps(eps: f32) -> Result<()> {
    if eps > 0.0 && eps.is_finite() {
        Ok(())
    } else {
        Err(Error::InvalidArgument { op: OP, detail: format!("eps must be positive and finite, got {eps}") })
    }
}

pub use crate::kernels::nchw::norm::BatchShares;

/// Training-mode forward over a batch split across processes: normalises with the whole batch's
/// statistics (this share's sums added over `shares`); returns y, those statistics and the
/// number of values per channel in the whole batch (for the running variance's unbiasing).
pub fn forward_train_shared(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f32,
    shares: &dyn BatchShares,
) -> Result<(Tensor, Stats, usize)> {
    let (n, c, hw) = dims(x, gamma, beta)?;
    check_eps(eps)?;
    let mut sums = norm::batch_sums(n, c, hw, x.data());
    sums.push((n * hw) as f64);
    shares.sum(&mut sums);
    let count = sums.pop().unwrap_or(0.0);
    if !(1.0..9.0e15).contains(&count) {
        return Err(Error::InvalidArgument { op: OP, detail: format!("the shares hold {count} values per channel") });
    }
    let mut stats = Stats { mean: vec![0.0; c], var: vec![0.0; c] };
    norm::stats_from_sums(&sums, count, &mut stats.mean, &mut stats.var);
    let mut y = Tensor::for_overwrite(x.shape())?;
    norm::batchnorm_apply(n, c, hw, x.data(), &stats.mean, &stats.var, gamma.data(), beta.data(), eps, y.data_mut());
    Ok((y, stats, count as usize))
}

/// Training-mode forward: returns y and the batch statistics.
pub fn forward_train(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<(Tensor, Stats)> {
    let (n, c, hw) = dims(x, gamma, beta)?;
    check_eps(eps)?;
    let mut stats = Stats { mean: vec![0.0; c], var: vec![0.0; c] };
    norm::batch_stats(n, c, hw, x.data(), &mut stats.mean, &mut stats.var);
    let mut y = Tensor::for_overwrite(x.shape())?;
    norm::batchnorm_apply(n, c, hw, x.data(), &stats.mean, &stats.var, gamma.data(), beta.data(), eps, y.data_mut());
    Ok((y, stats))
}

/// Eval-mode forward with the given (running) statistics.
pub fn forward_eval(x: &Tensor, gamma: &Tensor, beta: &Tensor, stats: &Stats, eps: f32) -> Result<Tensor> {
    let (n, c, hw) = dims(x, gamma, beta)?;
    check_eps(eps)?;
    if stats.mean.len() != c || stats.var.len() != c {
        return Err(Error::Shape {
            op: OP,
            expected: format!("running statistics for {c} channels"),
            got: format!("{} means and {} variances", stats.mean.len(), stats.var.len()),
        });
    }
    let mut y = Tensor::for_overwrite(x.shape())?;
    norm::batchnorm_apply(n, c, hw, x.data(), &stats.mean, &stats.var, gamma.data(), beta.data(), eps, y.data_mut());
    Ok(y)
}

/// d_x = dL/dx stored as `grad`'s mode says (accumulated, overwritten, or over d_y in place);
/// accumulates d_gamma and d_beta. `training` selects whether the statistics depend on x
/// (training mode) or are constants (eval mode). `shares`: the forward was
/// [`forward_train_shared`] over `count` values per channel (d_gamma and d_beta then hold this
/// share's part).
///
/// `relu_beta`: the batch norm's output went only through a ReLU, and `grad`'s d_y is the
/// gradient at the ReLU's output; the result equals `relu::backward` then this function without
/// it, bit for bit, in the batch norm's own passes (the ReLU's gate is recomputed from x, this
/// beta and the statistics, as the forward computed its output).
#[allow(clippy::too_many_arguments)]
pub fn backward(
    x: &Tensor,
    gamma: &Tensor,
    relu_beta: Option<&Tensor>,
    stats: &Stats,
    eps: f32,
    training: bool,
    shares: Option<(&dyn BatchShares, usize)>,
    grad: ElemGrad<'_, Tensor>,
    d_gamma: &mut Tensor,
    d_beta: &mut Tensor,
) -> Result<()> {
    let (n, c, h, w) = x.dims4(OP)?;
    expect(OP, "gamma", gamma, &[c])?;
    if let Some(beta) = relu_beta {
        expect(OP, "beta", beta, &[c])?;
    }
    check_grad(OP, x.shape(), &grad)?;
    expect(OP, "gamma gradient", d_gamma, &[c])?;
    expect(OP, "beta gradient", d_beta, &[c])?;
    if stats.mean.len() != c || stats.var.len() != c {
        return Err(Error::Shape {
            op: OP,
            expected: format!("statistics for {c} channels"),
            got: format!("{} means and {} variances", stats.mean.len(), stats.var.len()),
        });
    }
    if shares.is_some() && !training {
        return Err(Error::InvalidArgument { op: OP, detail: "shares in eval mode".into() });
    }
    let (x, g, grad, dg, db) = (x.data(), gamma.data(), grad.into_slices(), d_gamma.data_mut(), d_beta.data_mut());
    let (mean, var, hw) = (&stats.mean, &stats.var, h * w);
    let relu_beta = relu_beta.map(Tensor::data);
    norm::batchnorm_backward_with(training, shares, relu_beta, n, c, hw, x, mean, var, g, eps, grad, dg, db);
    Ok(())
}

/// running = (1 - momentum) running + momentum batch; the variance enters unbiased
/// (var * count / (count - 1), count = N*H*W; with count 1 the biased value is used).
pub fn update_running(running: &mut Stats, batch: &Stats, momentum: f32, count: usize) -> Result<()> {
    if running.mean.len() != batch.mean.len() || running.var.len() != batch.var.len() {
        return Err(Error::Shape {
            op: OP,
            expected: format!("running statistics for {} channels", batch.mean.len()),
            got: format!("{} channels", running.mean.len()),
        });
    }
    let unbias = if count > 1 { count as f64 / (count - 1) as f64 } else { 1.0 };
    let m = momentum as f64;
    for i in 0..batch.mean.len() {
        running.mean[i] = ((1.0 - m) * running.mean[i] as f64 + m * batch.mean[i] as f64) as f32;
        running.var[i] = ((1.0 - m) * running.var[i] as f64 + m * batch.var[i] as f64 * unbias) as f32;
    }
    Ok(())
}
