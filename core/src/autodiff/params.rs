//! `ParamStore`: the model's parameters as named tensors in insertion order.

use core::sync::atomic::{AtomicBool, Ordering};

use crate::error::{Error, Result};
use crate::tensor::Tensor;
use std::prelude::v1::*;

/// Index of a parameter in its `ParamStore`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ParamId(pub usize);

/// Every trainable parameter and buffer by name, in registration (forward) order.
#[derive(Debug, Default)]
pub struct ParamStore {
    names: Vec<String>,
    values: Vec<Tensor>,
    /// `verified[i]`: parameter i was found finite and has not been handed out mutably since,
    /// so `check_finite` need not read its 100+ MB again on every forward pass.
    verified: Vec<AtomicBool>,
}

impl Clone for ParamStore {
    fn clone(&self) -> ParamStore {
        ParamStore {
            names: self.names.clone(),
            values: self.values.clone(),
            verified: self.verified.iter().map(|v| AtomicBool::new(v.load(Ordering::Relaxed))).collect(),
        }
    }
}

impl PartialEq for ParamStore {
    fn eq(&self, other: &ParamStore) -> bool {
        self.names == other.names && self.values == other.values
    }
}

impl ParamStore {
    /// An empty store.
    pub fn new() -> ParamStore {
        ParamStore::default()
    }

    /// Adds a parameter; names must be unique.
    pub fn add(&mut self, name: &str, value: Tensor) -> Result<ParamId> {
        if self.names.iter().any(|n| n == name) {
            return Err(Error::InvalidArgument {
                op: "ParamStore::add",
                detail: format!("a parameter named '{name}' exists already"),
            });
        }
        self.names.push(name.to_string());
        self.values.push(value);
        self.verified.push(AtomicBool::new(false));
        Ok(ParamId(self.values.len() - 1))
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// True if there are none.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The parameter `id` (panics on an id from another store: a programming error).
    pub fn get(&self, id: ParamId) -> &Tensor {
        &self.values[id.0]
    }

    /// Mutable access; the parameter will be checked for NaN/Inf again on its next use.
    pub fn get_mut(&mut self, id: ParamId) -> &mut Tensor {
        *self.verified[id.0].get_mut() = false;
        &mut self.values[id.0]
    }

    /// Fails naming the parameter if it holds a NaN or Inf. The scan runs once per change (a
    /// parameter is re-checked only after `get_mut`).
    pub fn check_finite(&self, id: ParamId) -> Result<()> {
        if self.verified[id.0].load(Ordering::Relaxed) {
            return Ok(());
        }
        let t = &self.values[id.0];
        if let Some(index) = crate::error::first_non_finite(t.data()) {
            return Err(Error::NonFiniteParam {
                op: "ParamStore::check_finite",
                param: self.names[id.0].clone(),
                index,
                value: t.data()[index],
            });
        }
        self.verified[id.0].store(true, Ordering::Relaxed);
        Ok(())
    }

    /// The name parameter `id` was registered under.
    pub fn name(&self, id: ParamId) -> &str {
        &self.names[id.0]
    }

    /// The parameter registered as `name`, if any.
    pub fn find(&self, name: &str) -> Option<ParamId> {
        self.names.iter().position(|n| n == name).map(ParamId)
    }

    /// (id, name, value) in order.
    pub fn iter(&self) -> impl Iterator<Item = (ParamId, &str, &Tensor)> {
        self.names.iter().zip(&self.values).enumerate().map(|(i, (n, v))| (ParamId(i), n.as_str(), v))
    }

    /// Total number of scalar parameters.
    pub fn numel(&self) -> usize {
        self.values.iter().map(|t| t.numel()).sum()
    }
}
