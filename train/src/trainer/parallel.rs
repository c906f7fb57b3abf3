//! A data-parallel run's side of the trainer: how a rank starts (checking it was started as rank
//! 0 was, then taking rank 0's state), the state a rank sends, and the gradient sum over the ranks.

use super::{Exchange, TrainConfig, Trainer};
use crate::collective::{self, Collective};
use crate::error::{Error, Result};
use homnet_core::autodiff::Gradients;
use homnet_core::Tensor;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

impl Trainer {
    /// One rank of a data-parallel run over `peers` (`cfg.ranks` of them): every rank trains on
    /// its share of each batch (pairs `i*B + r*B/N ..`: pair k of the run is the same pair for any
    /// N), the gradients are summed over the ranks in rank order, and every rank applies the same
    /// update. Only rank 0 reads `init_from` or the checkpoint to resume, and only rank 0 writes
    /// (configuration, metrics, checkpoints, the model); it sends its starting state to the
    /// others. Every rank must be started with the same configuration and images: a rank that
    /// differs from rank 0 fails naming the setting, and the others fail naming that rank.
    pub fn new_parallel(
        cfg: TrainConfig,
        images: Arc<Vec<crate::data::GrayImage>>,
        val_images: Option<Arc<Vec<crate::data::GrayImage>>>,
        out_dir: &Path,
        resume: bool,
        peers: Arc<dyn Collective>,
    ) -> Result<Trainer> {
        let (rank, size) = (peers.rank(), peers.size());
        if cfg.ranks != size {
            return Err(Error::Config(format!("the configuration says {} ranks, the job has {size}", cfg.ranks)));
        }
        let mine = agreement_text(&cfg, &images);
        let (theirs, differs) = collective::agree(&*peers, &mine);
        let odd = collective::ranks_where(&*peers, differs);
        if !odd.is_empty() {
            return Err(Error::Config(if differs {
                format!("rank {rank} was started differently from rank 0: {}", first_difference(&mine, &theirs))
            } else {
                let list: Vec<String> = odd.iter().map(|r| r.to_string()).collect();
                format!("rank {} started differently from rank 0 (its message names the setting)", list.join(", "))
            }));
        }
        let mut t = Trainer::build(cfg, images, val_images, out_dir, resume && rank == 0, Some(peers.clone()))?;
        let mut bytes = if rank == 0 { t.state_bytes() } else { Vec::new() };
        peers.broadcast(&mut bytes);
        if rank != 0 {
            t.set_state_bytes(&bytes)?;
        }
        Ok(t)
    }

    /// What the run spent exchanging with the other ranks so far.
    pub fn exchange(&self) -> Exchange {
        self.exchange
    }

    /// Everything a rank needs to continue rank 0's run: iteration, optimiser steps, then the
    /// parameters, the optimiser's slots and the running statistics, as little-endian f32.
    pub(super) fn state_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        out.extend(self.iteration.to_le_bytes());
        out.extend(self.opt.steps().to_le_bytes());
        let mut put = |d: &[f32]| out.extend(d.iter().flat_map(|v| v.to_le_bytes()));
        for (_, _, t) in self.store.iter() {
            put(t.data());
        }
        for (_, slot) in self.opt.slots() {
            for t in slot {
                put(t.data());
            }
        }
        for (_, bn) in self.net.batch_norms() {
            put(&bn.running.mean);
            put(&bn.running.var);
        }
        out
    }

    /// Restores [`Trainer::state_bytes`] of a trainer of the same configuration.
    pub(super) fn set_state_bytes(&mut self, bytes: &[u8]) -> Result<()> {
        let want = self.state_bytes().len();
        if bytes.len() != want {
            return Err(Error::Config(format!(
                "rank 0's training state is {} bytes, this rank's network needs {want}",
                bytes.len()
            )));
        }
        let u64_at = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().expect("8 bytes"));
        self.iteration = u64_at(0);
        self.opt.set_steps(u64_at(8));
        let mut floats = bytes[16..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        let mut fill = |dst: &mut [f32]| dst.iter_mut().for_each(|v| *v = floats.next().unwrap_or(f32::NAN));
        let ids: Vec<_> = self.store.iter().map(|(id, _, _)| id).collect();
        for &id in &ids {
            fill(self.store.get_mut(id).data_mut());
        }
        let slots: Vec<(&'static str, Vec<Tensor>)> =
            self.opt.slots().into_iter().map(|(name, ts)| (name, ts.to_vec())).collect();
        for (name, mut ts) in slots {
            for (i, t) in ts.iter_mut().enumerate() {
                fill(t.data_mut());
                self.opt.set_slot(name, i, t.clone())?;
            }
        }
        for (_, bn) in self.net.batch_norms_mut() {
            fill(&mut bn.running.mean);
            fill(&mut bn.running.var);
        }
        Ok(())
    }

    /// Sums the gradients (and, with per-rank batch norm, the running statistics) over the
    /// ranks in rank order and divides by their number; returns the mean loss.
    pub(super) fn share_gradients(&mut self, loss: f32, grads: Gradients) -> Result<(f32, Gradients)> {
        let Some(peers) = self.peers.clone() else { return Ok((loss, grads)) };
        let mut flat = Vec::new();
        let ids: Vec<_> = self.store.iter().map(|(id, _, t)| (id, t.data().len())).collect();
        for &(id, len) in &ids {
            match grads.param(id) {
                Some(g) => flat.extend_from_slice(g.data()),
                None => flat.extend(std::iter::repeat_n(0.0, len)),
            }
        }
        if self.cfg.local_bn {
            for (_, bn) in self.net.batch_norms() {
                flat.extend_from_slice(&bn.running.mean);
                flat.extend_from_slice(&bn.running.var);
            }
        }
        flat.push(loss);
        let t = Instant::now();
        peers.sum_f32(&mut flat);
        self.exchange.seconds += t.elapsed().as_secs_f64();
        self.exchange.bytes += flat.len() as u64 * 4;
        let scale = 1.0 / peers.size() as f32;
        flat.iter_mut().for_each(|v| *v *= scale);
        let mut at = 0;
        let mut params = Vec::with_capacity(ids.len());
        for (id, len) in ids {
            let shape = self.store.get(id).shape().to_vec();
            params.push(grads.param(id).map(|_| Tensor::new(&shape, flat[at..at + len].to_vec())).transpose()?);
            at += len;
        }
        if self.cfg.local_bn {
            for (_, bn) in self.net.batch_norms_mut() {
                let c = bn.running.mean.len();
                bn.running.mean.copy_from_slice(&flat[at..at + c]);
                bn.running.var.copy_from_slice(&flat[at + c..at + 2 * c]);
                at += 2 * c;
            }
        }
        Ok((flat[at], Gradients::from_params(params)))
    }
}

/// What every rank of a data-parallel run must agree on: the configuration and the images
/// (their count, sizes and a checksum of their pixels).
fn agreement_text(cfg: &TrainConfig, images: &[crate::data::GrayImage]) -> String {
    let mut sum = homnet_core::format::checksum::Crc32::new();
    for im in images {
        sum.update(&(im.width as u64).to_le_bytes());
        sum.update(&(im.height as u64).to_le_bytes());
        im.data.iter().for_each(|v| sum.update(&v.to_le_bytes()));
    }
    let crc = sum.finish();
    let mut v: serde_json::Value = serde_json::from_str(&cfg.to_json()).expect("to_json is JSON");
    v["train_images"] = format!("{} images, crc32:{crc:08x}", images.len()).into();
    v.to_string()
}

/// The first setting in which two `agreement_text`s differ, with both values.
fn first_difference(mine: &str, theirs: &str) -> String {
    let parse = |s: &str| serde_json::from_str::<serde_json::Value>(s).unwrap_or(serde_json::Value::Null);
    let (a, b) = (parse(mine), parse(theirs));
    fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value) -> Option<String> {
        match (a.as_object(), b.as_object()) {
            (Some(x), Some(y)) => {
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                keys.into_iter().find_map(|k| {
                    let null = serde_json::Value::Null;
                    let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                    walk(&p, x.get(k).unwrap_or(&null), y.get(k).unwrap_or(&null))
                })
            }
            _ if a != b => {
                // f32 settings as written on the command line (0.02, not 0.019999999552965164).
                let show = |v: &serde_json::Value| match v.as_f64().filter(|_| v.is_f64()) {
                    Some(x) => (x as f32).to_string(),
                    None => v.to_string(),
                };
                Some(format!("setting '{path}' is {} here and {} on rank 0", show(a), show(b)))
            }
            _ => None,
        }
    }
    walk("", &a, &b).unwrap_or_else(|| "the configurations differ".into())
}
