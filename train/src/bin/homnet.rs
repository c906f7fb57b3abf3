//! `homnet`: the command-line program.

use clap::{Args, Parser, Subcommand};
use homnet_train::data::{self, augment::Augment, dataset, PairGenerator, Preset};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

/// The bundled CC0 photographs (see data/ATTRIBUTION.md).
const BUNDLED_IMAGES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/cc0");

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

#[derive(Subcommand)]
enum Command {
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

fn pool(threads: Option<usize>) -> Result<rayon::ThreadPool, String> {
    let n = threads.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1));
    if n == 0 {
        return Err("--threads must be at least 1".into());
    }
    rayon::ThreadPoolBuilder::new().num_threads(n).build().map_err(|e| format!("cannot start {n} threads: {e}"))
}

fn run(cli: Cli) -> Result<(), String> {
    match cli.command {
        Command::Generate { images, preset, pairs, seed, out, augment } => {
            generate(&images, &preset, pairs, seed, &out, augment.build())
        }
        Command::Bench { what } => match what {
            BenchWhat::Engine { threads, batch, reps, preset } => {
                if batch == 0 || reps == 0 {
                    return Err("--batch and --reps must be at least 1".into());
                }
                let cfg = homnet_core::model::NetConfig::by_name(&preset).map_err(|e| e.to_string())?;
                pool(threads)?.install(|| homnet_train::bench::engine(cfg, batch, reps)).map_err(|e| e.to_string())
            }
            BenchWhat::Gemm { threads, reps } => {
                pool(threads)?.install(|| homnet_train::bench::gemm_bench(reps.max(1)));
                Ok(())
            }
            BenchWhat::Peak { threads } => {
                let p = pool(threads)?;
                homnet_train::bench::peak(p.current_num_threads());
                Ok(())
            }
            BenchWhat::Data { threads, images, pairs, reps, augment } => {
                let images = if images.is_empty() { vec![PathBuf::from(BUNDLED_IMAGES)] } else { images };
                let (imgs, _) = load_images(&images, &Preset::PAPER_TRAIN)?;
                let gen =
                    PairGenerator::new(imgs, Preset::PAPER_TRAIN, 0, augment.build()).map_err(|e| e.to_string())?;
                pool(threads)?
                    .install(|| homnet_train::bench::data(&gen, pairs.max(1), reps.max(1)))
                    .map_err(|e| e.to_string())
            }
        },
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
