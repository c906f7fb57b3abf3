//! `homnet bench ...`: each prints JSON lines, the first describing the machine.

use super::{load_images, thread_pool, BenchWhat, EngineBench};
use crate::data::{PairGenerator, Preset};
use crate::error::{Error, Result};

/// `homnet bench ...`: first the machine line, then the benchmark's own lines.
pub fn bench(what: BenchWhat) -> Result<()> {
    let threads = match &what {
        BenchWhat::Engine { threads, .. }
        | BenchWhat::Infer(EngineBench { threads, .. })
        | BenchWhat::Int8Convs(EngineBench { threads, .. })
        | BenchWhat::Gemm { threads, .. }
        | BenchWhat::Peak { threads }
        | BenchWhat::Pairs { threads, .. }
        | BenchWhat::Data { threads, .. } => *threads,
    };
    crate::bench::machine(thread_pool(threads)?.current_num_threads());
    match what {
        BenchWhat::Engine { threads, batch, reps, preset, convs } => {
            if batch == 0 || reps == 0 {
                return Err(Error::Usage("--batch and --reps must be at least 1".into()));
            }
            let mut cfg = homnet_core::model::NetConfig::by_name(&preset)?;
            if !convs.is_empty() {
                if convs.len() != cfg.convs.len() {
                    return Err(Error::Usage(format!(
                        "--convs names {} layers; preset '{preset}' has {}",
                        convs.len(),
                        cfg.convs.len()
                    )));
                }
                cfg.convs = homnet_core::model::config::Widths::of(&convs);
                cfg.validate()?;
            }
            Ok(thread_pool(threads)?.install(|| crate::bench::engine(cfg, batch, reps))?)
        }
        BenchWhat::Infer(EngineBench { model, presets, reps, threads }) => {
            let cfgs = presets_by_name(&presets)?;
            thread_pool(threads)?.install(|| crate::bench::infer_bench(&cfgs, model.as_deref(), reps.max(1)))
        }
        BenchWhat::Int8Convs(EngineBench { model, presets, reps, threads }) => {
            let cfgs = presets_by_name(&presets)?;
            thread_pool(threads)?.install(|| crate::bench::int8_convs_bench(&cfgs, model.as_deref(), reps.max(1)))
        }
        BenchWhat::Gemm { threads, reps } => {
            thread_pool(threads)?.install(|| crate::bench::gemm_bench(reps.max(1)));
            Ok(())
        }
        BenchWhat::Peak { threads } => {
            let p = thread_pool(threads)?;
            crate::bench::peak(p.current_num_threads());
            Ok(())
        }
        BenchWhat::Pairs { threads, dir, rounds, batch, cascade, board, methods } => {
            let pool = thread_pool(threads)?;
            let find_all = |rels: &[&str]| rels.iter().map(|r| crate::bundled::find(r)).collect::<Result<Vec<_>>>();
            let wants = |m: &str| methods.is_empty() || methods.iter().any(|x| x.starts_with(m));
            let cascade = if cascade.is_empty() && wants("cascade") { find_all(&BUNDLED_INT8)? } else { cascade };
            let board = if board.is_empty() && wants("board") { find_all(&crate::bundled::BOARD)? } else { board };
            let cfg = crate::bench::PairsBench {
                pairs: crate::eval::real_pairs::find_pairs(&dir)?,
                rounds,
                batch,
                cascade,
                board,
                methods,
                threads: pool.current_num_threads(),
            };
            pool.install(|| crate::bench::pairs_bench(&cfg))
        }
        BenchWhat::Data { threads, images, pairs, reps, augment } => {
            let images = if images.is_empty() { vec![crate::bundled::find(crate::bundled::IMAGES)?] } else { images };
            let (imgs, _) = load_images(&images, &Preset::PAPER_TRAIN)?;
            let gen = PairGenerator::new(imgs, Preset::PAPER_TRAIN, 0, augment.build())?;
            thread_pool(threads)?.install(|| crate::bench::data(&gen, pairs.max(1), reps.max(1)))
        }
    }
}

/// The bundled int8 cascade, stage 1 first (relative to a homnet checkout).
const BUNDLED_INT8: [&str; 3] = [
    "models/compact-regression.int8.safetensors",
    "models/compact-regression-stage2.int8.safetensors",
    "models/compact-regression-stage3.int8.safetensors",
];

/// The `--presets` names as configurations (an error names an unknown one).
fn presets_by_name(names: &[String]) -> Result<Vec<homnet_core::model::NetConfig>> {
    Ok(names.iter().map(|p| homnet_core::model::NetConfig::by_name(p)).collect::<homnet_core::Result<Vec<_>>>()?)
}
