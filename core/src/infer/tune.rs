//! Kernel choice by measurement (std builds): which fast int8 conv kernel runs each layer is
//! decided by timing every kernel this CPU can run on it, not by a cost model tuned on another
//! machine. Every candidate gives the portable kernels' bits (tests/tests/infer.rs holds each to
//! the reference), so the choice changes speed only; a variant whose outputs differ from the
//! dot kernel's in the measurement itself is dropped and named.
//!
//! How: one model copy per kernel, with that kernel on every layer it suits (the dot kernel on
//! the others); [`ROUNDS`] interleaved rounds of one traced forward pass per copy, on a
//! deterministic input, over the calling thread's rayon pool and a plan for as many workers;
//! a layer's time is the span between the trace's calls before and after it (the callback only
//! reads the clock); each layer keeps the kernel of least minimum time. The result is kept
//! for the process, per layer shape and thread count, so a cascade's stages, or a model
//! loaded again, are measured once.
//!
//! `HOMNET_KERNEL_CHOICE=static` (or [`KernelChoice::Static`]) keeps the cost model's choice
//! ([`super::int8::choose_kernel`]), the same on every run of one kind of CPU: for timings that
//! must be reproducible.

use super::int8::{choose_kernel, forward_traced, ConvKernel, CpuKernels, FastConv, Int8Model, Kernels};
use super::plan::{conv_geometry, Plan, Precision};
use super::trace::Point;
use crate::error::Result;
use crate::kernels::nhwc::ConvGeom;
use std::prelude::v1::*;
use std::sync::Mutex;
use std::time::Instant;

/// Timed rounds per kernel (the minimum is kept: the least disturbed run).
pub const ROUNDS: usize = 3;

/// How each conv layer's fast int8 kernel is chosen at load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KernelChoice {
    /// The cost model ([`choose_kernel`]): reproducible, the same on every run of one kind of
    /// CPU.
    Static,
    /// Timed on this CPU, once per process, layer shape and thread count (the default).
    Measured,
}

impl KernelChoice {
    /// `Static` where the environment says `HOMNET_KERNEL_CHOICE=static`, else `Measured`.
    pub fn from_env() -> KernelChoice {
        match std::env::var("HOMNET_KERNEL_CHOICE") {
            Ok(v) if v.eq_ignore_ascii_case("static") => KernelChoice::Static,
            _ => KernelChoice::Measured,
        }
    }

    /// `static` or `measured`.
    pub fn name(self) -> &'static str {
        match self {
            KernelChoice::Static => "static",
            KernelChoice::Measured => "measured",
        }
    }
}

/// What the choice found for one conv layer.
#[derive(Debug, Clone, PartialEq)]
pub struct LayerChoice {
    /// The kernel the layer runs.
    pub kernel: ConvKernel,
    /// How it was chosen: `static` (the cost model), `measured` (timed now), `remembered`
    /// (timed earlier in this process for the same shape and thread count) or `only` (one
    /// kernel suits the layer on this CPU).
    pub how: &'static str,
    /// The cost model's kernel, for comparison.
    pub static_kernel: ConvKernel,
    /// Each timed kernel's least time for the layer, in microseconds (empty unless timed).
    pub micros: Vec<(ConvKernel, f64)>,
    /// Kernels dropped because their outputs differed from the dot kernel's (none expected).
    pub dropped: Vec<ConvKernel>,
}

/// A shape the process has timed: the layer's geometry, whether its multipliers allow the
/// pool-first path, and the thread count.
type Key = (ConvGeom, bool, usize);

static REMEMBERED: Mutex<Vec<(Key, LayerChoice)>> = Mutex::new(Vec::new());

/// Chooses every conv layer's fast kernel for `m` by `how`, re-laying the weights the chosen
/// kernels need, and returns what was found per layer.
pub fn choose(m: &mut Int8Model<'_>, how: KernelChoice) -> Result<Vec<LayerChoice>> {
    let geo = conv_geometry(&m.config);
    let cpu = CpuKernels::detect();
    let statics: Vec<ConvKernel> = geo.iter().map(|g| choose_kernel(g, cpu)).collect();
    let candidates: Vec<Vec<ConvKernel>> =
        geo.iter().map(|g| ConvKernel::ALL.into_iter().filter(|k| k.usable(g)).collect()).collect();
    let fixed = |kernel: ConvKernel, how: &'static str, i: usize| LayerChoice {
        kernel,
        how,
        static_kernel: statics[i],
        micros: Vec::new(),
        dropped: Vec::new(),
    };
    let mut found: Vec<Option<LayerChoice>> = vec![None; geo.len()];
    let threads = crate::kernels::par::threads();
    let pool_first = m.convs.iter().map(|l| l.multiplier.map(|w| (0..l.rows).all(|c| w.i32_at(c) >= 0)));
    let keys: Vec<Key> = geo.iter().zip(pool_first).map(|(g, p)| (*g, p.unwrap_or(false), threads)).collect();
    for (i, slot) in found.iter_mut().enumerate() {
        if how == KernelChoice::Static {
            *slot = Some(fixed(statics[i], "static", i));
        } else if candidates[i].len() < 2 {
            *slot = Some(fixed(statics[i], "only", i));
        } else if let Some((_, c)) = remembered().iter().find(|(k, _)| *k == keys[i]) {
            *slot = Some(LayerChoice { how: "remembered", ..c.clone() });
        }
    }
    if found.iter().any(Option::is_none) {
        let timed = time_layers(m, &geo, &candidates, &found)?;
        for (i, t) in timed.into_iter().enumerate() {
            if found[i].is_none() {
                let (micros, dropped) = t;
                let kernel = micros
                    .iter()
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|&(k, _)| k)
                    .unwrap_or(statics[i]);
                let c = LayerChoice { kernel, how: "measured", static_kernel: statics[i], micros, dropped };
                remembered().push((keys[i], c.clone()));
                found[i] = Some(c);
            }
        }
    }
    let found: Vec<LayerChoice> = found.into_iter().map(|c| c.expect("every layer chosen")).collect();
    m.fast_convs = geo
        .iter()
        .zip(m.convs.iter())
        .zip(&found)
        .map(|((g, l), c)| FastConv::with(c.kernel, l.weights, g).unwrap_or(FastConv::Dots))
        .collect();
    Ok(found)
}

fn remembered() -> std::sync::MutexGuard<'static, Vec<(Key, LayerChoice)>> {
    // A panic while the lock was held cannot leave the list half-written (push is the only
    // change), so a poisoned lock is still usable.
    REMEMBERED.lock().unwrap_or_else(|e| e.into_inner())
}

/// Per layer still to choose (None in `found`): each candidate's least time in microseconds,
/// and the candidates dropped for differing bits.
#[allow(clippy::type_complexity)]
fn time_layers(
    m: &Int8Model<'_>,
    geo: &[ConvGeom],
    candidates: &[Vec<ConvKernel>],
    found: &[Option<LayerChoice>],
) -> Result<Vec<(Vec<(ConvKernel, f64)>, Vec<ConvKernel>)>> {
    let layers = geo.len();
    // One copy per kernel that some undecided layer can run, that kernel wherever it suits.
    let mut variants: Vec<(ConvKernel, Int8Model<'_>)> = Vec::new();
    for kind in ConvKernel::ALL {
        if !(0..layers).any(|i| found[i].is_none() && candidates[i].contains(&kind)) {
            continue;
        }
        let mut v = m.clone();
        v.fast_convs = geo
            .iter()
            .zip(m.convs.iter())
            .map(|(g, l)| FastConv::with(kind, l.weights, g).unwrap_or(FastConv::Dots))
            .collect();
        variants.push((kind, v));
    }
    let cfg = &m.config;
    let plan = Plan::for_workers(cfg, Precision::Int8, crate::kernels::par::threads())?;
    let mut arena = vec![0u8; plan.arena_bytes];
    let p = cfg.input;
    // A deterministic input with the spread of a normalised image pair.
    let input: Vec<f32> = (0..2 * p * p).map(|j| ((j * 7919 % 251) as f32 / 125.0) - 1.0).collect();
    let mut out = vec![0.0f32; cfg.outputs];
    let mut want: Option<Vec<u32>> = None;
    let mut best = vec![vec![f64::INFINITY; layers]; variants.len()];
    let mut differs = vec![false; variants.len()];
    let mut stamps: Vec<Instant> = Vec::with_capacity(layers + 4);
    // One untimed pass each first (pages, caches), then the timed rounds, interleaved.
    for round in 0..=ROUNDS {
        for (v, (_, model)) in variants.iter().enumerate() {
            stamps.clear();
            forward_traced(model, &plan, &input, &mut arena, &mut out, Kernels::Fast, &mut |t| {
                if matches!(t.point, Point::Input | Point::Conv(_)) {
                    stamps.push(Instant::now());
                }
            })?;
            if round == 0 {
                let bits: Vec<u32> = out.iter().map(|o| o.to_bits()).collect();
                match &want {
                    None => want = Some(bits),
                    Some(w) => differs[v] = *w != bits,
                }
                continue;
            }
            for (i, b) in best[v].iter_mut().enumerate() {
                if let (Some(a), Some(z)) = (stamps.get(i), stamps.get(i + 1)) {
                    *b = b.min(z.duration_since(*a).as_secs_f64() * 1e6);
                }
            }
        }
    }
    Ok((0..layers)
        .map(|i| {
            let mut micros = Vec::new();
            let mut dropped = Vec::new();
            for (v, (kind, _)) in variants.iter().enumerate() {
                if !candidates[i].contains(kind) {
                    continue;
                }
                if differs[v] {
                    dropped.push(*kind);
                } else {
                    micros.push((*kind, best[v][i]));
                }
            }
            (micros, dropped)
        })
        .collect())
}
