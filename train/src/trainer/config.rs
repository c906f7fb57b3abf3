//! What defines a training run: the head, the optimiser and the run's configuration (written as
//! JSON beside its outputs, compared on resume and across the ranks of a data-parallel run).

use crate::checkpoint;
use crate::data::augment::Augment;
use crate::data::Preset;
use crate::error::{Error, Result};
use homnet_core::model::heads::Bins;
use homnet_core::model::NetConfig;
use homnet_core::nn::{CosineLr, Schedule, StepLr};
use std::path::PathBuf;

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
    /// A later stage's training labels clamped to [-rho, rho] (its outputs are, when it runs);
    /// validation keeps the true residuals.
    pub clip_residuals: bool,
    /// Distillation: a teacher cascade's files, in order (f32 or int8 weights files; empty:
    /// none). Each training pair's regression target becomes (1 - w) label + w teacher, w =
    /// [`TrainConfig::distill_weight`] (the same, up to a constant, as w times the L2 loss to
    /// the teacher's offsets plus (1 - w) times the L2 loss to the label). Validation keeps
    /// the labels.
    pub teacher: Vec<PathBuf>,
    /// The teacher's weight in the target, in (0, 1] (with a teacher).
    pub distill_weight: f32,
    /// Set by [`Trainer::new`](super::Trainer::new): the teacher's file names and checksums.
    pub teacher_source: Option<String>,
    /// Set by [`Trainer::new`](super::Trainer::new): the earlier stages' file names and checksums (recorded in the
    /// config, so a resume with other stage files is refused).
    pub stage_source: Option<String>,
    /// Set by [`Trainer::new`](super::Trainer::new): `init_from`'s file name and checksum (no machine's path).
    pub init_source: Option<String>,
    /// Processes sharing each batch (data-parallel, [`Trainer::new_parallel`](super::Trainer::new_parallel)); 1: one process.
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
            clip_residuals: false,
            teacher: Vec::new(),
            distill_weight: 0.5,
            teacher_source: None,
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

    pub(super) fn bins(&self) -> Option<Bins> {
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
        if self.clip_residuals && self.stage_of.is_empty() {
            return bad("--clip-residuals clamps a later stage's labels: it needs --stage-of".into());
        }
        if !self.teacher.is_empty() {
            if !(self.distill_weight > 0.0 && self.distill_weight <= 1.0) {
                return bad(format!(
                    "--distill-weight is the teacher's share of the target, in (0, 1], got {}",
                    self.distill_weight
                ));
            }
            if self.head != Head::Regression {
                return bad(
                    "--teacher distils a regression head's offsets: the classification head is not supported".into()
                );
            }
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
        if self.clip_residuals {
            v["clip_residuals"] = true.into();
        }
        if !self.teacher.is_empty() {
            let names: Vec<String> = self.teacher.iter().map(|p| crate::provenance::file_name(p)).collect();
            v["teacher"] = self.teacher_source.clone().unwrap_or_else(|| names.join(" -> ")).into();
            v["distill_weight"] = self.distill_weight.into();
        }
        if self.ranks > 1 {
            v["ranks"] = self.ranks.into();
            v["batch_norm"] = (if self.local_bn { "per rank" } else { "whole batch" }).into();
        }
        v.to_string()
    }
}
