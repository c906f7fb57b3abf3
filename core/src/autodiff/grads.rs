//! The result of a backward sweep: a gradient per parameter, and per leaf input that asked for
//! one.

use super::var::Var;
use super::{ParamId, ParamStore};
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use std::prelude::v1::*;

/// The gradients a backward sweep produced: per parameter and per input that asked for one.
#[derive(Debug, Default)]
pub struct Gradients {
    /// Indexed by `ParamId`; None for parameters the loss does not depend on.
    pub(crate) params: Vec<Option<Tensor>>,
    /// Gradients of inputs created with `Tape::input_requires_grad`.
    pub(crate) inputs: Vec<(Var, Tensor)>,
}

impl Gradients {
    /// Gradients for the parameters of a store, indexed by `ParamId` (for gradients computed
    /// or combined outside a tape).
    pub fn from_params(params: Vec<Option<Tensor>>) -> Gradients {
        Gradients { params, inputs: Vec::new() }
    }

    /// dL/dparam, if the loss depends on the parameter.
    pub fn param(&self, id: ParamId) -> Option<&Tensor> {
        self.params.get(id.0).and_then(|g| g.as_ref())
    }

    /// dL/dinput for an input made with `Tape::input_requires_grad`.
    pub fn input(&self, v: Var) -> Option<&Tensor> {
        self.inputs.iter().find(|(w, _)| *w == v).map(|(_, t)| t)
    }

    /// Fails naming the first parameter whose gradient holds a NaN or Inf.
    pub fn check_finite(&self, store: &ParamStore) -> Result<()> {
        for (i, g) in self.params.iter().enumerate() {
            if let Some(g) = g {
                if let Some(index) = crate::error::first_non_finite(g.data()) {
                    return Err(Error::NonFiniteParam {
                        op: "backward",
                        param: store.name(ParamId(i)).to_string(),
                        index,
                        value: g.data()[index],
                    });
                }
            }
        }
        Ok(())
    }
}
