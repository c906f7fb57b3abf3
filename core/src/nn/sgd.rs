//! SGD with momentum and optional weight decay, with PyTorch's update rule (dampening 0, no
//! Nesterov):
//!
//! ```text
//! d = grad + weight_decay * p
//! v = momentum * v + d        (v starts at 0, so the first step has v = d, as in PyTorch)
//! p = p - lr * v
//! ```

use crate::autodiff::Gradients;
use crate::autodiff::{ParamId, ParamStore};
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use std::prelude::v1::*;

/// SGD with momentum (PyTorch's form: v = mu v + g; p -= lr v) and optional L2 weight decay.
#[derive(Debug, Clone, PartialEq)]
pub struct Sgd {
    /// Momentum mu.
    pub momentum: f32,
    /// L2 weight decay added to each gradient (0: off).
    pub weight_decay: f32,
    /// One velocity per parameter (same order as the store); part of a checkpoint.
    pub velocity: Vec<Tensor>,
}

impl Sgd {
    /// SGD over every parameter of `store`, velocities zero; an error if a setting is out of range.
    pub fn new(store: &ParamStore, momentum: f32, weight_decay: f32) -> Result<Sgd> {
        if !((0.0..1.0).contains(&momentum) && weight_decay >= 0.0 && weight_decay.is_finite()) {
            return Err(Error::InvalidArgument {
                op: "Sgd::new",
                detail: format!("momentum must be in [0, 1) and weight decay >= 0, got {momentum} and {weight_decay}"),
            });
        }
        let velocity = store.iter().map(|(_, _, t)| Tensor::zeros(t.shape())).collect::<Result<_>>()?;
        Ok(Sgd { momentum, weight_decay, velocity })
    }

    /// One step with learning rate `lr`. Parameters without a gradient are left alone (their
    /// velocity too). Fails before changing anything if a gradient is non-finite or mis-shaped.
    pub fn step(&mut self, store: &mut ParamStore, grads: &Gradients, lr: f32) -> Result<()> {
        if !(lr >= 0.0 && lr.is_finite()) {
            return Err(Error::InvalidArgument {
                op: "Sgd::step",
                detail: format!("learning rate must be finite and >= 0, got {lr}"),
            });
        }
        if self.velocity.len() != store.len() {
            return Err(Error::InvalidArgument {
                op: "Sgd::step",
                detail: format!("optimiser has {} velocities for {} parameters", self.velocity.len(), store.len()),
            });
        }
        grads.check_finite(store)?;
        for i in 0..store.len() {
            if let Some(g) = grads.param(ParamId(i)) {
                crate::error::expect_shape("Sgd::step", g.shape(), store.get(ParamId(i)).shape())?;
            }
        }
        let (mom, wd) = (self.momentum, self.weight_decay);
        for i in 0..store.len() {
            let Some(g) = grads.param(ParamId(i)) else {
                continue;
            };
            let p = store.get_mut(ParamId(i)).data_mut();
            let v = self.velocity[i].data_mut();
            for ((pj, vj), &gj) in p.iter_mut().zip(v.iter_mut()).zip(g.data()) {
                let d = gj + wd * *pj;
                *vj = mom * *vj + d;
                *pj -= lr * *vj;
            }
        }
        Ok(())
    }
}
