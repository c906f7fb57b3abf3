//! `homnet`: the command-line program.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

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

#[derive(Subcommand)]
enum Command {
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
        Command::Bench { what } => match what {
            BenchWhat::Engine { threads, batch, reps } => {
                if batch == 0 || reps == 0 {
                    return Err("--batch and --reps must be at least 1".into());
                }
                pool(threads)?.install(|| homnet_train::bench::engine(batch, reps)).map_err(|e| e.to_string())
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
