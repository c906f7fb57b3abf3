//! `homnet`: the command-line program.

use clap::{Args, Parser, Subcommand};
use homnet_train::data::{self, augment::Augment, dataset, PairGenerator, Preset};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

/// The bundled CC0 photographs (see data/ATTRIBUTION.md).

#[derive(Parser)]
#[command(
    name = "homnet",
    version,
    about = "Deep image homography estimation (HomographyNet) on a from-scratch CPU engine"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Args, Debug, Clone)]
struct AugmentArgs {
    /// Motion blur of up to this many pixels, on half the patches (0: off).
    #[arg(long, default_value_t = 0)]
    motion_blur: u32,
    /// Gaussian noise with sigma up to this (0..1 scale; 0: off).
    #[arg(long, default_value_t = 0.0)]
    noise: f32,
    /// Brightness shift up to +-this (0..1 scale; 0: off).
    #[arg(long, default_value_t = 0.0)]
    brightness: f32,
    /// Contrast factor in 1 +- this (0: off).
    #[arg(long, default_value_t = 0.0)]
    contrast: f32,
    /// Up to this many occluding rectangles per patch (0: off).
    #[arg(long, default_value_t = 0)]
    occlusions: u32,
}

impl AugmentArgs {
    fn build(&self) -> Augment {
        Augment {
            motion_blur: self.motion_blur,
            noise: self.noise,
            brightness: self.brightness,
            contrast: self.contrast,
            occlusions: self.occlusions,
        }
    }
}

#[derive(Args, Debug, Clone)]
struct TrainArgs {
    /// Training image directory or file (repeatable); pairs are generated on the fly.
    #[arg(long, required = true)]
    images: Vec<PathBuf>,
    /// Validation image directory or file (repeatable): a fixed set of pairs scored by MACE.
    #[arg(long)]
    val_images: Vec<PathBuf>,
    /// Output directory: config.json, metrics.jsonl, checkpoints, model.safetensors.
    #[arg(long)]
    out: PathBuf,
    /// Continue from the newest checkpoint in --out (same configuration; --iterations may grow).
    #[arg(long)]
    resume: bool,
    /// Network: paper (34.2 M parameters) or compact (1.41 M).
    #[arg(long, default_value = "paper")]
    preset: String,
    /// regression (8 outputs, L2) or classification (8 x bins, cross-entropy).
    #[arg(long, default_value = "regression")]
    head: String,
    #[arg(long, default_value_t = 21)]
    bins: usize,
    /// Corner perturbation of the training pairs, pixels (the paper's: 32); the regression
    /// target is offset / rho.
    #[arg(long, default_value_t = 32.0)]
    rho: f32,
    /// Regression head: pixels per output unit (1: regress pixels, as the paper's Caffe setup).
    #[arg(long, default_value_t = 1.0)]
    target_scale: f32,
    /// Dropout probability after the last conv block and after FC1 (default: the preset's, 0.5).
    #[arg(long)]
    dropout: Option<f32>,
    #[arg(long, default_value_t = 64)]
    batch: usize,
    /// sgd (the paper's, with --momentum) or adam (PyTorch's rule; --beta1, --beta2, --eps).
    #[arg(long, default_value = "sgd")]
    optimizer: String,
    #[arg(long, default_value_t = 0.005)]
    lr: f32,
    /// SGD momentum.
    #[arg(long, default_value_t = 0.9)]
    momentum: f32,
    #[arg(long, default_value_t = 0.9)]
    beta1: f32,
    #[arg(long, default_value_t = 0.999)]
    beta2: f32,
    #[arg(long, default_value_t = 1e-8)]
    eps: f32,
    #[arg(long, default_value_t = 0.0)]
    weight_decay: f32,
    /// Divide the learning rate by 1/gamma every this many iterations.
    #[arg(long, default_value_t = 30_000)]
    lr_step: u64,
    #[arg(long, default_value_t = 0.1)]
    lr_gamma: f32,
    #[arg(long, default_value_t = 90_000)]
    iterations: u64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 1000)]
    checkpoint_every: u64,
    /// Checkpoints kept (oldest deleted first).
    #[arg(long, default_value_t = 3)]
    keep: usize,
    #[arg(long, default_value_t = 1000)]
    val_every: u64,
    #[arg(long, default_value_t = 1000)]
    val_pairs: usize,
    #[arg(long)]
    threads: Option<usize>,
    /// Start from another run's weights or checkpoint (matching tensors only).
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Train a later cascade stage after these earlier stages (weights files, in order;
    /// repeatable): A is warped by their estimate with an error drawn from their errors
    /// measured at start-up, and the label is the residual (docs/training.md, "Cascades").
    #[arg(long)]
    stage_of: Vec<PathBuf>,
    /// Training pairs on which the earlier stages' errors are measured (with --stage-of).
    #[arg(long, default_value_t = 2048)]
    residual_pairs: usize,
    #[command(flatten)]
    augment: AugmentArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Trains HomographyNet (the paper's recipe by default), with checkpoints and resume.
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
        /// Weights file (stage 1 of a cascade).
        #[arg(long)]
        model: PathBuf,
        /// A later cascade stage after --model (repeatable, in order; trained with
        /// `homnet train --stage-of`).
        #[arg(long)]
        stage: Vec<PathBuf>,
        a: PathBuf,
        b: PathBuf,
        /// Print JSON ({"h": [9 numbers], "offsets": [8], "confidence": [4] for classification}).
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
        /// Accept images of different sizes (each is mapped to the input on its own).
        #[arg(long)]
        allow_different_sizes: bool,
    },
    /// Scores real image pairs with ground truth (Oxford layout: img1..imgN, H1to2p..H1toNp):
    /// corner error of image 1's corners per pair, and the share correct at 1, 3 and 5 px.
    EvalPairs {
        /// Weights file; without it only the baselines are scored.
        #[arg(long)]
        model: Option<PathBuf>,
        /// A scene folder, or a folder of scene folders.
        #[arg(long)]
        dir: PathBuf,
        /// Extra baselines, comma-separated: orb. (The identity is always scored.)
        #[arg(long, value_delimiter = ',')]
        baselines: Vec<String>,
        #[arg(long)]
        json: Option<PathBuf>,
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
        /// the bundled models/compact-regression-stage2.safetensors, when present).
        #[arg(long)]
        stage: Vec<PathBuf>,
        #[arg(long, default_value = "homnet-demo")]
        out: PathBuf,
        #[arg(long, default_value_t = 200)]
        pairs: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Post-training int8 quantisation: BatchNorm folded, per-channel int8 weights, activation
    /// scales from the largest activations over calibration pairs; writes a homnet-int8/2 file.
    Quantize {
        /// The f32 weights file (model.safetensors from `homnet train`).
        #[arg(long)]
        model: PathBuf,
        /// Images to cut calibration pairs from (repeatable).
        #[arg(long, required = true)]
        calib_images: Vec<PathBuf>,
        #[arg(long, default_value_t = 256)]
        calib_pairs: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// For a later cascade stage: the earlier stages' f32 files (in order), so calibration
        /// uses the residual pairs the stage sees.
        #[arg(long)]
        stage_of: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Writes an untrained (randomly initialised, He init, varied BatchNorm statistics) f32
    /// weights file: for benchmarks and the firmware profiles where no trained model exists.
    RandomModel {
        #[arg(long, default_value = "paper")]
        preset: String,
        #[arg(long, default_value_t = 7)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Writes pairs for the firmware (u32 LE count, then per pair A and B as P x P u8 pixels),
    /// cut with the training geometry (paper-train: 128 px patches, rho 32).
    ExportPairs {
        #[arg(long, required = true)]
        images: Vec<PathBuf>,
        #[arg(long, default_value_t = 3)]
        pairs: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Writes a fixed data set of pairs (safetensors: u8 patches [N,2,P,P], f32 offsets [N,8],
    /// f32 corners [N,4,2], with metadata).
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
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output file (.safetensors); written atomically.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        augment: AugmentArgs,
    },
    /// Benchmarks; each prints one JSON object per line.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Subcommand)]
enum BenchWhat {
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
        /// Network preset: paper or compact.
        #[arg(long, default_value = "paper")]
        preset: String,
    },
    /// Batch-1 latency of the planned (no-allocation) engine, f32 and int8, as JSON lines.
    Infer {
        /// An f32 weights file to time (default: random weights for both presets).
        #[arg(long)]
        model: Option<PathBuf>,
        /// Presets to time with random weights (comma-separated).
        #[arg(long, default_value = "compact,paper", value_delimiter = ',')]
        presets: Vec<String>,
        #[arg(long, default_value_t = 9)]
        reps: usize,
        /// Threads for the fast kernels (default: all cores); the portable kernels use one.
        #[arg(long)]
        threads: Option<usize>,
    },
    /// GEMM GFLOP/s on HomographyNet's im2col shapes, per backend.
    Gemm {
        #[arg(long)]
        threads: Option<usize>,
        #[arg(long, default_value_t = 5)]
        reps: usize,
    },
    /// The machine's f32 FMA peak, 1 thread and N threads.
    Peak {
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Pair-generator throughput (pairs/s) for paper-train.
    Data {
        #[arg(long)]
        threads: Option<usize>,
        /// Image directories or files (default: the bundled CC0 images).
        #[arg(long)]
        images: Vec<PathBuf>,
        /// Pairs per timed repetition.
        #[arg(long, default_value_t = 20_000)]
        pairs: usize,
        #[arg(long, default_value_t = 3)]
        reps: usize,
        #[command(flatten)]
        augment: AugmentArgs,
    },
}

fn load_images(paths: &[PathBuf], preset: &Preset) -> Result<(Arc<Vec<data::GrayImage>>, data::LoadReport), String> {
    let (images, report) = data::load_dir(paths, preset.width, preset.height).map_err(|e| e.to_string())?;
    if !report.skipped.is_empty() {
        eprintln!("homnet: warning: skipped {} unreadable image file(s):", report.skipped.len());
        for (f, why) in report.skipped.iter().take(10) {
            eprintln!("  {}: {why}", f.display());
        }
    }
    eprintln!("homnet: {} images loaded and resized to {}x{}", images.len(), preset.width, preset.height);
    Ok((Arc::new(images), report))
}

fn generate(
    images: &[PathBuf],
    preset: &str,
    pairs: Option<usize>,
    seed: u64,
    out: &PathBuf,
    augment: Augment,
) -> Result<(), String> {
    let preset = Preset::by_name(preset).map_err(|e| e.to_string())?;
    let n = match pairs {
        Some(n) if n == 0 || n > homnet_train::limits::MAX_PAIRS => {
            return Err(format!("the number of pairs must be in 1..={}, got {n}", homnet_train::limits::MAX_PAIRS))
        }
        Some(n) => n,
        None if preset.pairs == 0 => return Err(format!("preset '{}' has no default size: give --pairs", preset.name)),
        None => preset.pairs,
    };
    let (imgs, report) = load_images(images, &preset)?;
    let gen = PairGenerator::new(imgs, preset, seed, augment.clone()).map_err(|e| e.to_string())?;
    let mut extra = BTreeMap::new();
    extra.insert("sources".to_string(), report.loaded.len().to_string());
    extra.insert("source_hash".to_string(), dataset::source_hash(&report.loaded));
    extra.insert("augment".to_string(), format!("{augment:?}"));
    let bar = indicatif::ProgressBar::new(n as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} generating [{bar:40}] {pos}/{len} pairs, {per_sec}, ETA {eta}",
        )
        .expect("template")
        .progress_chars("=> "),
    );
    let t = std::time::Instant::now();
    dataset::write_dataset(out, &gen, n, &extra, &|done| bar.set_position(done as u64)).map_err(|e| e.to_string())?;
    bar.finish_and_clear();
    eprintln!("homnet: wrote {n} pairs to {} in {:.1} s", out.display(), t.elapsed().as_secs_f64());
    Ok(())
}

fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool, String> {
    let n = threads.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    if n == 0 {
        return Err("--threads must be at least 1".into());
    }
    rayon::ThreadPoolBuilder::new().num_threads(n).build().map_err(|e| format!("cannot start {n} threads: {e}"))
}

fn train(a: TrainArgs) -> Result<(), String> {
    use homnet_train::trainer::{Head, OptimizerKind, TrainConfig, Trainer};
    let optimizer = match a.optimizer.as_str() {
        "sgd" => OptimizerKind::Sgd,
        "adam" => OptimizerKind::Adam { beta1: a.beta1, beta2: a.beta2, eps: a.eps },
        other => return Err(format!("unknown optimizer '{other}' (sgd, adam)")),
    };
    let head = match a.head.as_str() {
        "regression" => Head::Regression,
        "classification" => Head::Classification { bins: a.bins },
        other => return Err(format!("unknown head '{other}' (regression, classification)")),
    };
    let mut net = homnet_core::model::NetConfig::by_name(&a.preset).map_err(|e| e.to_string())?;
    if let Head::Classification { bins } = head {
        net = net.with_classification_head(bins);
    }
    if let Some(p) = a.dropout {
        homnet_core::ops::dropout::check_p(p).map_err(|e| e.to_string())?;
        net.dropout = p;
    }
    let cfg = TrainConfig {
        net,
        head,
        data: Preset { rho: a.rho, ..Preset::PAPER_TRAIN },
        augment: a.augment.build(),
        batch: a.batch,
        optimizer,
        target_scale: a.target_scale,
        lr: a.lr,
        momentum: a.momentum,
        weight_decay: a.weight_decay,
        lr_step: a.lr_step,
        lr_gamma: a.lr_gamma,
        iterations: a.iterations,
        seed: a.seed,
        checkpoint_every: a.checkpoint_every,
        keep_checkpoints: a.keep,
        val_every: a.val_every,
        val_pairs: a.val_pairs,
        init_from: a.init_from.clone(),
        stage_of: a.stage_of.clone(),
        residual_pairs: a.residual_pairs,
        stage_source: None,
        init_source: None,
    };
    cfg.validate().map_err(|e| e.to_string())?;
    let (imgs, report) = load_images(&a.images, &cfg.data)?;
    let val = if a.val_images.is_empty() { None } else { Some(load_images(&a.val_images, &cfg.data)?.0) };
    let mut provenance = BTreeMap::new();
    provenance.insert("train_images".to_string(), report.loaded.len().to_string());
    provenance.insert("train_source_hash".to_string(), dataset::source_hash(&report.loaded));
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || {
            eprintln!("\nhomnet: interrupt: saving a checkpoint after the current iteration");
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        })
        .map_err(|e| format!("cannot install the Ctrl-C handler: {e}"))?;
    }
    thread_pool(a.threads)?.install(|| {
        let mut trainer = Trainer::new(cfg.clone(), imgs, val, &a.out, a.resume).map_err(|e| e.to_string())?;
        if trainer.iteration() > 0 {
            eprintln!("homnet: resuming at iteration {}", trainer.iteration());
        }
        let bar = indicatif::ProgressBar::new(cfg.iterations);
        bar.set_position(trainer.iteration());
        bar.set_style(
            indicatif::ProgressStyle::with_template("{spinner} [{bar:30}] {pos}/{len} it  {msg}  ETA {eta}")
                .expect("template")
                .progress_chars("=> "),
        );
        let start = std::time::Instant::now();
        let first = trainer.iteration();
        let mut val_text = String::new();
        let outcome = trainer
            .run(&stop, &provenance, &mut |it, loss, lr, val| {
                if let Some(v) = val {
                    val_text = format!("  val MACE {v:.2} px");
                }
                let sps = (it - first) as f64 * cfg.batch as f64 / start.elapsed().as_secs_f64();
                bar.set_position(it);
                bar.set_message(format!("loss {loss:.4}  lr {lr:.2e}  {sps:.1} samples/s{val_text}"));
            })
            .map_err(|e| e.to_string())?;
        bar.finish_and_clear();
        match outcome.weights {
            Some(w) => eprintln!("homnet: trained {} iterations; weights in {}", outcome.iteration, w.display()),
            None => eprintln!(
                "homnet: stopped at iteration {}; checkpoint saved in {} (continue with --resume)",
                outcome.iteration,
                a.out.display()
            ),
        }
        Ok(())
    })
}

fn eval(
    models: &[PathBuf],
    cascades: &[Vec<PathBuf>],
    test: &std::path::Path,
    baselines: &[String],
    json: Option<&std::path::Path>,
    plot: Option<&std::path::Path>,
    refine: usize,
) -> Result<(), String> {
    use homnet_train::eval;
    for b in baselines {
        if !["identity", "orb"].contains(&b.as_str()) {
            return Err(format!("unknown baseline '{b}' (identity, orb)"));
        }
    }
    if models.is_empty() && cascades.is_empty() && baselines.is_empty() {
        return Err("nothing to evaluate: give --model, --cascade and/or --baselines".into());
    }
    let ds = dataset::read_dataset(test).map_err(|e| e.to_string())?;
    let mut loaded = Vec::new();
    for m in models {
        loaded.push(eval::load_model(m).map_err(|e| e.to_string())?);
    }
    let bar = |what: &str| {
        let bar = indicatif::ProgressBar::new(ds.pairs as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(&format!(
                "{{spinner}} {what} [{{bar:30}}] {{pos}}/{{len}} pairs, ETA {{eta}}"
            ))
            .expect("template")
            .progress_chars("=> "),
        );
        bar
    };
    let mut methods = Vec::new();
    for m in &mut loaded {
        let b = bar("network");
        let s = eval::network(m, &ds, 0, &|n| b.set_position(n as u64)).map_err(|e| e.to_string())?;
        b.finish_and_clear();
        methods.push(s);
        if refine > 0 {
            let b = bar("network + refinement");
            let s = eval::network(m, &ds, refine, &|n| b.set_position(n as u64)).map_err(|e| e.to_string())?;
            b.finish_and_clear();
            methods.push(s);
        }
    }
    for paths in cascades {
        let mut c = homnet_train::cascade::Cascade::load(paths).map_err(|e| e.to_string())?;
        for extra in if refine > 0 { vec![0, refine] } else { vec![0] } {
            let b = bar("cascade");
            let s = eval::cascade(&mut c, &ds, extra, &|n| b.set_position(n as u64)).map_err(|e| e.to_string())?;
            b.finish_and_clear();
            methods.push(s);
        }
    }
    for name in baselines {
        match name.as_str() {
            "identity" => methods.push(eval::identity(&ds).map_err(|e| e.to_string())?),
            _ => {
                let b = bar("ORB + RANSAC");
                let (s, fallbacks) =
                    eval::orb_baseline(&ds, &|n| b.set_position(n as u64)).map_err(|e| e.to_string())?;
                b.finish_and_clear();
                eprintln!(
                    "homnet: ORB + RANSAC found no homography on {fallbacks} of {} pairs (identity used)",
                    ds.pairs
                );
                methods.push(s);
            }
        }
    }
    println!("{} pairs from {}", ds.pairs, test.display());
    println!("{:<40} {:>10} {:>10} {:>10} {:>12}", "method", "MACE (px)", "median", "p90", "ms/pair");
    for s in &methods {
        println!("{:<40} {:>10.2} {:>10.2} {:>10.2} {:>12.2}", s.name, s.mace, s.median, s.p90, s.ms_per_pair);
    }
    if let Some(path) = json {
        let prov = |paths: &[PathBuf]| homnet_train::provenance::describe(paths).map_err(|e| e.to_string());
        let mut files = Vec::new();
        for m in models {
            files.push(prov(std::slice::from_ref(m))?);
        }
        for c in cascades {
            files.push(prov(c)?);
        }
        let v = serde_json::json!({
            "command": std::env::args().skip(1).collect::<Vec<_>>().join(" "),
            "test": homnet_train::provenance::file_name(test),
            "models": files,
            "pairs": ds.pairs,
            "methods": methods.iter().map(|s| serde_json::json!({"name": s.name, "mace": s.mace, "median": s.median, "p90": s.p90, "ms_per_pair": s.ms_per_pair})).collect::<Vec<_>>(),
        });
        let text = serde_json::to_string_pretty(&v).expect("JSON");
        homnet_train::atomic::write_atomically(path, |w, p| {
            use std::io::Write;
            w.write_all(text.as_bytes()).map_err(|e| homnet_train::error::Error::io(p, e))
        })
        .map_err(|e| e.to_string())?;
    }
    if let Some(path) = plot {
        let bars: Vec<(String, f64)> = methods.iter().map(|s| (s.name.clone(), s.mace)).collect();
        let title =
            format!("MACE on {} test pairs ({})", ds.pairs, test.file_name().and_then(|f| f.to_str()).unwrap_or(""));
        homnet_train::plot::plot_mace_bars(&bars, path, &title).map_err(|e| e.to_string())?;
        eprintln!("homnet: wrote {}", path.display());
    }
    Ok(())
}

fn parse_fit(fit: &str) -> Result<homnet_train::estimate::Fit, String> {
    match fit {
        "resize" => Ok(homnet_train::estimate::Fit::Resize),
        "center-crop" => Ok(homnet_train::estimate::Fit::CenterCrop),
        other => Err(format!("unknown --fit '{other}' (resize, center-crop)")),
    }
}

/// A and B side by side, A's outline mapped into B by each homography (A -> B).
fn draw_pair(
    a: &data::GrayImage,
    b: &data::GrayImage,
    quads: &[(&homnet_core::geometry::Homography, [u8; 3])],
    probabilities: Option<(&[f32], usize)>,
    path: &std::path::Path,
) -> Result<(), String> {
    use homnet_train::viz::{corner_distribution, Canvas};
    let gap = 12;
    let mut c = Canvas::side_by_side(&[a, b], gap);
    let (w, h) = (a.width as f64, a.height as f64);
    let outline = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
    for (hm, color) in quads {
        let mapped: Vec<[f64; 2]> = outline.iter().filter_map(|p| hm.apply(*p).ok()).collect();
        if let Ok(q) = <[[f64; 2]; 4]>::try_from(mapped) {
            c.quad(&q, (a.width + gap) as f64, *color);
        }
    }
    if let Some((probs, bins)) = probabilities {
        let cell = 4;
        let side = bins * cell;
        let top = c.height + 10;
        c.extend_down(side + 20);
        for k in 0..4 {
            c.heat_map(&corner_distribution(probs, bins, k), bins, 10 + k * (side + 16), top, cell);
        }
    }
    c.save_png(path).map_err(|e| e.to_string())
}

#[allow(clippy::too_many_arguments)]
fn estimate(
    model: &std::path::Path,
    stages: &[PathBuf],
    a: &std::path::Path,
    b: &std::path::Path,
    json: bool,
    viz: Option<&std::path::Path>,
    gt: Option<&std::path::Path>,
    fit: &str,
    refine: usize,
    allow_different_sizes: bool,
) -> Result<(), String> {
    use homnet_train::estimate as est;
    let fit = parse_fit(fit)?;
    let ia = data::load_image(a).map_err(|e| e.to_string())?;
    let ib = data::load_image(b).map_err(|e| e.to_string())?;
    if (ia.width, ia.height) != (ib.width, ib.height) && !allow_different_sizes {
        return Err(format!(
            "{} is {}x{} but {} is {}x{}: give two images of the same size, or --allow-different-sizes",
            a.display(),
            ia.width,
            ia.height,
            b.display(),
            ib.width,
            ib.height
        ));
    }
    let truth = gt.map(est::read_homography).transpose().map_err(|e| e.to_string())?;
    let paths: Vec<PathBuf> = std::iter::once(model.to_path_buf()).chain(stages.iter().cloned()).collect();
    let mut c = homnet_train::cascade::Cascade::load(&paths).map_err(|e| e.to_string())?;
    let passes = c.passes(refine);
    let e = est::estimate_stages(&mut c.stages, &passes, &ia, &ib, fit).map_err(|e| e.to_string())?;
    let gt_error = truth
        .as_ref()
        .map(|t| est::corner_error(&e.a_to_b, t, ia.width, ia.height))
        .transpose()
        .map_err(|e| e.to_string())?;
    if json {
        let mut v = serde_json::json!({"h": e.a_to_b.0, "offsets": e.offsets});
        if let Some(c) = e.confidence {
            v["confidence"] = serde_json::json!(c);
        }
        if let Some(g) = gt_error {
            v["gt_corner_error"] = serde_json::json!(g);
        }
        println!("{v}");
    } else {
        println!("H (A -> B, row-major, h33 = 1):");
        for r in 0..3 {
            println!(
                "  {:>14.6e} {:>14.6e} {:>14.6e}",
                e.a_to_b.0[3 * r],
                e.a_to_b.0[3 * r + 1],
                e.a_to_b.0[3 * r + 2]
            );
        }
        let names = ["top-left", "top-right", "bottom-right", "bottom-left"];
        println!("offsets at A's corners (label convention, px):");
        for (k, n) in names.iter().enumerate() {
            let conf = e.confidence.map(|c| format!("  confidence {:.3}", c[k])).unwrap_or_default();
            println!("  {n:<13} du {:>8.2}  dv {:>8.2}{conf}", e.offsets[2 * k], e.offsets[2 * k + 1]);
        }
        if let Some(g) = gt_error {
            println!("corner error against the ground truth: {g:.2} px");
        }
    }
    if let Some(path) = viz {
        let mut quads = vec![(&e.a_to_b, homnet_train::viz::GREEN)];
        if let Some(t) = truth.as_ref() {
            quads.push((t, homnet_train::viz::BLUE));
        }
        let probs = e.probabilities.as_deref().zip(c.stages[0].bins.map(|b| b.count));
        draw_pair(&ia, &ib, &quads, probs, path)?;
        eprintln!("homnet: wrote {}", path.display());
    }
    Ok(())
}

fn eval_pairs(
    model: Option<&std::path::Path>,
    dir: &std::path::Path,
    baselines: &[String],
    json: Option<&std::path::Path>,
) -> Result<(), String> {
    use homnet_train::eval::real_pairs;
    for b in baselines {
        if b != "orb" && b != "identity" {
            return Err(format!("unknown baseline '{b}' (orb)"));
        }
    }
    let pairs = real_pairs::find_pairs(dir).map_err(|e| e.to_string())?;
    let mut m = model.map(homnet_train::eval::load_model).transpose().map_err(|e| e.to_string())?;
    let scores =
        real_pairs::evaluate(&pairs, m.as_mut(), baselines.iter().any(|b| b == "orb")).map_err(|e| e.to_string())?;
    print!("{:<24}", "pair");
    for s in &scores {
        print!(" {:>14}", s.name);
    }
    println!();
    for (i, p) in pairs.iter().enumerate() {
        print!("{:<24}", format!("{} 1-{}", p.scene, p.n));
        for s in &scores {
            print!(" {:>14.2}", s.pairs[i].error);
        }
        println!();
    }
    print!("{:<24}", "mean corner error (px)");
    for s in &scores {
        print!(" {:>14.2}", s.mean);
    }
    println!();
    for (k, t) in real_pairs::THRESHOLDS.iter().enumerate() {
        print!("{:<24}", format!("correct at {t} px"));
        for s in &scores {
            print!(" {:>13.1}%", 100.0 * s.correct[k]);
        }
        println!();
    }
    if let Some(path) = json {
        let v = serde_json::json!({
            "dir": dir.display().to_string(),
            "pairs": pairs.len(),
            "methods": scores.iter().map(|s| serde_json::json!({
                "name": s.name, "mean_corner_error": s.mean,
                "correct_1px": s.correct[0], "correct_3px": s.correct[1], "correct_5px": s.correct[2],
                "per_pair": s.pairs.iter().map(|p| serde_json::json!({"scene": p.scene, "n": p.n, "corner_error": p.error})).collect::<Vec<_>>(),
            })).collect::<Vec<_>>(),
        });
        let text = serde_json::to_string_pretty(&v).expect("JSON");
        homnet_train::atomic::write_atomically(path, |w, p| {
            use std::io::Write;
            w.write_all(text.as_bytes()).map_err(|e| homnet_train::error::Error::io(p, e))
        })
        .map_err(|e| e.to_string())?;
    }
    Ok(())
}

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Train(a) => train(*a),
        Command::Eval { model, test, baselines, json, plot, cascade, refine, threads } => {
            let cascades: Vec<Vec<PathBuf>> =
                cascade.iter().map(|c| c.split(',').filter(|s| !s.is_empty()).map(PathBuf::from).collect()).collect();
            thread_pool(threads)?
                .install(|| eval(&model, &cascades, &test, &baselines, json.as_deref(), plot.as_deref(), refine))
        }
        Command::Table { eval } => {
            let text = homnet_train::eval::results_table(&eval).map_err(|e| e.to_string())?;
            print!("{text}");
            Ok(())
        }
        Command::Plot { run, out } => {
            let out = out.unwrap_or_else(|| run.join("training.png"));
            homnet_train::plot::plot_training_curve(&run.join("metrics.jsonl"), &out, "HomographyNet training")
                .map_err(|e| e.to_string())?;
            eprintln!("homnet: wrote {}", out.display());
            Ok(())
        }
        Command::Estimate { model, stage, a, b, json, viz, gt, fit, refine, allow_different_sizes } => {
            estimate(&model, &stage, &a, &b, json, viz.as_deref(), gt.as_deref(), &fit, refine, allow_different_sizes)
        }
        Command::EvalPairs { model, dir, baselines, json, threads } => {
            thread_pool(threads)?.install(|| eval_pairs(model.as_deref(), &dir, &baselines, json.as_deref()))
        }
        Command::Demo { images, model, stage, out, pairs, seed, threads } => {
            let find = |given: Option<PathBuf>, rel: &str| match given {
                Some(p) => Ok(p),
                None => homnet_train::bundled::find(rel).map_err(|e| e.to_string()),
            };
            // The bundled cascade's stage 2 goes with the bundled model only.
            let stages = match (&model, stage.is_empty()) {
                (None, true) => homnet_train::bundled::find(homnet_train::bundled::STAGE2).into_iter().collect(),
                _ => stage,
            };
            let opts = homnet_train::demo::DemoOptions {
                images: find(images, homnet_train::bundled::IMAGES)?,
                model: find(model, homnet_train::bundled::MODEL)?,
                stages,
                out,
                pairs,
                seed,
                pictures: 4,
            };
            let start = std::time::Instant::now();
            let scores = thread_pool(threads)?
                .install(|| homnet_train::demo::run(&opts, &|m| eprintln!("homnet demo: {m}")))
                .map_err(|e| e.to_string())?;
            println!("{:<40} {:>10} {:>10} {:>10} {:>12}", "method", "MACE (px)", "median", "p90", "ms/pair");
            for s in &scores {
                println!("{:<40} {:>10.2} {:>10.2} {:>10.2} {:>12.2}", s.name, s.mace, s.median, s.p90, s.ms_per_pair);
            }
            eprintln!(
                "homnet demo: wrote {}/report.md, mace.png and pictures in {:.1} s",
                opts.out.display(),
                start.elapsed().as_secs_f64()
            );
            Ok(())
        }
        Command::Quantize { model, calib_images, calib_pairs, seed, stage_of, out } => {
            let r = homnet_train::quantize::quantize_file(&model, &calib_images, calib_pairs, seed, &stage_of, &out)
                .map_err(|e| e.to_string())?;
            eprintln!(
                "homnet: calibrated on {} pairs; activation maxima per layer {:?}",
                r.calibration_pairs,
                r.maxima.iter().map(|m| (m * 1000.0).round() / 1000.0).collect::<Vec<_>>()
            );
            eprintln!("homnet: wrote {} ({} bytes)", out.display(), r.bytes);
            Ok(())
        }
        Command::RandomModel { preset, seed, out } => {
            let cfg = homnet_core::model::NetConfig::by_name(&preset).map_err(|e| e.to_string())?;
            // The metadata says `trained: no`, so the file is never mistaken for a trained model.
            let bytes = homnet_train::bench::random_weights(&cfg, seed).map_err(|e| e.to_string())?;
            homnet_train::atomic::write_atomically(&out, |w, path| {
                use std::io::Write;
                w.write_all(&bytes).map_err(|e| homnet_train::error::Error::io(path, e))
            })
            .map_err(|e| e.to_string())?;
            eprintln!("homnet: wrote an untrained {preset} model to {} (head: regression, rho 32)", out.display());
            Ok(())
        }
        Command::ExportPairs { images, pairs, seed, out } => {
            if pairs == 0 || pairs > 1000 {
                return Err(format!("--pairs must be in 1..=1000, got {pairs}"));
            }
            let (imgs, _) = load_images(&images, &Preset::PAPER_TRAIN)?;
            let gen =
                PairGenerator::new(imgs, Preset::PAPER_TRAIN, seed, Augment::default()).map_err(|e| e.to_string())?;
            let mut bytes = (pairs as u32).to_le_bytes().to_vec();
            for p in gen.batch(0, pairs).map_err(|e| e.to_string())? {
                bytes.extend(p.a.iter().chain(&p.b).map(|&v| homnet_train::data::image_io::to_u8(v)));
            }
            homnet_train::atomic::write_atomically(&out, |w, path| {
                use std::io::Write;
                w.write_all(&bytes).map_err(|e| homnet_train::error::Error::io(path, e))
            })
            .map_err(|e| e.to_string())?;
            eprintln!("homnet: wrote {pairs} pairs to {}", out.display());
            Ok(())
        }
        Command::Generate { images, preset, pairs, seed, out, augment } => {
            generate(&images, &preset, pairs, seed, &out, augment.build())
        }
        Command::Bench { what } => {
            let threads = match &what {
                BenchWhat::Engine { threads, .. }
                | BenchWhat::Infer { threads, .. }
                | BenchWhat::Gemm { threads, .. }
                | BenchWhat::Peak { threads }
                | BenchWhat::Data { threads, .. } => *threads,
            };
            homnet_train::bench::machine(thread_pool(threads)?.current_num_threads());
            bench(what)
        }
    }
}

fn bench(what: BenchWhat) -> Result<(), String> {
    match what {
        BenchWhat::Engine { threads, batch, reps, preset } => {
            if batch == 0 || reps == 0 {
                return Err("--batch and --reps must be at least 1".into());
            }
            let cfg = homnet_core::model::NetConfig::by_name(&preset).map_err(|e| e.to_string())?;
            thread_pool(threads)?.install(|| homnet_train::bench::engine(cfg, batch, reps)).map_err(|e| e.to_string())
        }
        BenchWhat::Infer { model, presets, reps, threads } => {
            let cfgs = presets
                .iter()
                .map(|p| homnet_core::model::NetConfig::by_name(p))
                .collect::<homnet_core::Result<Vec<_>>>()
                .map_err(|e| e.to_string())?;
            thread_pool(threads)?
                .install(|| homnet_train::bench::infer_bench(&cfgs, model.as_deref(), reps.max(1)))
                .map_err(|e| e.to_string())
        }
        BenchWhat::Gemm { threads, reps } => {
            thread_pool(threads)?.install(|| homnet_train::bench::gemm_bench(reps.max(1)));
            Ok(())
        }
        BenchWhat::Peak { threads } => {
            let p = thread_pool(threads)?;
            homnet_train::bench::peak(p.current_num_threads());
            Ok(())
        }
        BenchWhat::Data { threads, images, pairs, reps, augment } => {
            let images = if images.is_empty() {
                vec![homnet_train::bundled::find(homnet_train::bundled::IMAGES).map_err(|e| e.to_string())?]
            } else {
                images
            };
            let (imgs, _) = load_images(&images, &Preset::PAPER_TRAIN)?;
            let gen = PairGenerator::new(imgs, Preset::PAPER_TRAIN, 0, augment.build()).map_err(|e| e.to_string())?;
            thread_pool(threads)?
                .install(|| homnet_train::bench::data(&gen, pairs.max(1), reps.max(1)))
                .map_err(|e| e.to_string())
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("homnet: error: {e}");
            ExitCode::FAILURE
        }
    }
}
