//! HomographyNet (DeTone et al. 2016) as a layer table.
//!
//! Preset `paper`: input [N, 2, 128, 128]; 8 conv 3x3 (stride 1, pad 1) with 64, 64, 64, 64,
//! 128, 128, 128, 128 filters, each followed by BatchNorm and ReLU; 2x2 max pool after conv2,
//! conv4 and conv6; dropout 0.5 after the last conv block and after FC1; FC 32768 -> 1024 ->
//! head (8 for regression, 8 x 21 for classification). Convs carry no bias (BatchNorm's beta
//! replaces it).
//!
//! Preset `mobile` (`Arch::Mobile`, for boards): a 3x3 stem convolution, then layers of a 3x3
//! depthwise convolution (`dw<i>`, its batch norm `dwbn<i>`) and a 1x1 pointwise one (`conv<i>`,
//! `bn<i>`), each followed by ReLU, the layer's input added where its shape is unchanged; the
//! resolution halves by stride 2, not by pooling (`NetConfig::mobile`).
//!
//! Parameter names follow PyTorch's `state_dict` (`conv1.weight`, `bn1.weight`, `bn1.bias`,
//! `fc1.weight`, ...), in forward order: the one layout the weights file, trainer and inference
//! engine share.

use super::config::Arch;
use super::NetConfig;
use crate::autodiff::ParamStore;
use crate::autodiff::{Tape, Var};
use crate::error::{Error, Result};
use crate::nn::{BatchNorm2d, Conv2d, DepthwiseConv2d, Dropout, Linear};
use crate::rng::Rng;
use std::prelude::v1::*;

/// One conv block: (for `Mobile` layers after the stem: a depthwise convolution, batch norm and
/// ReLU first), conv, batch norm, ReLU, optional pool, optional residual add.
#[derive(Debug, Clone)]
pub struct ConvBlock {
    /// The depthwise convolution and its batch norm (`Mobile` layers after the stem).
    pub depthwise: Option<(DepthwiseConv2d, BatchNorm2d)>,
    /// 3x3 convolution (`Plain`, and `Mobile`'s stem) or 1x1 pointwise, no bias.
    pub conv: Conv2d,
    /// BatchNorm over its channels.
    pub bn: BatchNorm2d,
    /// Whether a 2x2 max pool follows the ReLU (`Plain` only).
    pub pool: bool,
    /// Whether the block's input is added to its output (`Mobile` only).
    pub residual: bool,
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
        match config.arch {
            Arch::Plain => {
                let mut cin = 2;
                for (i, &cout) in config.convs.iter().enumerate() {
                    let conv = Conv2d::new(store, &format!("conv{}", i + 1), cin, cout, 3, 1, 1, false, rng)?;
                    let bn = BatchNorm2d::new(store, &format!("bn{}", i + 1), cout)?;
                    let pool = config.pool_after.contains(&(i + 1));
                    blocks.push(ConvBlock { depthwise: None, conv, bn, pool, residual: false });
                    cin = cout;
                }
            }
            Arch::Mobile => {
                for (i, l) in config.mobile_layers().enumerate() {
                    let n = i + 1;
                    let (depthwise, conv) = if l.stem {
                        (None, Conv2d::new(store, &format!("conv{n}"), l.cin, l.cout, 3, l.stride, 1, false, rng)?)
                    } else {
                        let dw = DepthwiseConv2d::new(store, &format!("dw{n}"), l.cin, 3, l.stride, 1, rng)?;
                        let dwbn = BatchNorm2d::new(store, &format!("dwbn{n}"), l.cin)?;
                        (Some((dw, dwbn)), Conv2d::new(store, &format!("conv{n}"), l.cin, l.cout, 1, 1, 0, false, rng)?)
                    };
                    let bn = BatchNorm2d::new(store, &format!("bn{n}"), l.cout)?;
                    blocks.push(ConvBlock { depthwise, conv, bn, pool: false, residual: l.residual });
                }
            }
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

    /// Every batch norm with the name of its running statistics' tensors (`bn<i>`, and
    /// `dwbn<i>` for a depthwise convolution's), in forward order.
    pub fn batch_norms(&self) -> Vec<(String, &BatchNorm2d)> {
        let mut out = Vec::new();
        for (i, b) in self.blocks.iter().enumerate() {
            if let Some((_, dwbn)) = &b.depthwise {
                out.push((format!("dwbn{}", i + 1), dwbn));
            }
            out.push((format!("bn{}", i + 1), &b.bn));
        }
        out
    }

    /// [`HomographyNet::batch_norms`], mutable.
    pub fn batch_norms_mut(&mut self) -> Vec<(String, &mut BatchNorm2d)> {
        let mut out = Vec::new();
        for (i, b) in self.blocks.iter_mut().enumerate() {
            if let Some((_, dwbn)) = &mut b.depthwise {
                out.push((format!("dwbn{}", i + 1), dwbn));
            }
            out.push((format!("bn{}", i + 1), &mut b.bn));
        }
        out
    }

    /// [`HomographyNet::forward`], naming every node it adds as it adds it: `dw<i>`, `dwbn<i>`,
    /// `dwrelu<i>` (`Mobile` layers after the stem), `conv<i>`, `bn<i>`, `relu<i>`, `pool<i>`
    /// (blocks that pool), `res<i>` (residual adds), `dropout` (after the last block), `flatten`,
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
            let block_in = h;
            if let Some((dw, dwbn)) = block.depthwise.as_mut() {
                h = named(format!("dw{n}"), dw.forward(tape, h)?);
                h = named(format!("dwbn{n}"), dwbn.forward(tape, h, training)?);
                h = named(format!("dwrelu{n}"), tape.relu(h)?);
            }
            h = named(format!("conv{n}"), block.conv.forward(tape, h)?);
            h = named(format!("bn{n}"), block.bn.forward(tape, h, training)?);
            h = named(format!("relu{n}"), tape.relu(h)?);
            if block.pool {
                h = named(format!("pool{n}"), tape.maxpool2(h)?);
            }
            if block.residual {
                h = named(format!("res{n}"), tape.add(block_in, h)?);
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
