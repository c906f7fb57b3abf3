//! Adam (Kingma and Ba, 2015) with PyTorch's update rule (L2 weight decay added to the
//! gradient, not decoupled; no AMSGrad):
//!
//! ```text
//! t = t + 1
//! d = grad + weight_decay * p
//! m = beta1 * m + (1 - beta1) * d
//! v = beta2 * v + (1 - beta2) * d * d
//! p = p - lr * (m / (1 - beta1^t)) / (sqrt(v / (1 - beta2^t)) + eps)
//! ```
//!
//! Not the paper's optimiser (that is [`crate::nn::Sgd`]); offered because it leaves the initial
//! plateau of this regression task far sooner on a CPU budget (docs/training.md).

use crate::autodiff::Gradients;
use crate::autodiff::{ParamId, ParamStore};
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use std::prelude::v1::*;

/// Adam with PyTorch's update rule (module docs), its state part of a checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// Decay of the first moment.
    pub beta1: f32,
    /// Decay of the second moment.
    pub beta2: f32,
    /// Added to the second moment's root.
    pub eps: f32,
    /// L2 weight decay added to each gradient (0: off).
    pub weight_decay: f32,
    /// Steps taken so far (for the bias corrections); part of a checkpoint.
    pub steps: u64,
    /// First and second moment per parameter (same order as the store); part of a checkpoint.
    pub m: Vec<Tensor>,
    /// Second moments, same order as `m`.
    pub v: Vec<Tensor>,
}

impl Adam {
    /// Adam over every parameter of `store`, moments zero; an error if a setting is out of range.
    pub fn new(store: &ParamStore, beta1: f32, beta2: f32, eps: f32, weight_decay: f32) -> Result<Adam> {
        let ok_beta = |b: f32| (0.0..1.0).contains(&b);
        if !(ok_beta(beta1)
            && ok_beta(beta2)
            && eps > 0.0
            && eps.is_finite()
            && weight_decay >= 0.0
            && weight_decay.is_finite())
        {
            return Err(Error::InvalidArgument {
                op: "Adam::new",
                detail: format!(
                    "betas must be in [0, 1), eps > 0 and weight decay >= 0, got {beta1}, {beta2}, {eps}, {weight_decay}"
                ),
            });
        }
        let zeros = || store.iter().map(|(_, _, t)| Tensor::zeros(t.shape())).collect::<Result<Vec<_>>>();
        Ok(Adam { beta1, beta2, eps, weight_decay, steps: 0, m: zeros()?, v: zeros()? })
    }

    /// One step with learning rate `lr`. Parameters without a gradient are left alone (their
    /// moments too). Fails before changing anything if a gradient is non-finite or mis-shaped.
    pub fn step(&mut self, store: &mut ParamStore, grads: &Gradients, lr: f32) -> Result<()> {
        if !(lr >= 0.0 && lr.is_finite()) {
            return Err(Error::InvalidArgument {
                op: "Adam::step",
                detail: format!("learning rate must be finite and >= 0, got {lr}"),
            });
        }
        if self.m.len() != store.len() || self.v.len() != store.len() {
            return Err(Error::InvalidArgument {
                op: "Adam::step",
                detail: format!("optimiser has {} moments for {} parameters", self.m.len(), store.len()),
            });
        }
        grads.check_finite(store)?;
        for i in 0..store.len() {
            if let Some(g) = grads.param(ParamId(i)) {
                crate::error::expect_shape("Adam::step", g.shape(), store.get(ParamId(i)).shape())?;
            }
        }
        self.steps += 1;
        let t = self.steps.min(i32::MAX as u64) as i32;
        let (b1, b2, eps, wd) = (self.beta1, self.beta2, self.eps, self.weight_decay);
        let c1 = 1.0 - libm::powf(b1, t as f32);
        let c2 = 1.0 - libm::powf(b2, t as f32);
        let step = lr / c1;
        let c2_sqrt = libm::sqrtf(c2);
        for i in 0..store.len() {
            let Some(g) = grads.param(ParamId(i)) else {
                continue;
            };
            let p = store.get_mut(ParamId(i)).data_mut();
            let m = self.m[i].data_mut();
            let v = self.v[i].data_mut();
            for (((pj, mj), vj), &gj) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g.data()) {
                let d = gj + wd * *pj;
                *mj = b1 * *mj + (1.0 - b1) * d;
                *vj = b2 * *vj + (1.0 - b2) * d * d;
                *pj -= step * *mj / (libm::sqrtf(*vj) / c2_sqrt + eps);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two steps against the formula evaluated in f64 by hand.
    #[test]
    fn two_steps_follow_the_formula() {
        let mut store = ParamStore::new();
        let id = store.add("w", Tensor::new(&[2], vec![1.0, -2.0]).unwrap()).unwrap();
        let mut adam = Adam::new(&store, 0.9, 0.999, 1e-8, 0.01).unwrap();
        let g = [[0.5f64, -3.0], [0.25, 1.0]];
        let (mut p, mut m, mut v) = ([1.0f64, -2.0], [0.0f64; 2], [0.0f64; 2]);
        for (t, gt) in g.iter().enumerate() {
            let grads = Gradients::from_params(vec![Some(Tensor::new(&[2], gt.map(|x| x as f32).to_vec()).unwrap())]);
            adam.step(&mut store, &grads, 0.1).unwrap();
            for j in 0..2 {
                let d = gt[j] + 0.01 * p[j];
                m[j] = 0.9 * m[j] + 0.1 * d;
                v[j] = 0.999 * v[j] + 0.001 * d * d;
                let (mh, vh) = (m[j] / (1.0 - 0.9f64.powi(t as i32 + 1)), v[j] / (1.0 - 0.999f64.powi(t as i32 + 1)));
                p[j] -= 0.1 * mh / (vh.sqrt() + 1e-8);
            }
            let got = store.get(id).data();
            for j in 0..2 {
                assert!((got[j] as f64 - p[j]).abs() < 1e-6, "step {t}: {} vs {}", got[j], p[j]);
            }
        }
        assert_eq!(adam.steps, 2);
        // The first step moves each weight by about lr against its gradient's sign.
        assert!((1.0 - p[0]) > 0.0 && (p[1] + 2.0) > 0.0);
    }

    #[test]
    fn bad_settings_and_non_finite_gradients_are_errors() {
        let mut store = ParamStore::new();
        store.add("w", Tensor::new(&[1], vec![1.0]).unwrap()).unwrap();
        assert!(Adam::new(&store, 1.0, 0.999, 1e-8, 0.0).is_err());
        assert!(Adam::new(&store, 0.9, 0.999, 0.0, 0.0).is_err());
        let mut adam = Adam::new(&store, 0.9, 0.999, 1e-8, 0.0).unwrap();
        let nan = Gradients::from_params(vec![Some(Tensor::new(&[1], vec![f32::NAN]).unwrap())]);
        assert!(adam.step(&mut store, &nan, 0.1).is_err());
        assert_eq!(store.get(ParamId(0)).data(), &[1.0]);
        assert_eq!(adam.steps, 0, "a refused step does not count");
    }
}
