//! Conv2d, BatchNorm2d, Linear and Dropout as layers: parameter ids plus state, a constructor
//! with the paper's initialisation, and a forward that records onto a tape.
//!
//! Initialisation: He (Kaiming) normal for conv and linear weights, std = sqrt(2 / fan_in) with
//! fan_in = in_channels * kh * kw (conv) or in_features (linear); biases 0; BatchNorm gamma 1,
//! beta 0, running mean 0, running var 1.

use crate::autodiff::{ParamId, ParamStore};
use crate::autodiff::{Tape, Var};
use crate::error::Result;
use crate::ops::batchnorm::{update_running, Stats};
use crate::rng::Rng;
use crate::tensor::Tensor;
use std::prelude::v1::*;

fn he_normal(shape: &[usize], fan_in: usize, rng: &mut Rng) -> Result<Tensor> {
    let std = libm::sqrtf(2.0 / fan_in as f32);
    Tensor::from_fn(shape, |_| rng.normal() * std)
}

/// A 2-d convolution layer: its parameters' ids and geometry.
#[derive(Debug, Clone)]
pub struct Conv2d {
    /// The weight [M, C, KH, KW].
    pub weight: ParamId,
    /// The bias \[M\], if any.
    pub bias: Option<ParamId>,
    /// Stride in both directions.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
}

impl Conv2d {
    /// A square `k x k` convolution `cin -> cout`, registered as `{name}.weight` / `{name}.bias`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        store: &mut ParamStore,
        name: &str,
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        pad: usize,
        bias: bool,
        rng: &mut Rng,
    ) -> Result<Conv2d> {
        let weight = store.add(&format!("{name}.weight"), he_normal(&[cout, cin, k, k], cin * k * k, rng)?)?;
        let bias = if bias { Some(store.add(&format!("{name}.bias"), Tensor::zeros(&[cout])?)?) } else { None };
        Ok(Conv2d { weight, bias, stride, pad })
    }

    /// Records the convolution of x on the tape.
    pub fn forward(&self, tape: &mut Tape, x: Var) -> Result<Var> {
        let w = tape.param(self.weight)?;
        let b = match self.bias {
            Some(b) => Some(tape.param(b)?),
            None => None,
        };
        tape.conv2d(x, w, b, self.stride, self.pad)
    }
}

/// A depthwise convolution: one `k x k` filter per channel, no bias (a batch norm follows).
#[derive(Debug, Clone)]
pub struct DepthwiseConv2d {
    /// The weight [C, 1, KH, KW].
    pub weight: ParamId,
    /// Stride in both directions.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
}

impl DepthwiseConv2d {
    /// `channels` filters of `k x k`, registered as `{name}.weight`.
    pub fn new(
        store: &mut ParamStore,
        name: &str,
        channels: usize,
        k: usize,
        stride: usize,
        pad: usize,
        rng: &mut Rng,
    ) -> Result<DepthwiseConv2d> {
        let weight = store.add(&format!("{name}.weight"), he_normal(&[channels, 1, k, k], k * k, rng)?)?;
        Ok(DepthwiseConv2d { weight, stride, pad })
    }

    /// Records the convolution of x on the tape.
    pub fn forward(&self, tape: &mut Tape, x: Var) -> Result<Var> {
        let w = tape.param(self.weight)?;
        tape.depthwise(x, w, None, self.stride, self.pad)
    }
}

/// BatchNorm over the channels of NCHW input.
#[derive(Debug, Clone)]
pub struct BatchNorm2d {
    /// The scale per channel (`{name}.weight`).
    pub gamma: ParamId,
    /// The shift per channel (`{name}.bias`).
    pub beta: ParamId,
    /// Running mean and (unbiased) variance, updated by training-mode forwards.
    pub running: Stats,
    /// PyTorch's convention: running = (1 - momentum) running + momentum batch.
    pub momentum: f32,
    /// Added to the variance.
    pub eps: f32,
}

impl BatchNorm2d {
    /// Registered as `{name}.weight` (gamma) and `{name}.bias` (beta), PyTorch's names.
    pub fn new(store: &mut ParamStore, name: &str, channels: usize) -> Result<BatchNorm2d> {
        Ok(BatchNorm2d {
            gamma: store.add(&format!("{name}.weight"), Tensor::full(&[channels], 1.0)?)?,
            beta: store.add(&format!("{name}.bias"), Tensor::zeros(&[channels])?)?,
            running: Stats { mean: vec![0.0; channels], var: vec![1.0; channels] },
            momentum: 0.1,
            eps: 1e-5,
        })
    }

    /// Training mode uses and records the batch statistics and updates the running ones; eval
    /// mode uses the running statistics.
    pub fn forward(&mut self, tape: &mut Tape, x: Var, training: bool) -> Result<Var> {
        let g = tape.param(self.gamma)?;
        let b = tape.param(self.beta)?;
        if training {
            let (y, stats, count) = tape.batchnorm_train(x, g, b, self.eps)?;
            update_running(&mut self.running, &stats, self.momentum, count)?;
            Ok(y)
        } else {
            tape.batchnorm_eval(x, g, b, &self.running, self.eps)
        }
    }
}

/// A fully connected layer.
#[derive(Debug, Clone)]
pub struct Linear {
    /// The weight [O, I].
    pub weight: ParamId,
    /// The bias \[O\], if any.
    pub bias: Option<ParamId>,
}

impl Linear {
    /// `fin -> fout`, weight [fout, fin], registered as `{name}.weight` / `{name}.bias`.
    pub fn new(
        store: &mut ParamStore,
        name: &str,
        fin: usize,
        fout: usize,
        bias: bool,
        rng: &mut Rng,
    ) -> Result<Linear> {
        let weight = store.add(&format!("{name}.weight"), he_normal(&[fout, fin], fin, rng)?)?;
        let bias = if bias { Some(store.add(&format!("{name}.bias"), Tensor::zeros(&[fout])?)?) } else { None };
        Ok(Linear { weight, bias })
    }

    /// Records y = x w^T + b on the tape.
    pub fn forward(&self, tape: &mut Tape, x: Var) -> Result<Var> {
        let w = tape.param(self.weight)?;
        let b = match self.bias {
            Some(b) => Some(tape.param(b)?),
            None => None,
        };
        tape.linear(x, w, b)
    }
}

/// Inverted dropout: in training each element is zeroed with probability `p` and the rest scaled by 1 / (1 - p); the identity in eval mode.
#[derive(Debug, Clone, Copy)]
pub struct Dropout {
    /// Drop probability, in [0, 1).
    pub p: f32,
}

impl Dropout {
    /// Dropout with probability `p`; an error outside [0, 1).
    pub fn new(p: f32) -> Result<Dropout> {
        crate::ops::dropout::check_p(p)?;
        Ok(Dropout { p })
    }

    /// Identity in eval mode (inverted dropout); in training the mask comes from `rng`.
    pub fn forward(&self, tape: &mut Tape, x: Var, training: bool, rng: &Rng) -> Result<Var> {
        if training && self.p > 0.0 {
            tape.dropout(x, self.p, rng)
        } else {
            Ok(x)
        }
    }
}
