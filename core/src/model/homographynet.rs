//! HomographyNet (DeTone et al. 2016) as a layer table.
//!
//! Preset `paper`: input [N, 2, 128, 128]; 8 conv 3x3 (stride 1, pad 1) with 64, 64, 64, 64,
//! 128, 128, 128, 128 filters, each followed by BatchNorm and ReLU; 2x2 max pool after conv2,
//! conv4 and conv6; dropout 0.5 after the last conv block and after FC1; FC 32768 -> 1024 ->
//! head (8 for regression, 8 x 21 for classification). Convs carry no bias (BatchNorm's beta
//! replaces it).
//!
//! Parameter names follow PyTorch's `state_dict` (`conv1.weight`, `bn1.weight`, `bn1.bias`,
//! `fc1.weight`, ...), in forward order: the one layout the weights file, trainer and inference
//! engine share.

use super::NetConfig;
use crate::autodiff::ParamStore;
use crate::autodiff::{Tape, Var};
use crate::error::{Error, Result};
use crate::nn::{BatchNorm2d, Conv2d, Dropout, Linear};
use crate::rng::Rng;
use std::prelude::v1::*;

/// One conv block: conv, batch norm, ReLU, optional pool.
#[derive(Debug, Clone)]
pub struct ConvBlock {
    /// 3x3 convolution, no bias.
    pub conv: Conv2d,
    /// BatchNorm over its channels.
    pub bn: BatchNorm2d,
    /// Whether a 2x2 max pool follows the ReLU.
    pub pool: bool,
}

/// HomographyNet's training graph: conv blocks, FC1, the head, their parameters in a `ParamStore`.
#[derive(Debug, Clone)]
pub struct HomographyNet {
    /// The architecture.
    pub config: NetConfig,
    /// One block per conv, in order.
    pub blocks: Vec<ConvBlock>,
    /// FC1 (flattened NCHW features to `config.fc`).
    pub fc1: Linear,
    /// The head (`config.fc` to `config.outputs`).
    pub fc2: Linear,
    /// Dropout after the last block and after FC1.
    pub dropout: Dropout,
}

impl HomographyNet {
    /// Builds the network and registers its parameters in `store` (He initialisation from `rng`).
    pub fn new(config: NetConfig, store: &mut ParamStore, rng: &mut Rng) -> Result<HomographyNet> {
        config.validate()?;
        let mut blocks = Vec::new();
        let mut cin = 2;
        for (i, &cout) in config.convs.iter().enumerate() {
            let conv = Conv2d::new(store, &format!("conv{}", i + 1), cin, cout, 3, 1, 1, false, rng)?;
            let bn = BatchNorm2d::new(store, &format!("bn{}", i + 1), cout)?;
            blocks.push(ConvBlock { conv, bn, pool: config.pool_after.contains(&(i + 1)) });
            cin = cout;
        }
        let fc1 = Linear::new(store, "fc1", config.flat_features(), config.fc, true, rng)?;
        let fc2 = Linear::new(store, "fc2", config.fc, config.outputs, true, rng)?;
        let dropout = Dropout::new(config.dropout)?;
        Ok(HomographyNet { config, blocks, fc1, fc2, dropout })
    }

    /// Forward pass on x [N, 2, input, input]; returns the head's outputs [N, outputs]. In
    /// training mode BatchNorm uses (and updates) batch statistics and dropout draws its masks
    /// from `rng.split(0)` and `rng.split(1)`.
    pub fn forward(&mut self, tape: &mut Tape, x: Var, training: bool, rng: &Rng) -> Result<Var> {
        self.forward_observed(tape, x, training, rng, &mut |_, _| {})
    }

    /// [`HomographyNet::forward`], naming every node it adds as it adds it: `conv<i>`, `bn<i>`,
    /// `relu<i>`, `pool<i>` (blocks that pool), `dropout` (after the last block), `flatten`,
    /// `fc1`, `fc1_relu`, `fc1_dropout`, `fc2`; an audit reads their values from the tape.
    pub fn forward_observed(
        &mut self,
        tape: &mut Tape,
        x: Var,
        training: bool,
        rng: &Rng,
        seen: &mut dyn FnMut(String, Var),
    ) -> Result<Var> {
        let side = self.config.input;
        let shape = tape.value(x)?.shape().to_vec();
        if shape.len() != 4 || shape[1] != 2 || shape[2] != side || shape[3] != side {
            return Err(Error::Shape {
                op: "HomographyNet::forward",
                expected: format!("[N, 2, {side}, {side}]"),
                got: format!("{shape:?}"),
            });
        }
        let mut h = x;
        let mut named = |name: String, v: Var| {
            seen(name, v);
            v
        };
        for (i, block) in self.blocks.iter_mut().enumerate() {
            let n = i + 1;
            h = named(format!("conv{n}"), block.conv.forward(tape, h)?);
            h = named(format!("bn{n}"), block.bn.forward(tape, h, training)?);
            h = named(format!("relu{n}"), tape.relu(h)?);
            if block.pool {
                h = named(format!("pool{n}"), tape.maxpool2(h)?);
            }
        }
        h = named("dropout".into(), self.dropout.forward(tape, h, training, &rng.split(0))?);
        h = named("flatten".into(), tape.flatten(h)?);
        h = named("fc1".into(), self.fc1.forward(tape, h)?);
        h = named("fc1_relu".into(), tape.relu(h)?);
        h = named("fc1_dropout".into(), self.dropout.forward(tape, h, training, &rng.split(1))?);
        Ok(named("fc2".into(), self.fc2.forward(tape, h)?))
    }
}
