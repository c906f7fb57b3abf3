//! `homnet`'s command line: the argument types (clap) and one function per subcommand, each
//! returning the crate's typed [`Error`]. `src/bin/homnet.rs` only parses and reports.
//!
//! - [`train`]: `train`, `plot`; [`eval`]: `eval`, `eval-pairs`, `table`; [`estimate`]:
//!   `estimate`; [`data`]: `generate`, `export-pairs`; [`models`]: `quantize`, `random-model`,
//!   `demo`; [`bench`](mod@bench): `bench ...`.

pub mod bench;
pub mod data;
pub mod estimate;
pub mod eval;
pub mod models;
pub mod ranks;
pub mod train;

use crate::data::{self as pairs_data, augment::Augment, Preset};
use crate::error::{Error, Result};
use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Parser)]
#[command(
    name = "homnet",
    version,
    about = "Deep image homography estimation (HomographyNet) on a from-scratch CPU engine"
)]
/// The `homnet` command line.
pub struct Cli {
    /// The subcommand to run.
    #[command(subcommand)]
    pub command: Command,
}

/// Photometric and occlusion augmentations of training pairs (all off by default).
#[derive(Args, Debug, Clone)]
pub struct AugmentArgs {
    /// Motion blur of up to this many pixels, on half the patches (0: off).
    #[arg(long, default_value_t = 0)]
    pub motion_blur: u32,
    /// Gaussian noise with sigma up to this (0..1 scale; 0: off).
    #[arg(long, default_value_t = 0.0)]
    pub noise: f32,
    /// Brightness shift up to +-this (0..1 scale; 0: off).
    #[arg(long, default_value_t = 0.0)]
    pub brightness: f32,
    /// Contrast factor in 1 +- this (0: off).
    #[arg(long, default_value_t = 0.0)]
    pub contrast: f32,
    /// Up to this many occluding rectangles per patch (0: off).
    #[arg(long, default_value_t = 0)]
    pub occlusions: u32,
    /// Gamma v^g with g log-uniform in [1/this, this] (0: off).
    #[arg(long, default_value_t = 0.0)]
    pub gamma: f32,
    /// A multiplicative shading ramp of up to +-this across the patch (0: off).
    #[arg(long, default_value_t = 0.0)]
    pub shading: f32,
    /// Defocus (Gaussian) blur of sigma up to this many pixels, on half the patches (0: off).
    #[arg(long, default_value_t = 0.0)]
    pub defocus: f32,
    /// JPEG compression at a quality from this to 95, on half the patches (0: off).
    #[arg(long, default_value_t = 0)]
    pub jpeg: u32,
    /// Pairs that look like two photographs: every augmentation above at the strengths of
    /// `Augment::REAL_PHOTO` (motion blur 7, noise 0.04, brightness 0.25, contrast 0.4,
    /// occlusions 2, gamma 2, shading 0.4, defocus 2, JPEG 15); a flag given non-zero overrides.
    #[arg(long)]
    pub real_photo: bool,
}

impl AugmentArgs {
    /// The augmentations these flags ask for.
    pub fn build(&self) -> Augment {
        let base = if self.real_photo { Augment::REAL_PHOTO } else { Augment::default() };
        let pick_u = |v: u32, b: u32| if v != 0 { v } else { b };
        let pick_f = |v: f32, b: f32| if v != 0.0 { v } else { b };
        Augment {
            motion_blur: pick_u(self.motion_blur, base.motion_blur),
            noise: pick_f(self.noise, base.noise),
            brightness: pick_f(self.brightness, base.brightness),
            contrast: pick_f(self.contrast, base.contrast),
            occlusions: pick_u(self.occlusions, base.occlusions),
            gamma: pick_f(self.gamma, base.gamma),
            shading: pick_f(self.shading, base.shading),
            defocus: pick_f(self.defocus, base.defocus),
            jpeg: pick_u(self.jpeg, base.jpeg),
        }
    }
}

/// The flags of `homnet train`.
#[derive(Args, Debug, Clone)]
pub struct TrainArgs {
    /// Training image directory or file (repeatable); pairs are generated on the fly.
    #[arg(long, required = true)]
    pub images: Vec<PathBuf>,
    /// Validation image directory or file (repeatable): a fixed set of pairs scored by MACE.
    #[arg(long)]
    pub val_images: Vec<PathBuf>,
    /// Output directory: config.json, metrics.jsonl, checkpoints, model.safetensors.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue from the newest checkpoint in --out (same configuration; --iterations may grow).
    #[arg(long)]
    pub resume: bool,
    /// Network: paper (34.2 M parameters), compact (1.41 M), wide (the bundled wide model's
    /// network) or mobile (0.73 M; depthwise-separable, for boards).
    #[arg(long, default_value = "paper")]
    pub preset: String,
    /// regression (8 outputs, L2) or classification (8 x bins, cross-entropy).
    #[arg(long, default_value = "regression")]
    pub head: String,
    /// Bins per coordinate of the classification head (spread over [-rho, rho]).
    #[arg(long, default_value_t = 21)]
    pub bins: usize,
    /// Corner perturbation of the training pairs, pixels (the paper's: 32); the regression
    /// target is the offset in pixels divided by --target-scale.
    #[arg(long, default_value_t = 32.0)]
    pub rho: f32,
    /// Regression head: pixels per output unit (1: regress pixels, as the paper's Caffe setup).
    #[arg(long, default_value_t = 1.0)]
    pub target_scale: f32,
    /// Dropout probability after the last conv block and after FC1 (default: the preset's, 0.5).
    #[arg(long)]
    pub dropout: Option<f32>,
    /// Filters of each conv layer, comma-separated, instead of the preset's (as many layers as
    /// the preset; with --init-from, wider than the file's keeps what the file computes).
    #[arg(long, value_delimiter = ',')]
    pub convs: Vec<usize>,
    /// Width of FC1 instead of the preset's (with --init-from, wider keeps what the file computes).
    #[arg(long)]
    pub fc: Option<usize>,
    /// Pairs per iteration (with mpirun: the whole batch, split evenly over the ranks).
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// With mpirun: each rank's batch norm uses the statistics of its own share of the batch
    /// (default: the whole batch's, summed across ranks, as one process would compute them).
    #[arg(long)]
    pub local_bn: bool,
    /// sgd (the paper's, with --momentum) or adam (PyTorch's rule; --beta1, --beta2, --eps).
    #[arg(long, default_value = "sgd")]
    pub optimizer: String,
    /// Learning rate at iteration 0 (homnet's MSE gradient is a quarter of Caffe's: docs/training.md).
    #[arg(long, default_value_t = 0.005)]
    pub lr: f32,
    /// SGD momentum.
    #[arg(long, default_value_t = 0.9)]
    pub momentum: f32,
    #[arg(long, default_value_t = 0.9)]
    beta1: f32,
    #[arg(long, default_value_t = 0.999)]
    beta2: f32,
    /// Adam's epsilon.
    #[arg(long, default_value_t = 1e-8)]
    pub eps: f32,
    /// L2 weight decay added to the gradients (0: off).
    #[arg(long, default_value_t = 0.0)]
    pub weight_decay: f32,
    /// Divide the learning rate by 1/gamma every this many iterations.
    #[arg(long, default_value_t = 30_000)]
    pub lr_step: u64,
    /// Factor applied to the learning rate every --lr-step iterations.
    #[arg(long, default_value_t = 0.1)]
    pub lr_gamma: f32,
    /// Cosine schedule instead of the step one: after --warmup, the rate falls from --lr to
    /// --lr-floor x --lr along half a cosine over this many iterations, then stays (0: off).
    #[arg(long, default_value_t = 0)]
    pub cosine: u64,
    /// With --cosine: iterations of linear warm-up to --lr first.
    #[arg(long, default_value_t = 0)]
    pub warmup: u64,
    /// With --cosine: the final rate as a fraction of --lr.
    #[arg(long, default_value_t = 0.0)]
    pub lr_floor: f32,
    /// Show each training pair as a random one of the square's 8 flips and transposes (both
    /// patches alike, the label conjugated to match).
    #[arg(long)]
    pub symmetry_augment: bool,
    /// Iterations to train in all (a resumed run may raise it).
    #[arg(long, default_value_t = 90_000)]
    pub iterations: u64,
    /// Seed of the initialisation, the pairs and dropout (same seed, same bits).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Write a checkpoint every this many iterations.
    #[arg(long, default_value_t = 1000)]
    pub checkpoint_every: u64,
    /// Checkpoints kept (oldest deleted first).
    #[arg(long, default_value_t = 3)]
    pub keep: usize,
    /// Score the validation pairs every this many iterations (0: never).
    #[arg(long, default_value_t = 1000)]
    pub val_every: u64,
    /// Validation pairs (fixed for the run, cut from --val-images).
    #[arg(long, default_value_t = 1000)]
    pub val_pairs: usize,
    /// Worker threads (default: all cores; results do not depend on it).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Start from another run's weights or checkpoint (matching tensors only).
    #[arg(long)]
    pub init_from: Option<PathBuf>,
    /// Train a later cascade stage after these earlier stages (weights files, in order;
    /// repeatable): A is warped by their estimate with an error drawn from their errors
    /// measured at start-up, and the label is the residual (docs/training.md, "Cascades").
    #[arg(long)]
    pub stage_of: Vec<PathBuf>,
    /// Training pairs on which the earlier stages' errors are measured (with --stage-of).
    #[arg(long, default_value_t = 2048)]
    pub residual_pairs: usize,
    /// With --stage-of: clamp each training pair's residual label to [-rho, rho], as the
    /// stage's outputs are clamped when it runs (an earlier estimate far off can give labels
    /// of thousands of pixels, whose gradients swamp the optimiser's moments). Validation keeps
    /// the true residuals.
    #[arg(long)]
    pub clip_residuals: bool,
    /// Distil from a teacher: a cascade's weights files, in order (repeatable; f32 or int8,
    /// e.g. the bundled compact cascade). Each training pair's target becomes (1 - w) label +
    /// w teacher's offsets on the same pair, w = --distill-weight; validation keeps the labels.
    #[arg(long)]
    pub teacher: Vec<PathBuf>,
    /// The teacher's share of the target, in (0, 1] (with --teacher; default 0.5).
    #[arg(long)]
    pub distill_weight: Option<f32>,
    /// Augmentations of the training pairs.
    #[command(flatten)]
    pub augment: AugmentArgs,
}

/// The subcommands.
#[derive(Subcommand)]
pub enum Command {
    /// Trains HomographyNet (the paper's recipe by default), with checkpoints and resume; under
    /// `mpirun -np N` (built with the `mpi` feature), data-parallel over N ranks (docs/distributed.md).
    Train(Box<TrainArgs>),
    /// Scores a model on a fixed test set with the paper's protocol (resize to the network's
    /// input, offsets scaled back), against the identity baseline.
    Eval {
        /// Weights file (model.safetensors from `homnet train`); repeatable; none scores only
        /// the baselines.
        #[arg(long)]
        model: Vec<PathBuf>,
        /// Test set from `homnet generate --preset paper-test`.
        #[arg(long)]
        test: PathBuf,
        /// Baselines, comma-separated: identity, orb (ORB + RANSAC, pure Rust).
        #[arg(long, default_value = "identity", value_delimiter = ',')]
        baselines: Vec<String>,
        /// Also write the results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Draw the paper's bar chart (MACE per method, beside the paper's figures) as a PNG.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// A cascade: stage files in order, comma-separated (stage 1 first); repeatable, one
        /// row each. Each stage file alone is a one-stage model.
        #[arg(long)]
        cascade: Vec<String>,
        /// Also score each model with this many refinement passes (beyond the paper).
        #[arg(long, default_value_t = 0)]
        refine: usize,
        /// Also score each model and cascade averaged over this many symmetry variants of each
        /// pair (2, 4 or 8 flips and transposes; 16 adds A and B swapped, measured worse; K
        /// network passes per pair; beyond the paper; docs/eval.md).
        #[arg(long, default_value_t = 1)]
        symmetries: usize,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Prints the results table (markdown) of a JSON file from `homnet eval --json`, with the
    /// paper's figures beside ours: the README's and models/README.md's tables come from it.
    Table {
        /// The JSON written by `homnet eval ... --json`.
        eval: PathBuf,
    },
    /// Draws a run's training curve (loss, validation MACE) from its metrics.jsonl as a PNG.
    Plot {
        /// The run's output directory (as given to `homnet train --out`).
        #[arg(long)]
        run: PathBuf,
        /// The PNG to write (default: RUN/training.png).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Estimates the homography between two images with a trained model: prints the 3x3 matrix
    /// mapping A's pixels to B's and the 4-point offsets at A's corners (the data set's label
    /// convention: d_i = H_ba(c_i) - c_i).
    Estimate {
        /// Weights file (stage 1 of a cascade). Without it: the default real-pair estimator
        /// (classical start, the network's refinement, a confidence; docs/real-pairs.md).
        #[arg(long)]
        model: Option<PathBuf>,
        /// The default estimator's refinement network (default: the bundled one).
        #[arg(long, conflicts_with = "model")]
        refiner: Option<PathBuf>,
        /// A later cascade stage after --model (repeatable, in order; trained with
        /// `homnet train --stage-of`).
        #[arg(long)]
        stage: Vec<PathBuf>,
        /// Image A (any format `image` reads; colour becomes grey).
        a: PathBuf,
        /// Image B.
        b: PathBuf,
        /// Print JSON ({"h": [9 numbers], "offsets": \[8\], "confidence": \[4\] for classification}).
        #[arg(long)]
        json: bool,
        /// Draw A and B side by side with A's outline mapped into B (green: estimate, blue:
        /// ground truth) and, for the classification head, the 4 corner distributions.
        #[arg(long)]
        viz: Option<PathBuf>,
        /// Ground-truth homography A -> B: 9 numbers, row-major (the Oxford H1toNp layout).
        #[arg(long)]
        gt: Option<PathBuf>,
        /// resize (the whole image, default) or center-crop (the largest centred square).
        #[arg(long, default_value = "resize")]
        fit: String,
        /// Re-estimate on A warped by the estimate this many times (beyond the paper).
        #[arg(long, default_value_t = 0)]
        refine: usize,
        /// Average the estimate over this many flipped and transposed copies of the pair (2, 4
        /// or 8; 16 adds A and B swapped, measured worse; K passes; beyond the paper).
        #[arg(long, default_value_t = 1)]
        symmetries: usize,
        /// Accept images of different sizes (each is mapped to the input on its own).
        #[arg(long)]
        allow_different_sizes: bool,
    },
    /// Aligns two photographs with the default estimator and writes what a person judges the
    /// alignment by: A warped into B's frame, an overlay (A magenta, B green: grey where they
    /// agree) and a mosaic, plus the estimate as JSON.
    Align {
        /// Image A.
        a: PathBuf,
        /// Image B.
        b: PathBuf,
        /// Output directory (warped.png, overlay.png, mosaic.png, estimate.json).
        #[arg(long)]
        out: PathBuf,
        /// The refinement network (default: the bundled one).
        #[arg(long)]
        refiner: Option<PathBuf>,
        /// Also print the estimate as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Audit trace: one pair through the training graph (eval mode), the f32 engine and the
    /// int8 engine, every layer's output written to a safetensors file, and a per-layer table
    /// of the differences (crate docs of `homnet_train::trace`; replay it in PyTorch with
    /// tests/fixtures/replay_trace.py).
    Trace {
        /// f32 weights file (traces the graph and the f32 engine) or int8 file (the int8 engine).
        #[arg(long)]
        model: PathBuf,
        /// The int8 file of the same network, traced beside an f32 --model and compared with it.
        #[arg(long)]
        int8: Option<PathBuf>,
        /// Image A.
        a: PathBuf,
        /// Image B.
        b: PathBuf,
        /// Where to write the trace (safetensors).
        #[arg(long)]
        out: PathBuf,
        /// resize (the whole image, default) or center-crop, as `homnet estimate`.
        #[arg(long, default_value = "resize")]
        fit: String,
    },
    /// Scores real image pairs with ground truth (Oxford layout: img1..imgN, H1to2p..H1toNp):
    /// corner error of image 1's corners per pair, and the share correct at 1, 3 and 5 px.
    EvalPairs {
        /// A network to score the paper's way, whole images resized (repeatable).
        #[arg(long)]
        model: Vec<PathBuf>,
        /// A cascade to score the same way: stage files in order, comma-separated; repeatable,
        /// one row each.
        #[arg(long)]
        cascade: Vec<String>,
        /// A scene folder, or a folder of scene folders.
        #[arg(long)]
        dir: PathBuf,
        /// Extra baselines, comma-separated: orb (the paper's settings), detectors (each feature
        /// detector of the default estimator alone: rows orb-real and dog-real). The identity is
        /// always scored.
        #[arg(long, value_delimiter = ',')]
        baselines: Vec<String>,
        /// The default estimator's refinement network (default: the bundled
        /// models/real-refiner.safetensors).
        #[arg(long)]
        refiner: Option<PathBuf>,
        /// Leave out the default estimator (rows homnet, features, features+refine).
        #[arg(long)]
        no_default: bool,
        /// Also write the results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// The whole pipeline on the bundled CC0 images and the bundled model: a small test set with
    /// the paper's protocol, the model vs identity vs ORB + RANSAC, and a report in --out.
    Demo {
        /// Images to cut test pairs from (default: the bundled data/cc0, found from the current
        /// directory or HOMNET_HOME).
        #[arg(long)]
        images: Option<PathBuf>,
        /// Weights file (default: the bundled models/compact-regression.safetensors, found likewise).
        #[arg(long)]
        model: Option<PathBuf>,
        /// A later cascade stage after the model (repeatable; default with the bundled model:
        /// the bundled models/compact-regression-stage2.safetensors and -stage3, when present).
        #[arg(long)]
        stage: Vec<PathBuf>,
        /// Output directory of the report, chart and pictures.
        #[arg(long, default_value = "homnet-demo")]
        out: PathBuf,
        /// Test pairs cut from the images.
        #[arg(long, default_value_t = 200)]
        pairs: usize,
        /// Seed of the test pairs.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Post-training int8 quantisation: BatchNorm folded, per-channel int8 weights, activation
    /// scales from the largest activations over calibration pairs (a mobile network's outlier
    /// channels equalised first); writes a homnet-int8/2 file.
    Quantize {
        /// The f32 weights file (model.safetensors from `homnet train`).
        #[arg(long)]
        model: PathBuf,
        /// Images to cut calibration pairs from (repeatable).
        #[arg(long, required = true)]
        calib_images: Vec<PathBuf>,
        /// Calibration pairs.
        #[arg(long, default_value_t = 256)]
        calib_pairs: usize,
        /// Seed of the calibration pairs.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// For a later cascade stage: the earlier stages' f32 files (in order), so calibration
        /// uses the residual pairs the stage sees.
        #[arg(long)]
        stage_of: Vec<PathBuf>,
        /// Quantise a mobile network as it is, without first scaling its outlier channels down
        /// (equalisation keeps the f32 outputs and lets one activation scale fit every channel).
        #[arg(long)]
        no_equalise: bool,
        /// Where to write the int8 file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Writes an untrained (randomly initialised, He init, varied BatchNorm statistics) f32
    /// weights file: for benchmarks and the firmware profiles where no trained model exists.
    RandomModel {
        /// Network preset: paper or compact.
        #[arg(long, default_value = "paper")]
        preset: String,
        /// Seed of the initialisation.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Where to write the weights file.
        #[arg(long)]
        out: PathBuf,
    },
    /// Writes pairs for the firmware (u32 LE count, then per pair A and B as P x P u8 pixels),
    /// cut with the training geometry (paper-train: 128 px patches, rho 32).
    ExportPairs {
        /// Image directory or file (repeatable).
        #[arg(long, required = true)]
        images: Vec<PathBuf>,
        /// Number of pairs.
        #[arg(long, default_value_t = 3)]
        pairs: usize,
        /// Seed of the pairs.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file (u32 count, then the pairs' pixels).
        #[arg(long)]
        out: PathBuf,
    },
    /// Writes tone-only real pairs (a photograph against copies changed only in brightness,
    /// gamma, noise or JPEG; ground truth the identity) in the layout eval-pairs reads.
    TonePairs {
        /// An image file or a directory of them (one scene each).
        #[arg(long)]
        images: PathBuf,
        /// Output directory (one `tone-NAME` folder per image).
        #[arg(long)]
        out: PathBuf,
        /// Seed of the noise.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Writes moved real-looking pairs (a photograph against copies moved by a known homography
    /// and changed by viewpoint, zoom + rotation, defocus, motion blur, light or JPEG; exact
    /// ground truth) in the layout eval-pairs reads.
    MovedPairs {
        /// An image file or a directory of them (one scene each).
        #[arg(long)]
        images: PathBuf,
        /// Output directory (one `moved-NAME` folder per image).
        #[arg(long)]
        out: PathBuf,
        /// Seed of the motions and changes.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Writes a fixed data set of pairs (safetensors: u8 patches \[N,2,P,P\], f32 offsets \[N,8\],
    /// f32 corners \[N,4,2\], with metadata).
    Generate {
        /// Image directory or file (repeatable); directories are scanned recursively.
        #[arg(long, required = true)]
        images: Vec<PathBuf>,
        /// paper-train (320x240, 128 px patches, rho 32) or paper-test (640x480, 256, rho 64).
        #[arg(long, default_value = "paper-test")]
        preset: String,
        /// Number of pairs (default: the preset's, 5000 for paper-test).
        #[arg(long)]
        pairs: Option<usize>,
        /// Seed of the pairs.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file (.safetensors); written atomically.
        #[arg(long)]
        out: PathBuf,
        /// Augmentations applied to the pairs.
        #[command(flatten)]
        augment: AugmentArgs,
    },
    /// Benchmarks; each prints one JSON object per line.
    Bench {
        /// Which benchmark.
        #[command(subcommand)]
        what: BenchWhat,
    },
}

/// What the engine benchmarks run on.
#[derive(Args, Debug, Clone)]
pub struct EngineBench {
    /// An f32 weights file to time (default: random weights for each preset).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Presets to time with random weights (comma-separated).
    #[arg(long, default_value = "compact,paper", value_delimiter = ',')]
    pub presets: Vec<String>,
    /// Timed repetitions per figure (medians are reported).
    #[arg(long, default_value_t = 9)]
    pub reps: usize,
    /// Threads for the fast kernels (default: all cores); the portable kernels use one.
    #[arg(long)]
    pub threads: Option<usize>,
}

/// The benchmarks.
#[derive(Subcommand)]
pub enum BenchWhat {
    /// The full HomographyNet stack: per-layer forward/backward, a training step, batch-1 inference.
    Engine {
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Batch size of the training-step and per-layer figures.
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Timed repetitions (after one warm-up); medians are reported.
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// Network preset: paper, compact, wide or mobile (mobile: its depthwise layers'
        /// kernels, the backward by op, and the training step).
        #[arg(long, default_value = "paper")]
        preset: String,
        /// Filters of each conv layer, comma-separated, instead of the preset's (as `homnet
        /// train --convs`).
        #[arg(long, value_delimiter = ',')]
        convs: Vec<usize>,
    },
    /// Batch-1 latency of the planned (no-allocation) engine, f32 and int8, as JSON lines.
    Infer(EngineBench),
    /// int8 latency with each conv layer on each fast kernel this CPU can run there (outputs
    /// checked bit for bit): the data behind the per-layer kernel choice.
    Int8Convs(EngineBench),
    /// GEMM GFLOP/s on HomographyNet's im2col shapes, per backend.
    Gemm {
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Timed repetitions (medians are reported).
        #[arg(long, default_value_t = 5)]
        reps: usize,
    },
    /// The machine's f32 FMA peak, 1 thread and N threads.
    Peak {
        /// Threads for the N-thread figure (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Time per pair of what users call (the bundled int8 cascade at batch 1 and batched, the
    /// default real-pair estimator, the board cascade, ORB + RANSAC) on real pairs of full-size
    /// photographs, with each method's corner error on them; docs/bench/vs_opencv.sh sets
    /// OpenCV's SIFT and ORB beside it.
    Pairs {
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Real pairs in the Oxford layout (a scene folder with img1.*, img2.*, H1to2p, or a
        /// folder of them), e.g. ../shared/data/homogr.
        #[arg(long)]
        dir: PathBuf,
        /// Rounds over every method (medians over rounds in the summary lines).
        #[arg(long, default_value_t = 3)]
        rounds: usize,
        /// Pairs per call of the batched cascade.
        #[arg(long, default_value_t = 16)]
        batch: usize,
        /// The cascade's stage files, comma-separated (default: the bundled int8 cascade).
        #[arg(long, value_delimiter = ',')]
        cascade: Vec<PathBuf>,
        /// The board cascade's stage files, comma-separated (default: the bundled board
        /// cascade, models/board-regression{,-stage2,-stage3}.int8.safetensors, which the
        /// Cortex-M7 profile runs).
        #[arg(long, value_delimiter = ',')]
        board: Vec<PathBuf>,
        /// Methods to run, comma-separated (default: all: cascade-int8, cascade-int8-batched,
        /// default, board-cascade-int8, orb).
        #[arg(long, value_delimiter = ',')]
        methods: Vec<String>,
    },
    /// Pair-generator throughput (pairs/s) for paper-train.
    Data {
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Image directories or files (default: the bundled CC0 images).
        #[arg(long)]
        images: Vec<PathBuf>,
        /// Pairs per timed repetition.
        #[arg(long, default_value_t = 20_000)]
        pairs: usize,
        /// Timed repetitions (medians are reported).
        #[arg(long, default_value_t = 3)]
        reps: usize,
        /// Augmentations applied while generating.
        #[command(flatten)]
        augment: AugmentArgs,
    },
}

/// Set on the ranks of an MPI job other than rank 0: they print errors only.
pub static QUIET: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// True on a rank that prints errors only.
pub fn quiet() -> bool {
    QUIET.load(std::sync::atomic::Ordering::Relaxed)
}

/// Loads and resizes the images under `paths`, warning about unreadable files.
pub fn load_images(
    paths: &[PathBuf],
    preset: &Preset,
) -> Result<(Arc<Vec<pairs_data::GrayImage>>, pairs_data::LoadReport)> {
    let (images, report) = pairs_data::load_dir(paths, preset.width, preset.height)?;
    if !report.skipped.is_empty() && !quiet() {
        eprintln!("homnet: warning: skipped {} unreadable image file(s):", report.skipped.len());
        for (f, why) in report.skipped.iter().take(10) {
            eprintln!("  {}: {why}", f.display());
        }
    }
    if !quiet() {
        eprintln!("homnet: {} images loaded and resized to {}x{}", images.len(), preset.width, preset.height);
    }
    Ok((Arc::new(images), report))
}

/// A rayon pool of `threads` workers (default: all cores); 0 is a usage error.
pub fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool> {
    let n = threads.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    if n == 0 {
        return Err(Error::Usage("--threads must be at least 1".into()));
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .map_err(|e| Error::Threads { threads: n, detail: e.to_string() })
}

/// A progress bar with homnet's style; `template` is indicatif's, `len` the total.
pub fn progress_bar(len: u64, template: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(indicatif::ProgressStyle::with_template(template).expect("template").progress_chars("=> "));
    bar
}

/// Writes `bytes` to `path` atomically (a temporary file renamed into place).
pub fn write_file(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    crate::atomic::write_atomically(path, |w, p| {
        use std::io::Write;
        w.write_all(bytes).map_err(|e| Error::io(p, e))
    })
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Train(a) => train::train(&a),
        Command::Eval { model, test, baselines, json, plot, cascade, refine, symmetries, threads } => {
            let cascades: Vec<Vec<PathBuf>> =
                cascade.iter().map(|c| c.split(',').filter(|s| !s.is_empty()).map(PathBuf::from).collect()).collect();
            thread_pool(threads)?.install(|| {
                eval::eval(&model, &cascades, &test, &baselines, json.as_deref(), plot.as_deref(), refine, symmetries)
            })
        }
        Command::Table { eval } => eval::table(&eval),
        Command::Plot { run, out } => train::plot(&run, out),
        Command::Estimate {
            model,
            refiner,
            stage,
            a,
            b,
            json,
            viz,
            gt,
            fit,
            refine,
            symmetries,
            allow_different_sizes,
        } => {
            let opts = estimate::Options { json, viz, gt, fit, refine, symmetries, allow_different_sizes };
            match model {
                Some(model) => estimate::estimate(&model, &stage, &a, &b, &opts),
                None => {
                    if !stage.is_empty() || refine > 0 || symmetries > 1 {
                        return Err(Error::Usage(
                            "--stage, --refine and --symmetries apply to --model; the default estimator takes --refiner"
                                .into(),
                        ));
                    }
                    estimate::estimate_default(refiner.as_deref(), &a, &b, &opts)
                }
            }
        }
        Command::Align { a, b, out, refiner, json } => estimate::align(refiner.as_deref(), &a, &b, &out, json),
        Command::Trace { model, int8, a, b, out, fit } => {
            let req = crate::trace::TraceRequest { model, int8, a, b, fit: estimate::parse_fit(&fit)? };
            let t = crate::trace::trace(&req)?;
            crate::trace::write_trace(&t, &out)?;
            for (k, v) in t.metadata.iter().filter(|(k, _)| k.ends_with("_input")) {
                println!("{k}: {v}");
            }
            println!("{} tensors written to {}\n", t.tensors.len(), out.display());
            print!("{}", crate::trace::summary_table(&t.rows));
            Ok(())
        }
        Command::EvalPairs { model, cascade, dir, baselines, refiner, no_default, json, threads } => {
            let cascades: Vec<Vec<PathBuf>> =
                cascade.iter().map(|c| c.split(',').filter(|s| !s.is_empty()).map(PathBuf::from).collect()).collect();
            let args = eval::EvalPairsArgs {
                models: &model,
                cascades: &cascades,
                dir: &dir,
                baselines: &baselines,
                refiner: refiner.as_deref(),
                no_default,
                json: json.as_deref(),
            };
            thread_pool(threads)?.install(|| eval::eval_pairs(&args))
        }
        Command::Demo { images, model, stage, out, pairs, seed, threads } => {
            models::demo(images, model, stage, out, pairs, seed, threads)
        }
        Command::Quantize { model, calib_images, calib_pairs, seed, stage_of, no_equalise, out } => {
            models::quantize(&model, &calib_images, calib_pairs, seed, &stage_of, !no_equalise, &out)
        }
        Command::RandomModel { preset, seed, out } => models::random_model(&preset, seed, &out),
        Command::ExportPairs { images, pairs, seed, out } => data::export_pairs(&images, pairs, seed, &out),
        Command::Generate { images, preset, pairs, seed, out, augment } => {
            data::generate(&images, &preset, pairs, seed, &out, augment.build())
        }
        Command::TonePairs { images, out, seed } => {
            let scenes = crate::data::tone_pairs::write_tone_pairs(&images, &out, seed)?;
            eprintln!(
                "homnet: wrote {} scenes of {} tone-only pairs each into {}",
                scenes.len(),
                crate::data::tone_pairs::CHANGES.len(),
                out.display()
            );
            Ok(())
        }
        Command::MovedPairs { images, out, seed } => {
            let scenes = crate::data::moved_pairs::write_moved_pairs(&images, &out, seed)?;
            eprintln!(
                "homnet: wrote {} scenes of {} moved pairs each into {}",
                scenes.len(),
                crate::data::moved_pairs::CHANGES.len(),
                out.display()
            );
            Ok(())
        }
        Command::Bench { what } => bench::bench(what),
    }
}
