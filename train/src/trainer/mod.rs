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
use crate::data::{Pair, PairGenerator};
use crate::error::{Error, Result};
use homnet_core::autodiff::ParamStore;
use homnet_core::autodiff::Tape;
use homnet_core::geometry::mean_corner_error;
use homnet_core::model::heads::{decode_classification, push_pair_input, regression_offset, regression_target};
use homnet_core::model::HomographyNet;
use homnet_core::nn::{Adam, Optimizer, Sgd};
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

mod config;
mod parallel;

pub use config::{Head, OptimizerKind, TrainConfig};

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
    log_dropped: usize,
    /// The distillation teacher (`TrainConfig::teacher`), loaded once.
    teacher: Option<crate::predict::cascade::Cascade>,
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

/// Mean Average Corner Error of predicted offsets against the pairs' labels (pixels).
fn mean_mace(pred: &[[f32; 8]], pairs: &[Pair]) -> Result<f64> {
    let mut total = 0.0;
    for (p, q) in pred.iter().zip(pairs) {
        total += mean_corner_error(&q.offsets.map(|v| v as f64), &p.map(|v| v as f64))?;
    }
    Ok(total / pairs.len() as f64)
}

/// The distillation target of each pair: (1 - w) label + w teacher, coordinate by coordinate.
pub fn distilled_targets(labels: &[[f32; 8]], teacher: &[[f32; 8]], w: f32) -> Vec<[f32; 8]> {
    labels.iter().zip(teacher).map(|(l, t)| std::array::from_fn(|k| (1.0 - w) * l[k] + w * t[k])).collect()
}

/// The teacher cascade's offsets on the training pairs (all its stages, one batch per stage).
fn teacher_offsets(teacher: &crate::predict::cascade::Cascade, pairs: &[Pair], patch: usize) -> Result<Vec<[f32; 8]>> {
    let pp = patch * patch;
    let (mut a, mut b) = (Vec::with_capacity(pairs.len() * pp), Vec::with_capacity(pairs.len() * pp));
    for q in pairs {
        a.extend_from_slice(&q.a);
        b.extend_from_slice(&q.b);
    }
    teacher.predict(&a, &b, pairs.len(), &teacher.passes(0))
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
            gen = gen.with_residuals(r.clone()).with_clipped_residuals(cfg.clip_residuals);
            Some(r)
        };
        let teacher = if cfg.teacher.is_empty() {
            None
        } else {
            let t = crate::predict::cascade::Cascade::load(&cfg.teacher)?;
            if t.input() != cfg.data.patch {
                return Err(Error::Config(format!(
                    "the teacher {} takes {} px inputs, the training pairs are {} px",
                    t.name(),
                    t.input(),
                    cfg.data.patch
                )));
            }
            cfg.teacher_source = Some(crate::provenance::describe(&cfg.teacher)?);
            Some(t)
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
        if let (Some(t), true) = (&teacher, lead && !val.is_empty()) {
            let mace = mean_mace(&teacher_offsets(t, &val, cfg.data.patch)?, &val)?;
            eprintln!(
                "homnet: distilling from {} (weight {}): its MACE on the {} validation pairs {mace:.2} px",
                t.name(),
                cfg.distill_weight,
                val.len()
            );
        }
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
                // A resume is not given --init-from (the weights come from the checkpoint):
                // where the run began stays as the checkpoint recorded it.
                if cfg.init_source.is_none() && cfg.init_from.is_none() {
                    cfg.init_source = recorded_start(&saved);
                }
            }
        }
        // Log lines of iterations after the checkpoint (a run killed or stopped past it) are
        // dropped: those iterations run again, to the same bits.
        let log_dropped = match lead && resume {
            true => trim_log(&out_dir.join("metrics.jsonl"), iteration)?,
            false => 0,
        };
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
            log_dropped,
            teacher,
        })
    }

    /// Lines of metrics.jsonl dropped at a resume: iterations after the checkpoint, which
    /// run again.
    pub fn log_lines_dropped(&self) -> usize {
        self.log_dropped
    }

    /// This process's rank (0 without peers).
    pub fn rank(&self) -> usize {
        self.peers.as_ref().map_or(0, |p| p.rank())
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
                    let labels: Vec<[f32; 8]> = pairs.iter().map(|q| q.offsets).collect();
                    let goal = match &self.teacher {
                        Some(teacher) => {
                            distilled_targets(&labels, &teacher_offsets(teacher, &pairs, p)?, self.cfg.distill_weight)
                        }
                        None => labels,
                    };
                    let t: Vec<f32> =
                        goal.iter().flat_map(|o| o.map(|o| regression_target(o, self.cfg.target_scale))).collect();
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
        let result = pred.and_then(|pred| mean_mace(&pred, &val));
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

/// True if two `to_json` configurations differ at most in `iterations`.
/// The `init_from` a saved configuration JSON records (None if it has none).
fn recorded_start(saved: &str) -> Option<String> {
    let v: serde_json::Value = serde_json::from_str(saved).ok()?;
    v.get("init_from")?.as_str().map(str::to_string)
}

/// Drops the lines of the metrics log at `path` whose iteration is after `iteration`
/// (rewritten atomically; lines that are not a record with an iteration are kept); returns
/// how many were dropped. A missing log is none.
fn trim_log(path: &Path, iteration: u64) -> Result<usize> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(Error::io(path, e)),
    };
    let after = |line: &str| {
        serde_json::from_str::<serde_json::Value>(line)
            .ok()
            .and_then(|v| v.get("iteration").and_then(|i| i.as_u64()))
            .is_some_and(|i| i > iteration)
    };
    let dropped = text.lines().filter(|l| after(l)).count();
    if dropped > 0 {
        crate::atomic::write_atomically(path, |w, tmp| {
            for line in text.lines().filter(|l| !after(l)) {
                writeln!(w, "{line}").map_err(|e| Error::io(tmp, e))?;
            }
            Ok(())
        })?;
    }
    Ok(dropped)
}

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
