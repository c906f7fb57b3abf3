//! # homnet-firmware-sim
//!
//! The forward path as it runs on a bare-metal board: the int8 model and a few test pairs are
//! embedded in flash, the engine runs in a static arena, and each pair's 8 offsets are printed
//! as text lines that a host can compare bit for bit with its own int8 engine.
//!
//! This library is the board-independent part (no_std + alloc): [`run`] formats the lines; the
//! board crates under `boards/` (their own workspaces, built for `thumbv7em-none-eabihf` and
//! `aarch64-unknown-none`) provide the entry point, the allocator for the model's small tables,
//! the arena and the output (semihosting). `run-qemu.sh` builds a board, runs it under QEMU and
//! compares its lines with `host-reference`, which calls the same [`run`] on the host.
//!
//! Pairs file: `u32` little-endian count, then per pair 2 x P x P bytes (A then B, u8 pixels).

#![no_std]
#![warn(missing_docs)]

extern crate alloc;

use alloc::format;
use alloc::string::String;
use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::int8::{forward_traced, Int8Model, Kernels};
use homnet_core::infer::mobile::MobilePlan;
use homnet_core::infer::mobile_int8::{self, MobileInt8Model};
use homnet_core::infer::trace::Point;
use homnet_core::infer::{Plan, Precision};
use homnet_core::model::config::Arch;
use homnet_core::model::NetConfig;

/// A bump allocator over a static buffer, for the boards' `#[global_allocator]`: the model's
/// small tables are allocated once at start and nothing is freed (the forward pass itself
/// allocates nothing). Returns null when the buffer is exhausted.
#[repr(C, align(64))]
pub struct BumpHeap<const N: usize> {
    heap: core::cell::UnsafeCell<[u8; N]>,
    next: core::sync::atomic::AtomicUsize,
}

// SAFETY: the boards are single-core; `next` is only advanced, never rewound, so two
// allocations never share bytes.
unsafe impl<const N: usize> Sync for BumpHeap<N> {}

impl<const N: usize> BumpHeap<N> {
    /// An empty heap of N bytes.
    pub const fn new() -> BumpHeap<N> {
        BumpHeap { heap: core::cell::UnsafeCell::new([0; N]), next: core::sync::atomic::AtomicUsize::new(0) }
    }
    /// Bytes handed out so far.
    pub fn used(&self) -> usize {
        self.next.load(core::sync::atomic::Ordering::Relaxed)
    }
}

impl<const N: usize> Default for BumpHeap<N> {
    fn default() -> Self {
        Self::new()
    }
}

unsafe impl<const N: usize> core::alloc::GlobalAlloc for BumpHeap<N> {
    unsafe fn alloc(&self, layout: core::alloc::Layout) -> *mut u8 {
        use core::sync::atomic::Ordering;
        let base = self.heap.get() as usize;
        let start = (base + self.next.load(Ordering::Relaxed)).next_multiple_of(layout.align());
        let end = start + layout.size();
        if end > base + N {
            return core::ptr::null_mut();
        }
        self.next.store(end - base, Ordering::Relaxed);
        start as *mut u8
    }
    unsafe fn dealloc(&self, _ptr: *mut u8, _layout: core::alloc::Layout) {}
}

/// The network input for u8 pixels: 2 (p / 255 - 0.5), as the training input.
pub fn pixel_to_input(p: u8) -> f32 {
    homnet_core::model::heads::normalize_input(homnet_core::model::heads::u8_to_unit(p))
}

/// The network an int8 file holds, read from its header in place (no allocation).
fn config_of(model: &[u8]) -> Result<NetConfig, String> {
    homnet_core::infer::load::header_config(model).map_err(|e| format!("model: {e}"))
}

/// Arena bytes the embedded model needs (for sizing the static arena; the build checks it).
pub fn arena_bytes(model: &[u8]) -> Result<usize, String> {
    let cfg = config_of(model)?;
    let plan = if cfg.arch == Arch::Mobile {
        MobilePlan::for_precision(&cfg, Precision::Int8).map(|p| p.arena_bytes)
    } else {
        Plan::new(&cfg, Precision::Int8).map(|p| p.arena_bytes)
    };
    plan.map_err(|e| format!("{e}"))
}

/// The input side of the embedded model.
pub fn model_input_side(model: &[u8]) -> Result<usize, String> {
    config_of(model).map(|c| c.input)
}

/// How [`run`] loads the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Load {
    /// The full reader: the model's small tables on the heap, each conv on the fastest kernel
    /// this target has (re-laid weights where that kernel needs them).
    Full,
    /// In place, allocating nothing (`Int8Model::from_bytes`): every conv on the dot-product
    /// kernel (on Cortex-M7 the one the full reader picks anyway). With it `run` allocates
    /// nothing at all, so a board can link an allocator that refuses every request.
    InPlace,
}

/// A line built without allocating (longer lines are cut).
struct Line {
    buf: [u8; 256],
    len: usize,
}

impl Line {
    fn new() -> Line {
        Line { buf: [0; 256], len: 0 }
    }
    fn as_str(&self) -> &str {
        core::str::from_utf8(&self.buf[..self.len]).unwrap_or("")
    }
}

impl core::fmt::Write for Line {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let n = s.len().min(self.buf.len() - self.len);
        self.buf[self.len..self.len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len += n;
        Ok(())
    }
}

/// A board's clock for [`run`]: its name in the output lines and a function reading it (ticks
/// that only go up; the board handles wrapping).
pub struct Clock<'a> {
    /// `tsc_ticks`, `systick_ticks`, ...: the lines are `<name> <ticks of one inference>` per
    /// pair and, for the first pair, `layer_<name> <layer> <ticks>` per layer.
    pub name: &'a str,
    /// Reads the clock.
    pub read: &'a mut dyn FnMut() -> u64,
}

/// Runs every pair through the int8 engine; `emit` receives one line per pair
/// (`pair <i> <8 offsets as f32 bit patterns, hex> | <the same in decimal>`), then
/// `arena_bytes <n>`. `input` is scratch for one pair's normalised input (2 x P x P floats).
/// With a `clock`, each pair's inference is timed and the first pair's layers too: the clock
/// is read as each layer's output leaves it (`infer::int8::forward_traced`; the readings are
/// kept in a fixed table and printed after the inference, so printing is not counted).
/// Formatting allocates nothing; with [`Load::InPlace`] neither does anything else (errors
/// are the exception: their messages are formatted).
pub fn run(
    model: &[u8],
    pairs: &[u8],
    arena: &mut [u8],
    input: &mut [f32],
    emit: &mut dyn FnMut(&str),
    mut clock: Option<Clock<'_>>,
    load: Load,
) -> Result<(), String> {
    use core::fmt::Write;
    kernel_check(emit)?;
    if config_of(model)?.arch == Arch::Mobile {
        return run_mobile(model, pairs, arena, input, emit, clock);
    }
    let (m, scale) = match load {
        Load::Full => {
            let f = SafeTensors::parse(model).map_err(|e| format!("model: {e}"))?;
            let scale: f32 = f.meta("target_scale").and_then(|s| s.parse().ok()).unwrap_or(1.0);
            (Int8Model::from_file(&f).map_err(|e| format!("model: {e}"))?, scale)
        }
        Load::InPlace => {
            let m = Int8Model::from_bytes(model).map_err(|e| format!("model: {e}"))?;
            let h = homnet_core::format::scan::Header::parse(model).map_err(|f| format!("model: {}", f.0))?;
            let mut buf = [0u8; 32];
            let scale = match h.meta("target_scale", &mut buf) {
                Ok(Some(v)) => v.parse().unwrap_or(1.0),
                _ => 1.0,
            };
            (m, scale)
        }
    };
    let plan = Plan::new(&m.config, Precision::Int8).map_err(|e| format!("{e}"))?;
    let p = m.config.input;
    let per = 2 * p * p;
    let n = pair_count(pairs, per, input.len())?;
    let mut out = [0.0f32; 8];
    if m.config.outputs != 8 {
        return Err(format!("the firmware prints regression offsets; this model has {} outputs", m.config.outputs));
    }
    for i in 0..n {
        for (d, &s) in input[..per].iter_mut().zip(&pairs[4 + i * per..4 + (i + 1) * per]) {
            *d = pixel_to_input(s);
        }
        // Readings as each layer's output leaves it (input, 8 convs, fc1, fc2 for HomographyNet).
        let mut marks = [(Point::Input, 0u64); 16];
        let mut n_marks = 0;
        let t0 = clock.as_mut().map_or(0, |c| (c.read)());
        forward_traced(&m, &plan, &input[..per], arena, &mut out, Kernels::Fast, &mut |t| {
            if let Some(c) = clock.as_mut().filter(|_| i == 0 && n_marks < marks.len()) {
                marks[n_marks] = (t.point, (c.read)());
                n_marks += 1;
            }
        })
        .map_err(|e| format!("pair {i}: {e}"))?;
        if let Some(c) = clock.as_mut() {
            let t1 = (c.read)();
            let mut line = Line::new();
            let _ = write!(line, "{} {}", c.name, t1 - t0);
            emit(line.as_str());
            let mut last = t0;
            for &(point, t) in &marks[..n_marks] {
                let mut line = Line::new();
                let _ = write!(line, "layer_{} {} {}", c.name, point_name(point), t - last);
                emit(line.as_str());
                last = t;
            }
        }
        emit_pair(emit, i, &out, scale);
    }
    let mut line = Line::new();
    let _ = write!(line, "arena_bytes {}", plan.arena_bytes);
    emit(line.as_str());
    Ok(())
}

/// The number of pairs in a pairs file of `per` bytes a pair (checked against its size and the
/// input scratch of `input` floats).
fn pair_count(pairs: &[u8], per: usize, input: usize) -> Result<usize, String> {
    if pairs.len() < 4 || input < per {
        return Err(format!("pairs file of {} bytes or input scratch of {input} floats too small", pairs.len()));
    }
    let n = u32::from_le_bytes([pairs[0], pairs[1], pairs[2], pairs[3]]) as usize;
    if pairs.len() != 4 + n * per {
        return Err(format!("pairs file holds {} bytes, {n} pairs of {per} need {}", pairs.len(), 4 + n * per));
    }
    Ok(n)
}

/// `pair <i> <8 offsets as f32 bit patterns, hex> | <the same in decimal>` (offsets times `scale`).
fn emit_pair(emit: &mut dyn FnMut(&str), i: usize, out: &[f32; 8], scale: f32) {
    use core::fmt::Write;
    let mut line = Line::new();
    let _ = write!(line, "pair {i}");
    for v in out {
        let _ = write!(line, " {:08x}", (v * scale).to_bits());
    }
    let _ = write!(line, " |");
    for v in out {
        let _ = write!(line, " {:.3}", v * scale);
    }
    emit(line.as_str());
}

/// The target scale in an int8 file's metadata (1 without it), read in place.
fn target_scale(model: &[u8]) -> f32 {
    let mut buf = [0u8; 32];
    match homnet_core::format::scan::Header::parse(model)
        .map(|h| h.meta("target_scale", &mut buf).ok().flatten().and_then(|v| v.parse().ok()))
    {
        Ok(Some(v)) => v,
        _ => 1.0,
    }
}

/// [`run`] for a mobile network (`infer::mobile_int8`, read in place, allocating nothing): the
/// same lines; per layer of the first pair `layer_<clock> <dw<n>|out<n>|fc1|fc2> <ticks>`.
fn run_mobile(
    model: &[u8],
    pairs: &[u8],
    arena: &mut [u8],
    input: &mut [f32],
    emit: &mut dyn FnMut(&str),
    mut clock: Option<Clock<'_>>,
) -> Result<(), String> {
    use core::fmt::Write;
    let m = MobileInt8Model::from_bytes(model).map_err(|e| format!("model: {e}"))?;
    let scale = target_scale(model);
    let plan = MobilePlan::for_precision(&m.config, Precision::Int8).map_err(|e| format!("{e}"))?;
    let p = m.config.input;
    let per = 2 * p * p;
    let n = pair_count(pairs, per, input.len())?;
    if m.config.outputs != 8 {
        return Err(format!("the firmware prints regression offsets; this model has {} outputs", m.config.outputs));
    }
    let mut out = [0.0f32; 8];
    for i in 0..n {
        for (d, &s) in input[..per].iter_mut().zip(&pairs[4 + i * per..4 + (i + 1) * per]) {
            *d = pixel_to_input(s);
        }
        // Readings as each tensor leaves its layer: the plan's regions after `input`, in order.
        let mut marks = [0u64; 40];
        let mut n_marks = 0;
        let t0 = clock.as_mut().map_or(0, |c| (c.read)());
        mobile_int8::forward_traced(&m, &plan, &input[..per], arena, &mut out, Kernels::Fast, &mut |_, _, _, _| {
            if let Some(c) = clock.as_mut().filter(|_| i == 0 && n_marks < marks.len()) {
                marks[n_marks] = (c.read)();
                n_marks += 1;
            }
        })
        .map_err(|e| format!("pair {i}: {e}"))?;
        if let Some(c) = clock.as_mut() {
            let t1 = (c.read)();
            let mut line = Line::new();
            let _ = write!(line, "{} {}", c.name, t1 - t0);
            emit(line.as_str());
            if i == 0 {
                let mut last = t0;
                for (k, &t) in marks[..n_marks].iter().enumerate() {
                    let mut line = Line::new();
                    let _ = write!(line, "layer_{} {} {}", c.name, plan.regions[k + 1].name, t - last);
                    emit(line.as_str());
                    last = t;
                }
                let mut line = Line::new();
                let _ = write!(line, "layer_{} fc2 {}", c.name, t1 - last);
                emit(line.as_str());
            }
        }
        emit_pair(emit, i, &out, scale);
    }
    let mut line = Line::new();
    let _ = write!(line, "arena_bytes {}", plan.arena_bytes);
    emit(line.as_str());
    Ok(())
}

/// The fast int8 kernels against the portable ones, on this target: the dot kernel, and on Arm
/// cores with the DSP extension the SMLAD pointwise kernel.
fn kernel_check(emit: &mut dyn FnMut(&str)) -> Result<(), String> {
    homnet_core::kernels::nhwc::dots_int8::self_check()
        .map_err(|(r, c, k)| format!("kernel_check: fast and portable int8 kernels differ on {r}x{c}x{k}"))?;
    // The SMLAD pointwise kernel runs only on Arm cores with the DSP extension; elsewhere its
    // plain-Rust twin is the host tests' (built for the x86-vnni profile's AVX-512 flags it
    // vectorises into scatters, which the Bochs model does not decode).
    #[cfg(all(target_arch = "arm", feature = "arm-dsp"))]
    homnet_core::kernels::nhwc::quads_int8::self_check().map_err(|(r, n, k)| {
        format!("kernel_check: the pointwise kernel differs from the portable one on {r} rows x {n} pixels x {k}")
    })?;
    #[cfg(all(target_arch = "arm", feature = "arm-dsp"))]
    homnet_core::kernels::nhwc::depthwise_int8::self_check().map_err(|(side, c, stride)| {
        format!("kernel_check: the depthwise kernel differs from the plain sum on side {side}, {c} channels, stride {stride}")
    })?;
    emit("kernel_check ok");
    Ok(())
}

/// Most stages [`run_cascade`] takes.
pub const MAX_STAGES: usize = 4;

/// A cascade stage read in place: its network and plan, its target scale and rho.
struct Stage<'a> {
    net: StageNet<'a>,
    scale: f32,
    rho: f32,
    side: usize,
    arena_bytes: usize,
}

#[allow(clippy::large_enum_variant)] // held one at a time (see `run_cascade`)
enum StageNet<'a> {
    Plain(Int8Model<'a>, Plan),
    Mobile(MobileInt8Model<'a>, MobilePlan),
}

impl<'a> Stage<'a> {
    fn read(k: usize, bytes: &'a [u8]) -> Result<Stage<'a>, String> {
        let cfg = config_of(bytes).map_err(|e| format!("stage {}: {e}", k + 1))?;
        fn bad(k: usize) -> impl Fn(&dyn core::fmt::Display) -> String {
            move |e| format!("stage {}: {e}", k + 1)
        }
        let net = if cfg.arch == Arch::Mobile {
            let m = MobileInt8Model::from_bytes(bytes).map_err(|e| bad(k)(&e))?;
            let plan = MobilePlan::for_precision(&m.config, Precision::Int8).map_err(|e| bad(k)(&e))?;
            StageNet::Mobile(m, plan)
        } else {
            let m = Int8Model::from_bytes(bytes).map_err(|e| bad(k)(&e))?;
            let plan = Plan::new(&m.config, Precision::Int8).map_err(|e| bad(k)(&e))?;
            StageNet::Plain(m, plan)
        };
        if cfg.outputs != 8 {
            return Err(format!(
                "stage {}: a cascade stage regresses 8 offsets; this one has {} outputs",
                k + 1,
                cfg.outputs
            ));
        }
        let arena_bytes = match &net {
            StageNet::Plain(_, p) => p.arena_bytes,
            StageNet::Mobile(_, p) => p.arena_bytes,
        };
        let mut buf = [0u8; 32];
        let rho = match homnet_core::format::scan::Header::parse(bytes).map(|h| h.meta("rho", &mut buf)) {
            Ok(Ok(Some(v))) => v.parse::<f32>().ok().filter(|r| *r > 0.0 && r.is_finite()),
            _ => None,
        }
        .ok_or_else(|| format!("stage {}: metadata 'rho' missing or invalid", k + 1))?;
        Ok(Stage { net, scale: target_scale(bytes), rho, side: cfg.input, arena_bytes })
    }

    /// The stage's network on `input`; `mark` is called with each layer's name as its output
    /// leaves it (the engines' traces).
    fn forward(
        &self,
        input: &[f32],
        arena: &mut [u8],
        out: &mut [f32; 8],
        mark: &mut dyn FnMut(&'static str),
    ) -> homnet_core::Result<()> {
        match &self.net {
            StageNet::Plain(m, plan) => {
                homnet_core::infer::int8::forward_traced(m, plan, input, arena, out, Kernels::Fast, &mut |t| {
                    mark(point_name(t.point))
                })
            }
            StageNet::Mobile(m, plan) => {
                let mut k = 0;
                mobile_int8::forward_traced(m, plan, input, arena, out, Kernels::Fast, &mut |_, _, _, _| {
                    k += 1;
                    mark(plan.regions.get(k).map_or("layer", |r| r.name));
                })
            }
        }
    }
}

/// Arena bytes a cascade's stages need (the largest stage's; they run one after another).
pub fn cascade_arena_bytes(models: &[&[u8]]) -> Result<usize, String> {
    let mut most = 0;
    for (k, m) in models.iter().enumerate() {
        most = most.max(arena_bytes(m).map_err(|e| format!("stage {}: {e}", k + 1))?);
    }
    Ok(most)
}

/// Every pair through a cascade of int8 stages (compact or mobile, each read in place; 1 to
/// [`MAX_STAGES`]), as the host's cascades run them (`homnet_core::geometry::refine`): stage 1 on
/// A and B, each later stage on A warped by the estimate so far; a stage's offsets are its
/// outputs times its target scale clamped to its rho, and the cascade's answer the estimate read
/// back at the corners, clamped to stage 1's rho. Lines: `pair <i> <8 offsets, hex> | <decimal>`
/// (the cascade's offsets), then `arena_bytes <n>`; with a `clock`, per pair `<clock> <ticks>` for
/// the whole cascade and `stage_<clock> <k> <ticks>` per stage (the warp included), and for the
/// first pair `layer_<clock> s<k>.<name> <ticks>` per stage and layer (`warp`, the layers,
/// `refine`, or `fc2+refine` after a mobile stage, whose trace ends at FC1). `a` is
/// scratch for one patch as values in [0, 1] (P x P floats), `input` for one pair's network input
/// (2 x P x P). Allocates nothing (error messages apart).
pub fn run_cascade(
    models: &[&[u8]],
    pairs: &[u8],
    arena: &mut [u8],
    a: &mut [f32],
    input: &mut [f32],
    emit: &mut dyn FnMut(&str),
    mut clock: Option<Clock<'_>>,
) -> Result<(), String> {
    use core::fmt::Write;
    use homnet_core::geometry::refine;
    use homnet_core::model::heads::{normalize_input, u8_to_unit};
    if models.is_empty() || models.len() > MAX_STAGES {
        return Err(format!("a cascade of {} stages: 1 to {MAX_STAGES} are run", models.len()));
    }
    kernel_check(emit)?;
    // Each stage is checked once here, then read again (in place, from its header) where it
    // runs: one stage's tables and plan (up to about 7 KB) on the stack at a time.
    let (mut side, mut rho1, mut need) = (0, 0.0f32, 0);
    for (k, m) in models.iter().enumerate() {
        let s = Stage::read(k, m)?;
        if k == 0 {
            (side, rho1) = (s.side, s.rho);
        } else if s.side != side {
            return Err(format!("stage {} takes another input side than stage 1 ({side})", k + 1));
        }
        need = need.max(s.arena_bytes);
    }
    if arena.len() < need {
        return Err(format!("the arena has {} bytes; the stages need {need}", arena.len()));
    }
    let pp = side * side;
    let per = 2 * pp;
    if a.len() < pp {
        return Err(format!("the patch scratch holds {} floats, {pp} are needed", a.len()));
    }
    let n = pair_count(pairs, per, input.len())?;
    for i in 0..n {
        let pair = &pairs[4 + i * per..4 + (i + 1) * per];
        for (d, &s) in a[..pp].iter_mut().zip(&pair[..pp]) {
            *d = u8_to_unit(s);
        }
        for (d, &s) in input[pp..per].iter_mut().zip(&pair[pp..]) {
            *d = pixel_to_input(s);
        }
        let mut estimate = None;
        let mut last = [0.0f32; 8];
        // Per stage: the clock before the warp and after the estimate (reading the stage's
        // header in place is not counted).
        let mut ticks = [(0u64, 0u64); MAX_STAGES];
        for (k, m) in models.iter().enumerate() {
            let stage = Stage::read(k, m)?;
            let t0 = clock.as_mut().map_or(0, |c| (c.read)());
            refine::stage_a(&a[..pp], side, estimate.as_ref(), &mut input[..pp])
                .map_err(|e| format!("pair {i}: {e}"))?;
            for v in &mut input[..pp] {
                *v = normalize_input(*v);
            }
            // The first pair's readings: after the warp, then as each layer's output leaves it.
            let mut marks = [("", 0u64); 48];
            let mut n_marks = 0;
            let mut mark = |name: &'static str| {
                if let Some(c) = clock.as_mut().filter(|_| i == 0 && n_marks < marks.len()) {
                    marks[n_marks] = (name, (c.read)());
                    n_marks += 1;
                }
            };
            mark("warp");
            let mut out = [0.0f32; 8];
            stage
                .forward(&input[..per], arena, &mut out, &mut mark)
                .map_err(|e| format!("pair {i}, stage {}: {e}", k + 1))?;
            last = out.map(|v| (v * stage.scale).clamp(-stage.rho, stage.rho));
            estimate = Some(refine::refined(estimate.as_ref(), &last, side).map_err(|e| format!("pair {i}: {e}"))?);
            ticks[k] = (t0, clock.as_mut().map_or(0, |c| (c.read)()));
            // Per layer, the first pair: `layer_<clock> s<k>.<name> <ticks>`, the warp (and
            // the input's normalisation) first, the refinement of the estimate last.
            if let Some(c) = clock.as_ref().filter(|_| i == 0) {
                let mut at = t0;
                // (The mobile engine's trace ends at FC1: its FC2 is counted with the refinement.)
                let rest = if matches!(stage.net, StageNet::Mobile(..)) { "fc2+refine" } else { "refine" };
                for (name, t) in marks[..n_marks].iter().copied().chain([(rest, ticks[k].1)]) {
                    let mut line = Line::new();
                    let _ = write!(line, "layer_{} s{}.{} {}", c.name, k + 1, name, t - at);
                    emit(line.as_str());
                    at = t;
                }
            }
        }
        let offsets = match &estimate {
            Some(h) if models.len() > 1 => {
                refine::estimate_offsets(h, side, rho1 as f64).map_err(|e| format!("pair {i}: {e}"))?
            }
            _ => last,
        };
        if let Some(c) = clock.as_ref() {
            let total: u64 = ticks[..models.len()].iter().map(|(t0, t1)| t1 - t0).sum();
            let mut line = Line::new();
            let _ = write!(line, "{} {}", c.name, total);
            emit(line.as_str());
            for (k, (t0, t1)) in ticks[..models.len()].iter().enumerate() {
                let mut line = Line::new();
                let _ = write!(line, "stage_{} {} {}", c.name, k + 1, t1 - t0);
                emit(line.as_str());
            }
        }
        emit_pair(emit, i, &offsets, 1.0);
    }
    let mut line = Line::new();
    let _ = write!(line, "arena_bytes {need}");
    emit(line.as_str());
    Ok(())
}

/// `input`, `conv1` .. `conv8`, `fc1`, `fc2` without allocating (`Point::name` formats).
fn point_name(p: Point) -> &'static str {
    const CONVS: [&str; 12] =
        ["conv1", "conv2", "conv3", "conv4", "conv5", "conv6", "conv7", "conv8", "conv9", "conv10", "conv11", "conv12"];
    match p {
        Point::Input => "input",
        Point::Conv(i) => CONVS.get(i).copied().unwrap_or("conv"),
        Point::Fc1 => "fc1",
        Point::Fc2 => "fc2",
    }
}
