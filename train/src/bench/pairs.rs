//! `homnet bench pairs`: the time per pair of what users call, on real pairs of full-size
//! photographs (the Oxford layout `eval-pairs` reads), with each method's corner error on the
//! same pairs so that a fast wrong answer shows as one.
//!
//! Every image is decoded once before the clock starts (decoding is timed apart and printed);
//! a method's time on a pair is the whole call a user makes on two decoded images, the resize
//! to the network's input and the map back to the images' pixels included. Methods:
//!
//! - `cascade-int8`: the bundled three-stage int8 cascade, one pair per call (batch 1);
//! - `cascade-int8-batched`: the same cascade on `--batch` pairs per call (every pair resized,
//!   the stages run on the whole batch, each estimate mapped back); per pair = the call / batch;
//! - `default`: the default real-pair estimator (`homnet align`'s: features, the refinement
//!   network, the photometric choice);
//! - `board-cascade-int8`: the board's int8 cascade on the desktop, batch 1;
//! - `orb`: homnet's ORB + RANSAC (the paper's baseline).
//!
//! Each round runs every method over every pair (the methods' order rotates by round, so drift
//! of the machine is shared out), one `"bench":"pairs"` line per method and round; after the
//! last round one `"bench":"pairs_summary"` line per method gives the median over rounds.
//! `docs/bench/opencv_pairs.py` prints the same lines for OpenCV's SIFT and ORB + RANSAC on the
//! same pairs, and `docs/bench/vs_opencv.sh` interleaves the two.

use super::{emit, median, round};
use crate::data::{load_image, GrayImage};
use crate::error::{Error, Result};
use crate::eval::real_pairs::{PairMethod, PaperOrb, RealPair};
use crate::predict::cascade::{predict_homographies, Cascade};
use crate::predict::estimate::{estimate_stages, to_network_input, Fit};
use crate::truth::corner_error;
use homnet_core::geometry::Homography;
use rayon::prelude::*;
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

/// What `homnet bench pairs` runs.
pub struct PairsBench {
    /// The pairs (full-size images, ground truth).
    pub pairs: Vec<RealPair>,
    /// Rounds over every method.
    pub rounds: usize,
    /// Pairs per call of the batched cascade.
    pub batch: usize,
    /// The bundled cascade's stage files.
    pub cascade: Vec<PathBuf>,
    /// The board cascade's stage files (none: that method is left out).
    pub board: Vec<PathBuf>,
    /// The methods to run, by name (empty: all).
    pub methods: Vec<String>,
    /// Threads in the pool the methods run on.
    pub threads: usize,
}

/// The method names `homnet bench pairs` knows, in their order in round 1.
pub const METHODS: [&str; 5] = ["cascade-int8", "cascade-int8-batched", "default", "board-cascade-int8", "orb"];

const IDENTITY: Homography = Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);

enum Runner {
    One(Cascade),
    Batched(Cascade, usize),
    Default(Box<crate::align::Aligner>),
    Orb,
}

impl Runner {
    /// The A -> B estimates of `pairs` (None where the method gave none), and the seconds each
    /// pair took (a batched call's time is shared equally by its pairs).
    fn run(&self, images: &[(GrayImage, GrayImage)]) -> Result<(Vec<Option<Homography>>, Vec<f64>)> {
        let mut hs = Vec::with_capacity(images.len());
        let mut secs = Vec::with_capacity(images.len());
        match self {
            Runner::Batched(c, batch) => {
                for chunk in images.chunks(*batch) {
                    let t = Instant::now();
                    let got = batched_estimates(c, chunk)?;
                    let each = t.elapsed().as_secs_f64() / chunk.len() as f64;
                    secs.extend(std::iter::repeat_n(each, chunk.len()));
                    hs.extend(got.into_iter().map(Some));
                }
            }
            _ => {
                for (a, b) in images {
                    let t = Instant::now();
                    let h = self.one(a, b);
                    secs.push(t.elapsed().as_secs_f64());
                    hs.push(h);
                }
            }
        }
        Ok((hs, secs))
    }

    fn one(&self, a: &GrayImage, b: &GrayImage) -> Option<Homography> {
        match self {
            Runner::One(c) => {
                let passes: Vec<usize> = (0..c.stages.len()).collect();
                estimate_stages(&c.stages, &passes, a, b, Fit::Resize).ok().map(|e| e.a_to_b)
            }
            Runner::Default(al) => al.estimate(a, b).ok().map(|e| e.a_to_b),
            Runner::Orb => PaperOrb.estimate(a, b).ok().and_then(|v| v.into_iter().next()).and_then(|(h, _)| h),
            Runner::Batched(..) => None,
        }
    }
}

/// The cascade on a batch of pairs: each image resized to the network's input, the stages run
/// on the whole batch at once, each estimate mapped back to its images' pixels.
fn batched_estimates(c: &Cascade, chunk: &[(GrayImage, GrayImage)]) -> Result<Vec<Homography>> {
    let side = c.input();
    let mut a = Vec::with_capacity(chunk.len() * side * side);
    let mut b = Vec::with_capacity(chunk.len() * side * side);
    let inputs: Vec<_> = chunk
        .par_iter()
        .flat_map_iter(|(ia, ib)| [to_network_input(ia, side, Fit::Resize), to_network_input(ib, side, Fit::Resize)])
        .collect::<Result<_>>()?;
    let mut frames = Vec::with_capacity(chunk.len());
    for pair in inputs.chunks(2) {
        let ((na, ma), (nb, mb)) = (&pair[0], &pair[1]);
        a.extend_from_slice(&na.data);
        b.extend_from_slice(&nb.data);
        frames.push((*ma, *mb));
    }
    let passes: Vec<usize> = (0..c.stages.len()).collect();
    let hs = predict_homographies(&c.stages, &a, &b, chunk.len(), &passes)?;
    hs.iter()
        .zip(&frames)
        .map(|(h, (ma, mb))| Ok(mb.inverse()?.then_after(&h.then_after(ma)).normalized_h33()?))
        .collect()
}

/// Runs the benchmark: decodes every image, loads the methods (untimed, then one untimed pass of
/// each over the first pair), then the rounds.
pub fn pairs_bench(cfg: &PairsBench) -> Result<()> {
    if cfg.rounds == 0 || cfg.batch == 0 {
        return Err(Error::Usage("--rounds and --batch must be at least 1".into()));
    }
    for m in &cfg.methods {
        if !METHODS.contains(&m.as_str()) {
            return Err(Error::Usage(format!("unknown method {m:?}; the methods are {}", METHODS.join(", "))));
        }
    }
    let wanted = |m: &str| cfg.methods.is_empty() || cfg.methods.iter().any(|x| x == m);
    let t = Instant::now();
    let images: Vec<(GrayImage, GrayImage)> =
        cfg.pairs.iter().map(|p| Ok((load_image(&p.a)?, load_image(&p.b)?))).collect::<Result<_>>()?;
    let decode_ms = 1e3 * t.elapsed().as_secs_f64() / images.len().max(1) as f64;
    let pixels: usize = images.iter().map(|(a, b)| a.width * a.height + b.width * b.height).sum();
    let t = Instant::now();
    for (a, b) in &images {
        to_network_input(a, 128, Fit::Resize)?;
        to_network_input(b, 128, Fit::Resize)?;
    }
    let resize_ms = 1e3 * t.elapsed().as_secs_f64() / images.len().max(1) as f64;
    emit(json!({
        "bench": "pairs_input",
        "pairs": images.len(),
        "mean_megapixels_per_image": round(pixels as f64 / (2 * images.len().max(1)) as f64 / 1e6),
        "decode_ms_per_pair": round(decode_ms),
        "resize_to_128_ms_per_pair": round(resize_ms),
        "threads": cfg.threads,
    }));
    let mut runners: Vec<(&str, Runner)> = Vec::new();
    for name in METHODS {
        if !wanted(name) {
            continue;
        }
        let r = match name {
            "cascade-int8" => Runner::One(Cascade::load(&cfg.cascade)?),
            "cascade-int8-batched" => Runner::Batched(Cascade::load(&cfg.cascade)?, cfg.batch),
            "default" => Runner::Default(Box::new(crate::align::Aligner::bundled()?)),
            "board-cascade-int8" if cfg.board.is_empty() => continue,
            "board-cascade-int8" => Runner::One(Cascade::load(&cfg.board)?),
            _ => Runner::Orb,
        };
        r.run(&images[..1])?;
        runners.push((name, r));
    }
    let mut per_round: Vec<Vec<f64>> = vec![Vec::new(); runners.len()];
    let mut errors: Vec<f64> = vec![0.0; runners.len()];
    for r in 0..cfg.rounds {
        for k in 0..runners.len() {
            let j = (k + r) % runners.len();
            let (name, runner) = &runners[j];
            let (hs, secs) = runner.run(&images)?;
            let mut mace = 0.0;
            let mut failed = 0usize;
            for ((h, p), (a, _)) in hs.iter().zip(&cfg.pairs).zip(&images) {
                let identity = corner_error(&IDENTITY, &p.truth, a.width, a.height).unwrap_or(f64::INFINITY);
                let e = h.and_then(|h| corner_error(&h, &p.truth, a.width, a.height).ok()).filter(|e| e.is_finite());
                failed += usize::from(e.is_none());
                mace += e.unwrap_or(identity);
            }
            mace /= hs.len().max(1) as f64;
            errors[j] = mace;
            let ms: Vec<f64> = secs.iter().map(|s| 1e3 * s).collect();
            let mean = ms.iter().sum::<f64>() / ms.len().max(1) as f64;
            per_round[j].push(mean);
            emit(json!({
                "bench": "pairs",
                "method": name,
                "round": r + 1,
                "pairs": hs.len(),
                "threads": cfg.threads,
                "batch": if matches!(runner, Runner::Batched(..)) { cfg.batch } else { 1 },
                "ms_per_pair": round(mean),
                "ms_median_pair": round(median(ms)),
                "corner_error_px": round(mace),
                "no_estimate": failed,
            }));
        }
    }
    for (j, (name, _)) in runners.iter().enumerate() {
        let v = &per_round[j];
        emit(json!({
            "bench": "pairs_summary",
            "method": name,
            "rounds": v.len(),
            "threads": cfg.threads,
            "ms_per_pair_median": round(median(v.clone())),
            "ms_per_pair_min": round(v.iter().cloned().fold(f64::INFINITY, f64::min)),
            "ms_per_pair_max": round(v.iter().cloned().fold(0.0, f64::max)),
            "corner_error_px": round(errors[j]),
        }));
    }
    Ok(())
}
