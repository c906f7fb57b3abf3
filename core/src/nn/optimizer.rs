//! The optimiser a run uses, as one value: SGD with momentum (the paper's) or Adam, with its
//! state exposed as named tensor slots so a checkpoint can save and restore it exactly.

use crate::autodiff::Gradients;
use crate::autodiff::ParamStore;
use crate::error::{Error, Result};
use crate::nn::{Adam, Sgd};
use crate::tensor::Tensor;
use std::prelude::v1::*;

/// The optimiser a run uses.
#[derive(Debug, Clone, PartialEq)]
pub enum Optimizer {
    /// SGD with momentum.
    Sgd(Sgd),
    /// Adam.
    Adam(Adam),
}

impl Optimizer {
    /// One update of every parameter of `store` from `grads` at learning rate `lr`.
    pub fn step(&mut self, store: &mut ParamStore, grads: &Gradients, lr: f32) -> Result<()> {
        match self {
            Optimizer::Sgd(o) => o.step(store, grads, lr),
            Optimizer::Adam(o) => o.step(store, grads, lr),
        }
    }

    /// The state's slots: a name prefix and one tensor per parameter (store order).
    pub fn slots(&self) -> Vec<(&'static str, &[Tensor])> {
        match self {
            Optimizer::Sgd(o) => vec![("velocity", &o.velocity[..])],
            Optimizer::Adam(o) => vec![("adam_m", &o.m[..]), ("adam_v", &o.v[..])],
        }
    }

    /// Replaces slot `slot`'s tensor for parameter `index` (shape checked).
    pub fn set_slot(&mut self, slot: &str, index: usize, value: Tensor) -> Result<()> {
        let target = match (self, slot) {
            (Optimizer::Sgd(o), "velocity") => o.velocity.get_mut(index),
            (Optimizer::Adam(o), "adam_m") => o.m.get_mut(index),
            (Optimizer::Adam(o), "adam_v") => o.v.get_mut(index),
            _ => None,
        };
        let target = target.ok_or_else(|| Error::InvalidArgument {
            op: "Optimizer::set_slot",
            detail: format!("this optimiser has no slot '{slot}' for parameter {index}"),
        })?;
        crate::error::expect_shape("Optimizer::set_slot", value.shape(), target.shape())?;
        *target = value;
        Ok(())
    }

    /// Steps taken (Adam's bias-correction counter; 0 for SGD, which has none).
    pub fn steps(&self) -> u64 {
        match self {
            Optimizer::Sgd(_) => 0,
            Optimizer::Adam(o) => o.steps,
        }
    }

    /// Sets the step count (Adam's bias corrections) when a checkpoint is restored.
    pub fn set_steps(&mut self, steps: u64) {
        if let Optimizer::Adam(o) = self {
            o.steps = steps;
        }
    }
}
