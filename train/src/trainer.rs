//! The training loop: the paper's recipe by default (batch 64, SGD momentum 0.9, lr 0.005
//! divided by 10 every 30,000 iterations, 90,000 iterations, pairs streamed from the
//! `paper-train` generator), with atomic checkpoints, bit-for-bit resume, a metrics log,
//! validation MACE, a NaN guard and a clean stop on request (Ctrl-C).
//!
//! Reproducibility: iteration i trains on pairs i*B .. (i+1)*B of the generator and draws its
//! dropout masks from `Rng::new(seed ^ DROPOUT_STREAM).split(i)`, so the whole run is a pure
//! function of the configuration, and resuming from a checkpoint (model, momentum, BatchNorm
//! statistics, iteration) gives the same bits as never stopping.

use crate::checkpoint;
use crate::collective::{self, Collective};
use crate::data::augment::Augment;
use crate::data::{Pair, PairGenerator, Preset};
use crate::error::{Error, Result};
use homnet_core::autodiff::Tape;
use homnet_core::autodiff::{Gradients, ParamStore};
use homnet_core::geometry::mean_corner_error;
use homnet_core::model::heads::{decode_classification, push_pair_input, regression_offset, regression_target, Bins};
use homnet_core::model::{HomographyNet, NetConfig};
use homnet_core::nn::{Adam, CosineLr, Optimizer, Schedule, Sgd, StepLr};
use homnet_core::{Rng, Tensor};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

const DROPOUT_STREAM: u64 = 0xD20F_0D20;
const INIT_STREAM: u64 = 0x1A17;
const VAL_SEED: u64 = 0x7A1;
const RESIDUAL_STREAM: u64 = 0x5E51_D0A1;

/// Which head the network has.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Head {
    /// 8 outputs, MSE on offsets / `target_scale` (pixels by default). homnet's MSE is the mean
    /// over the N x 8 values, whose gradient (p - t) / (4N) is a quarter of Caffe's EuclideanLoss
    /// (1/(2N) sum ||p - t||^2, gradient (p - t) / N, the paper's): the paper's learning rate
    /// acts 4x smaller here (docs/training.md, "The loss scale").
    Regression,
    /// 8 x `bins` logits over [-rho, rho], softmax cross-entropy.
    Classification {
        /// Bins per coordinate.
        bins: usize,
    },
}

/// Which optimiser a run uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OptimizerKind {
    /// The paper's: SGD with momentum `TrainConfig::momentum`.
    Sgd,
    /// Adam with PyTorch's defaults for betas and eps unless set.
    Adam {
        /// Decay of the first moment.
        beta1: f32,
        /// Decay of the second moment.
        beta2: f32,
        /// Added to the second moment's root.
        eps: f32,
    },
}

impl OptimizerKind {
    /// Adam with PyTorch's default betas and epsilon.
    pub const ADAM_DEFAULT: OptimizerKind = OptimizerKind::Adam { beta1: 0.9, beta2: 0.999, eps: 1e-8 };
}

/// Everything that defines a run (written as JSON next to its outputs).
#[derive(Debug, Clone, PartialEq)]
pub struct TrainConfig {
    /// The network; `outputs` must match the head.
    pub net: NetConfig,
    /// Regression or classification.
    pub head: Head,
    /// Pair geometry (patch size must equal the network's input).
    pub data: Preset,
    /// Augmentations of the training pairs.
    pub augment: Augment,
    /// Pairs per iteration.
    pub batch: usize,
    /// SGD or Adam.
    pub optimizer: OptimizerKind,
    /// Regression head: pixels per output unit (1: regress pixels, the paper's setup).
    pub target_scale: f32,
    /// Learning rate at iteration 0.
    pub lr: f32,
    /// SGD momentum.
    pub momentum: f32,
    /// L2 weight decay added to the gradients.
    pub weight_decay: f32,
    /// Iterations between learning-rate steps.
    pub lr_step: u64,
    /// Factor of each learning-rate step.
    pub lr_gamma: f32,
    /// Iterations of a cosine decay after the warm-up, replacing the step schedule (0: the
    /// step schedule).
    pub cosine: u64,
    /// Iterations of linear warm-up before the cosine.
    pub warmup: u64,
    /// The cosine's final rate as a fraction of `lr`.
    pub lr_floor: f32,
    /// Train on a random one of the square's eight symmetries of each pair (flips and
    /// transposes of both patches, the label conjugated to match: `symmetry::Variant`).
    pub symmetry_augment: bool,
    /// Iterations in all.
    pub iterations: u64,
    /// Seed of initialisation, pairs and dropout.
    pub seed: u64,
    /// Iterations between checkpoints.
    pub checkpoint_every: u64,
    /// Checkpoints kept.
    pub keep_checkpoints: usize,
    /// Iterations between validations (0: never).
    pub val_every: u64,
    /// Validation pairs.
    pub val_pairs: usize,
    /// Start from another run's weights (tensors whose name and shape match; e.g. a run at a
    /// smaller rho, or the regression trunk for the classification head).
    pub init_from: Option<PathBuf>,
    /// A later cascade stage: the earlier stages' files, in order (empty: a first stage). Pairs
    /// are made as the stage sees them at test time (`data::residuals`).
    pub stage_of: Vec<PathBuf>,
    /// Training pairs on which the earlier stages' errors are measured at start-up.
    pub residual_pairs: usize,
    /// Set by [`Trainer::new`]: the earlier stages' file names and checksums (recorded in the
    /// config, so a resume with other stage files is refused).
    pub stage_source: Option<String>,
    /// Set by [`Trainer::new`]: `init_from`'s file name and checksum (no machine's path).
    pub init_source: Option<String>,
    /// Processes sharing each batch (data-parallel, [`Trainer::new_parallel`]); 1: one process.
    pub ranks: usize,
    /// With several ranks: each rank's batch norm uses its own share's statistics (and the
    /// running statistics are averaged over the ranks after each step) instead of the whole
    /// batch's (the default, which makes N ranks compute what one process at the same batch
    /// computes, up to the order of the sums).
    pub local_bn: bool,
}

impl TrainConfig {
    /// The paper's recipe on the paper network, regression head.
    pub fn paper() -> TrainConfig {
        TrainConfig {
            net: NetConfig::paper(),
            head: Head::Regression,
            data: Preset::PAPER_TRAIN,
            augment: Augment::default(),
            batch: 64,
            optimizer: OptimizerKind::Sgd,
            target_scale: 1.0,
            lr: 0.005,
            momentum: 0.9,
            weight_decay: 0.0,
            lr_step: 30_000,
            lr_gamma: 0.1,
            cosine: 0,
            warmup: 0,
            lr_floor: 0.0,
            symmetry_augment: false,
            iterations: 90_000,
            seed: 0,
            checkpoint_every: 1000,
            keep_checkpoints: 3,
            val_every: 1000,
            val_pairs: 1000,
            init_from: None,
            stage_of: Vec::new(),
            residual_pairs: 2048,
            stage_source: None,
            init_source: None,
            ranks: 1,
            local_bn: false,
        }
    }

    /// The learning-rate schedule.
    pub fn schedule(&self) -> Schedule {
        match self.cosine {
            0 => Schedule::Step(StepLr { base: self.lr, gamma: self.lr_gamma, step: self.lr_step }),
            length => Schedule::Cosine(CosineLr { base: self.lr, warmup: self.warmup, length, floor: self.lr_floor }),
        }
    }

    fn bins(&self) -> Option<Bins> {
        match self.head {
            Head::Classification { bins } => Some(Bins { count: bins, rho: self.data.rho }),
            Head::Regression => None,
        }
    }

    /// Fails naming the first inconsistent setting.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        self.data.check()?;
        if self.net.input != self.data.patch {
            return bad(format!(
                "the network's input {} differs from the patch size {}",
                self.net.input, self.data.patch
            ));
        }
        let want = match self.head {
            Head::Regression => 8,
            Head::Classification { bins } if bins >= 2 => 8 * bins,
            Head::Classification { bins } => {
                return bad(format!("the classification head needs at least 2 bins, got {bins}"))
            }
        };
        if self.net.outputs != want {
            return bad(format!("the network has {} outputs, the head needs {want}", self.net.outputs));
        }
        if self.batch == 0 || self.iterations == 0 {
            return bad("batch size and iterations must be at least 1".into());
        }
        if !(self.lr > 0.0 && self.lr.is_finite() && self.lr_gamma > 0.0 && self.lr_gamma <= 1.0) {
            return bad(format!(
                "learning rate must be positive and gamma in (0, 1], got {} and {}",
                self.lr, self.lr_gamma
            ));
        }
        if self.cosine == 0 && (self.warmup > 0 || self.lr_floor != 0.0) {
            return bad("--warmup and --lr-floor shape the cosine schedule: give --cosine too".into());
        }
        if !(self.lr_floor.is_finite() && (0.0..=1.0).contains(&self.lr_floor)) {
            return bad(format!("the cosine's floor is a fraction of --lr in [0, 1], got {}", self.lr_floor));
        }
        if !(self.target_scale > 0.0 && self.target_scale.is_finite()) {
            return bad(format!("the target scale must be positive, got {}", self.target_scale));
        }
        if !self.stage_of.is_empty() && self.residual_pairs == 0 {
            return bad("a later stage needs --residual-pairs of at least 1".into());
        }
        if self.ranks == 0 || !self.batch.is_multiple_of(self.ranks) {
            return bad(format!("the batch {} does not split evenly over {} ranks", self.batch, self.ranks));
        }
        if self.checkpoint_every == 0 || self.keep_checkpoints == 0 {
            return bad("checkpoint interval and the number kept must be at least 1".into());
        }
        Ok(())
    }

    /// The configuration as JSON (what `config.json` holds; also compared on resume).
    pub fn to_json(&self) -> String {
        let head = match self.head {
            Head::Regression => serde_json::json!({"kind": "regression"}),
            Head::Classification { bins } => serde_json::json!({"kind": "classification", "bins": bins}),
        };
        let optimizer = match self.optimizer {
            OptimizerKind::Sgd => serde_json::json!({"kind": "sgd"}),
            OptimizerKind::Adam { beta1, beta2, eps } => {
                serde_json::json!({"kind": "adam", "beta1": beta1, "beta2": beta2, "eps": eps})
            }
        };
        let mut v = serde_json::json!({
            "optimizer": optimizer,
            "target_scale": self.target_scale,
            "net": serde_json::from_str::<serde_json::Value>(&checkpoint::config_json(&self.net)).expect("valid JSON"),
            "head": head,
            "data": {"preset": self.data.name, "width": self.data.width, "height": self.data.height, "patch": self.data.patch, "rho": self.data.rho},
            "augment": format!("{:?}", self.augment),
            "batch": self.batch, "lr": self.lr, "momentum": self.momentum, "weight_decay": self.weight_decay,
            "lr_step": self.lr_step, "lr_gamma": self.lr_gamma, "iterations": self.iterations, "seed": self.seed,
            "checkpoint_every": self.checkpoint_every, "keep_checkpoints": self.keep_checkpoints,
            "val_every": self.val_every, "val_pairs": self.val_pairs,
            "init_from": self.init_source.clone().or_else(|| self.init_from.as_ref().map(|p| crate::provenance::file_name(p))),
            "stage_of": self.stage_source,
            "residual_pairs": if self.stage_of.is_empty() { None } else { Some(self.residual_pairs) },
        });
        if self.cosine > 0 {
            v["schedule"] = serde_json::json!({"kind": "cosine", "length": self.cosine, "warmup": self.warmup, "floor": self.lr_floor});
        }
        if self.symmetry_augment {
            v["symmetry_augment"] = true.into();
        }
        if self.ranks > 1 {
            v["ranks"] = self.ranks.into();
            v["batch_norm"] = (if self.local_bn { "per rank" } else { "whole batch" }).into();
        }
        v.to_string()
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Iterations completed (in total, across resumes).
    pub iteration: u64,
    /// True if stopped on request before the last iteration (a checkpoint was saved).
    pub interrupted: bool,
    /// The loss of the last iteration.
    pub last_loss: f32,
    /// The last validation MACE, if any.
    pub last_val_mace: Option<f64>,
    /// The final weights file (only when the run completed).
    pub weights: Option<PathBuf>,
}

/// A training run over `images` (and `val_images` for validation), writing into `out_dir`.
pub struct Trainer {
    cfg: TrainConfig,
    net: HomographyNet,
    store: ParamStore,
    opt: Optimizer,
    gen: PairGenerator,
    val: Vec<Pair>,
    out_dir: PathBuf,
    iteration: u64,
    peers: Option<Arc<dyn Collective>>,
    exchange: Exchange,
}

/// Time and bytes a data-parallel run spent exchanging with the other ranks.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Exchange {
    /// Seconds inside the collective sums (gradients, batch-norm sums, the stop flag).
    pub seconds: f64,
    /// Bytes this rank contributed to them (each vector counted once).
    pub bytes: u64,
    /// Steps counted.
    pub steps: u64,
}

/// The network input for pairs: [N, 2, P, P], channel 0 = A, 1 = B, normalised.
pub fn input_tensor(pairs: &[Pair], patch: usize) -> Result<Tensor> {
    let pp = patch * patch;
    let mut data = Vec::with_capacity(pairs.len() * 2 * pp);
    for p in pairs {
        push_pair_input(&p.a, &p.b, &mut data);
    }
    Ok(Tensor::new(&[pairs.len(), 2, patch, patch], data)?)
}

impl Trainer {
    /// Builds the model from the configuration's seed (or, with `resume`, restores the latest
    /// checkpoint in `out_dir`, which must come from the same configuration).
    pub fn new(
        cfg: TrainConfig,
        images: Arc<Vec<crate::data::GrayImage>>,
        val_images: Option<Arc<Vec<crate::data::GrayImage>>>,
        out_dir: &Path,
        resume: bool,
    ) -> Result<Trainer> {
        if cfg.ranks != 1 {
            return Err(Error::Config(format!("a run over {} ranks is built with Trainer::new_parallel", cfg.ranks)));
        }
        Trainer::build(cfg, images, val_images, out_dir, resume, None)
    }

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

    fn build(
        cfg: TrainConfig,
        images: Arc<Vec<crate::data::GrayImage>>,
        val_images: Option<Arc<Vec<crate::data::GrayImage>>>,
        out_dir: &Path,
        resume: bool,
        peers: Option<Arc<dyn Collective>>,
    ) -> Result<Trainer> {
        cfg.validate()?;
        // Rank 0 (or the one process) reads and writes files; the other ranks get its state.
        let lead = peers.as_ref().is_none_or(|p| p.rank() == 0);
        if lead {
            std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
        }
        let mut store = ParamStore::new();
        let mut init = Rng::new(cfg.seed).split(INIT_STREAM);
        let mut net = HomographyNet::new(cfg.net, &mut store, &mut init)?;
        let mut cfg = cfg;
        if let Some(src) = cfg.init_from.as_ref().filter(|_| lead) {
            cfg.init_source = Some(crate::provenance::describe(std::slice::from_ref(src))?);
            let skipped = checkpoint::init_from(src, &mut net, &mut store)?;
            if !skipped.is_empty() {
                eprintln!("homnet: initialised from {}; kept fresh: {}", src.display(), skipped.join(", "));
            }
        }
        let mut opt = match cfg.optimizer {
            OptimizerKind::Sgd => Optimizer::Sgd(Sgd::new(&store, cfg.momentum, cfg.weight_decay)?),
            OptimizerKind::Adam { beta1, beta2, eps } => {
                Optimizer::Adam(Adam::new(&store, beta1, beta2, eps, cfg.weight_decay)?)
            }
        };
        let mut gen = PairGenerator::new(images.clone(), cfg.data, cfg.seed, cfg.augment.clone())?
            .with_symmetry_augment(cfg.symmetry_augment);
        let residuals = if cfg.stage_of.is_empty() {
            None
        } else {
            let r = Arc::new(crate::data::stage_errors::residuals_after(
                &cfg.stage_of,
                images,
                cfg.data,
                cfg.seed ^ RESIDUAL_STREAM,
                cfg.residual_pairs,
            )?);
            if lead {
                eprintln!(
                    "homnet: a later stage after {}: their error on {} training pairs: MACE {:.2} px, rms {:.2} px per coordinate",
                    r.source,
                    r.rows.len(),
                    r.mace(),
                    r.rms()
                );
            }
            cfg.stage_source = Some(r.source.clone());
            gen = gen.with_residuals(r.clone());
            Some(r)
        };
        let val = match (&val_images, cfg.val_every) {
            (Some(v), n) if n > 0 && cfg.val_pairs > 0 && lead => {
                let g = PairGenerator::new(v.clone(), cfg.data, VAL_SEED, Augment::default())?;
                let g = match &residuals {
                    Some(r) => g.with_residuals(r.clone()),
                    None => g,
                };
                g.batch(0, cfg.val_pairs)?
            }
            _ => Vec::new(),
        };
        let mut iteration = 0;
        if resume {
            if let Some(last) = checkpoint::list_checkpoints(out_dir)?.last() {
                iteration = checkpoint::load_checkpoint(last, &mut net, &mut store, &mut opt)?;
                let file = checkpoint::read_tensors(last, checkpoint::CHECKPOINT_FORMAT)?;
                let saved = file.metadata.get("train_config").cloned().unwrap_or_default();
                if !same_run(&saved, &cfg.to_json()) {
                    return Err(Error::Config(format!(
                        "{}: the checkpoint was written by a different configuration (only --iterations may change on resume)",
                        last.display()
                    )));
                }
            }
        }
        if lead {
            std::fs::write(out_dir.join("config.json"), cfg.to_json())
                .map_err(|e| Error::io(out_dir.join("config.json"), e))?;
        }
        Ok(Trainer {
            cfg,
            net,
            store,
            opt,
            gen,
            val,
            out_dir: out_dir.to_path_buf(),
            iteration,
            peers,
            exchange: Exchange::default(),
        })
    }

    /// This process's rank (0 without peers).
    pub fn rank(&self) -> usize {
        self.peers.as_ref().map_or(0, |p| p.rank())
    }

    /// What the run spent exchanging with the other ranks so far.
    pub fn exchange(&self) -> Exchange {
        self.exchange
    }

    /// Everything a rank needs to continue rank 0's run: iteration, optimiser steps, then the
    /// parameters, the optimiser's slots and the running statistics, as little-endian f32.
    fn state_bytes(&self) -> Vec<u8> {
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
    fn set_state_bytes(&mut self, bytes: &[u8]) -> Result<()> {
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
    fn share_gradients(&mut self, loss: f32, grads: Gradients) -> Result<(f32, Gradients)> {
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

    /// Iterations done.
    pub fn iteration(&self) -> u64 {
        self.iteration
    }

    /// The parameters.
    pub fn store(&self) -> &ParamStore {
        &self.store
    }

    /// The network.
    pub fn net(&self) -> &HomographyNet {
        &self.net
    }

    /// One optimiser step on the next batch; returns the loss. A non-finite loss is an error naming
    /// the iteration (nothing is written, so the last checkpoint stays the last good state).
    pub fn step(&mut self) -> Result<f32> {
        let (b, p) = (self.cfg.batch, self.cfg.data.patch);
        let (rank, size) = self.peers.as_ref().map_or((0, 1), |w| (w.rank(), w.size()));
        let share = b / size;
        let pairs = self.gen.batch(self.iteration * b as u64 + (rank * share) as u64, share)?;
        let x = input_tensor(&pairs, p)?;
        let mut dropout = Rng::new(self.cfg.seed ^ DROPOUT_STREAM).split(self.iteration);
        if size > 1 {
            dropout = dropout.split(rank as u64);
        }
        let shares = self.peers.as_deref().filter(|_| !self.cfg.local_bn).map(collective::RankShares::new);
        let it = self.iteration;
        let nan = |e: homnet_core::Error| match e {
            homnet_core::Error::NonFinite { what: "loss", value, .. } => {
                Error::Config(format!("iteration {it}: the loss is {value}; stopping (the last checkpoint is intact)"))
            }
            other => Error::Config(format!("iteration {it}: {other}")),
        };
        let (loss, grads) = {
            let mut tape = match &shares {
                Some(s) => Tape::with_batch_shares(&self.store, s),
                None => Tape::new(&self.store),
            };
            let xv = tape.input(x)?;
            let out = self.net.forward(&mut tape, xv, true, &dropout)?;
            let loss = match self.cfg.bins() {
                None => {
                    let t: Vec<f32> = pairs
                        .iter()
                        .flat_map(|q| q.offsets.map(|o| regression_target(o, self.cfg.target_scale)))
                        .collect();
                    tape.mse(out, Tensor::new(&[share, 8], t)?)?
                }
                Some(bins) => {
                    let labels = pairs
                        .iter()
                        .flat_map(|q| q.offsets)
                        .map(|o| bins.label(o))
                        .collect::<homnet_core::Result<Vec<u32>>>()?;
                    tape.softmax_cross_entropy(out, labels, 8, bins.count)?
                }
            };
            let l = tape.scalar(loss)?;
            (l, tape.backward(loss).map_err(nan)?)
        };
        if let Some(s) = &shares {
            self.exchange.seconds += s.seconds.get();
            self.exchange.bytes += s.bytes.get();
        }
        let (loss, grads) = self.share_gradients(loss, grads)?;
        self.exchange.steps += u64::from(self.peers.is_some());
        self.opt.step(&mut self.store, &grads, self.cfg.schedule().lr(self.iteration)).map_err(nan)?;
        self.iteration += 1;
        Ok(loss)
    }

    /// Offsets predicted for pairs (eval mode), pixels.
    pub fn predict(&mut self, pairs: &[Pair]) -> Result<Vec<[f32; 8]>> {
        let mut out = Vec::with_capacity(pairs.len());
        for chunk in pairs.chunks(64) {
            let x = input_tensor(chunk, self.cfg.data.patch)?;
            let mut tape = Tape::new(&self.store);
            let xv = tape.input(x)?;
            let y = self.net.forward(&mut tape, xv, false, &Rng::new(0))?;
            let y = tape.value(y)?;
            for row in y.data().chunks_exact(self.cfg.net.outputs) {
                out.push(match self.cfg.bins() {
                    None => std::array::from_fn(|k| regression_offset(row[k], self.cfg.target_scale)),
                    Some(bins) => decode_classification(row, bins)?.argmax,
                });
            }
        }
        Ok(out)
    }

    /// Mean Average Corner Error on the validation pairs (None without validation images).
    pub fn validate(&mut self) -> Result<Option<f64>> {
        if self.val.is_empty() {
            return Ok(None);
        }
        let val = std::mem::take(&mut self.val);
        let pred = self.predict(&val);
        let result = pred.and_then(|pred| {
            let mut total = 0.0;
            for (p, q) in pred.iter().zip(&val) {
                total += mean_corner_error(&q.offsets.map(|v| v as f64), &p.map(|v| v as f64))?;
            }
            Ok(total / val.len() as f64)
        });
        self.val = val;
        result.map(Some)
    }

    /// Writes a checkpoint for the current iteration and deletes all but the newest
    /// `keep_checkpoints`.
    pub fn checkpoint(&self) -> Result<PathBuf> {
        let path = checkpoint::checkpoint_path(&self.out_dir, self.iteration);
        checkpoint::save_checkpoint(&path, &self.net, &self.store, &self.opt, self.iteration, &self.cfg.to_json())?;
        let all = checkpoint::list_checkpoints(&self.out_dir)?;
        for old in all.iter().take(all.len().saturating_sub(self.cfg.keep_checkpoints)) {
            std::fs::remove_file(old).map_err(|e| Error::io(old, e))?;
        }
        Ok(path)
    }

    /// Writes the final weights file with the configuration and provenance in its metadata.
    pub fn write_weights(&self, path: &Path, provenance: &BTreeMap<String, String>) -> Result<()> {
        let mut meta = provenance.clone();
        meta.insert("format".into(), checkpoint::WEIGHTS_FORMAT.into());
        meta.insert("config".into(), checkpoint::config_json(&self.net.config));
        meta.insert("train_config".into(), self.cfg.to_json());
        meta.insert("iterations".into(), self.iteration.to_string());
        meta.insert(
            "head".into(),
            match self.cfg.head {
                Head::Regression => "regression".into(),
                Head::Classification { bins } => format!("classification/{bins}"),
            },
        );
        meta.insert("rho".into(), self.cfg.data.rho.to_string());
        meta.insert("target_scale".into(), self.cfg.target_scale.to_string());
        meta.insert("program".into(), format!("homnet {}", env!("CARGO_PKG_VERSION")));
        checkpoint::write_tensors(path, &checkpoint::model_tensors(&self.net, &self.store), &meta)
    }

    /// Trains up to `cfg.iterations`, checkpointing, validating and logging; stops cleanly
    /// (with a checkpoint) when `stop` becomes true. `on_step(iteration, loss, lr)` reports
    /// progress.
    pub fn run(
        &mut self,
        stop: &AtomicBool,
        provenance: &BTreeMap<String, String>,
        on_step: &mut dyn FnMut(u64, f32, f32, Option<f64>),
    ) -> Result<Outcome> {
        let lead = self.rank() == 0;
        let log_path = self.out_dir.join("metrics.jsonl");
        let mut log = match lead {
            true => Some(
                std::fs::OpenOptions::new()
                    .create(true)
                    .append(true)
                    .open(&log_path)
                    .map_err(|e| Error::io(&log_path, e))?,
            ),
            false => None,
        };
        let start = Instant::now();
        let first = self.iteration;
        let (mut last_loss, mut last_val) = (f32::NAN, None);
        while self.iteration < self.cfg.iterations {
            // With peers, any rank's stop request stops every rank at the same iteration.
            let stopping = match self.peers.clone() {
                Some(w) => {
                    let t = Instant::now();
                    let any = !collective::ranks_where(&*w, stop.load(Ordering::Relaxed)).is_empty();
                    self.exchange.seconds += t.elapsed().as_secs_f64();
                    self.exchange.bytes += 8 * w.size() as u64;
                    any
                }
                None => stop.load(Ordering::Relaxed),
            };
            if stopping {
                if lead {
                    self.checkpoint()?;
                }
                return Ok(Outcome {
                    iteration: self.iteration,
                    interrupted: true,
                    last_loss,
                    last_val_mace: last_val,
                    weights: None,
                });
            }
            let lr = self.cfg.schedule().lr(self.iteration);
            last_loss = self.step()?;
            let it = self.iteration;
            let mut val = None;
            if self.cfg.val_every > 0 && (it.is_multiple_of(self.cfg.val_every) || it == self.cfg.iterations) {
                val = self.validate()?;
                last_val = val.or(last_val);
            }
            let elapsed = start.elapsed().as_secs_f64();
            let lr_shown: f64 = lr.to_string().parse().unwrap_or(lr as f64); // 0.005, not 0.004999999888
            let mut rec = serde_json::json!({"iteration": it, "loss": last_loss, "lr": lr_shown, "time_s": (elapsed * 1000.0).round() / 1000.0,
                                             "samples_per_s": ((it - first) as f64 * self.cfg.batch as f64 / elapsed * 100.0).round() / 100.0});
            if let Some(v) = val {
                rec["val_mace"] = serde_json::json!(v);
            }
            if self.peers.is_some() {
                rec["exchange_s"] = serde_json::json!((self.exchange.seconds * 1000.0).round() / 1000.0);
            }
            if let Some(log) = &mut log {
                writeln!(log, "{rec}").map_err(|e| Error::io(&log_path, e))?;
            }
            on_step(it, last_loss, lr, val);
            if lead && it.is_multiple_of(self.cfg.checkpoint_every) && it < self.cfg.iterations {
                self.checkpoint()?;
            }
        }
        if !lead {
            return Ok(Outcome {
                iteration: self.iteration,
                interrupted: false,
                last_loss,
                last_val_mace: None,
                weights: None,
            });
        }
        self.checkpoint()?;
        let weights = self.out_dir.join("model.safetensors");
        self.write_weights(&weights, provenance)?;
        crate::plot::plot_training_curve(&log_path, &self.out_dir.join("training.png"), "HomographyNet training")?;
        Ok(Outcome {
            iteration: self.iteration,
            interrupted: false,
            last_loss,
            last_val_mace: last_val,
            weights: Some(weights),
        })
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

/// True if two `to_json` configurations differ at most in `iterations`.
fn same_run(a: &str, b: &str) -> bool {
    let strip = |s: &str| -> Option<serde_json::Value> {
        let mut v: serde_json::Value = serde_json::from_str(s).ok()?;
        let o = v.as_object_mut()?;
        o.remove("iterations");
        // Fields added later with a null default (files written before them lack the key).
        // Where the weights started does not matter once a checkpoint holds them (and files
        // written before init_from was recorded as a name and checksum held a path).
        o.remove("init_from");
        for key in ["stage_of", "residual_pairs"] {
            if o.get(key).is_some_and(|x| x.is_null()) {
                o.remove(key);
            }
        }
        Some(v)
    };
    matches!((strip(a), strip(b)), (Some(x), Some(y)) if x == y)
}
