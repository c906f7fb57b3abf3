//! The memory plan of a forward pass: every buffer the engine touches, as a named region of one
//! caller-provided arena, with the range of layers during which it is live. Computed once from
//! the architecture; the forward pass allocates nothing.
//!
//! Activations are NHWC. Layer i (0-based; conv layers, then FC1, then FC2) reads slot i % 2
//! and writes slot (i + 1) % 2, so each slot is sized for the largest tensor it ever holds. A
//! convolution runs two output rows at a time: their im2col rows (`cols`), their accumulators
//! (`acc`, int8 only) and their outputs before the 2x2 pool (`rows`) are the only scratch, so
//! scratch is bounded by two rows of the widest layer, not by a whole feature map. A plan made
//! [`Plan::for_workers`] holds that scratch once per worker thread, so that a layer can run as
//! one parallel region, each worker on its own rows with its own scratch (still nothing
//! allocated during the pass).

use crate::error::{Error, Result};
use crate::kernels::nhwc::{padded, ConvGeom};
use crate::list::List;
use crate::model::config::MAX_CONVS;
use crate::model::NetConfig;
use std::prelude::v1::*;

/// Element type of an engine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    /// 32-bit floats.
    F32,
    /// 8-bit integer codes.
    Int8,
}

/// One buffer of the plan.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Region {
    /// The region's name (`act0`, `act1`, `cols`, `rows`, `acc`, `params`).
    pub name: &'static str,
    /// Byte offset from the (64-byte aligned) arena start.
    pub offset: usize,
    /// Its size in bytes.
    pub bytes: usize,
    /// Layers (inclusive) during which the region holds data that is still needed.
    pub first_layer: usize,
    /// Last layer (inclusive) during which it holds live data.
    pub last_layer: usize,
}

/// The conv layers' geometry, one per conv (held inline, like the config's widths).
pub type Geometry = List<ConvGeom, MAX_CONVS>;

/// The layer geometry of a network.
pub fn conv_geometry(cfg: &NetConfig) -> Geometry {
    let mut side = cfg.input;
    let mut cin = 2;
    let mut out = Geometry::new();
    for (i, &cout) in cfg.convs.iter().enumerate() {
        let pool = cfg.pool_after.contains(&(i + 1));
        let fits = out.push(ConvGeom { side, cin, cout, pool, k: 9 * cin, k_pad: padded(9 * cin) });
        debug_assert!(fits, "a config holds at most MAX_CONVS widths");
        if pool {
            side /= 2;
        }
        cin = cout;
    }
    out
}

/// Where every buffer of a forward pass lives in the caller's arena.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The engine planned for.
    pub precision: Precision,
    /// The network planned for, and its conv geometry (so the forward pass computes nothing
    /// that allocates).
    pub config: NetConfig,
    /// Per conv layer, its geometry.
    pub geometry: Geometry,
    /// The arena's regions, disjoint while live.
    pub regions: List<Region, MAX_REGIONS>,
    /// Bytes the caller must provide (the regions plus up to 63 bytes to align the start).
    pub arena_bytes: usize,
    /// Worker threads the per-layer scratch (`cols`, and `acc` for int8, `rows` for f32) is
    /// sized for: 1 from [`Plan::new`]. A pass on more threads than this uses this many (the
    /// results are the same bits).
    pub workers: usize,
}

/// Alignment of every region.
pub const ALIGN: usize = 64;

/// The most worker threads a plan sizes scratch for.
pub const MAX_WORKERS: usize = 256;

impl Plan {
    /// The plan of `cfg` for `precision`; an error if the config is inconsistent.
    pub fn new(cfg: &NetConfig, precision: Precision) -> Result<Plan> {
        Plan::for_workers(cfg, precision, 1)
    }

    /// [`Plan::new`] with the per-layer scratch (`cols`; `acc` for int8, `rows` for f32) held
    /// `workers` times (at least once), for a pass that spreads each conv layer over that many
    /// threads.
    pub fn for_workers(cfg: &NetConfig, precision: Precision, workers: usize) -> Result<Plan> {
        cfg.validate()?;
        let workers = workers.clamp(1, MAX_WORKERS);
        let geo = conv_geometry(cfg);
        let es = match precision {
            Precision::F32 => 4,
            Precision::Int8 => 1,
        };
        let flat = cfg.flat_features();
        let layers = geo.len() + 2;
        // Tensor sizes in elements: input of layer i is tensors[i]; layer i writes tensors[i + 1].
        let mut tensors: List<usize, { MAX_CONVS + 3 }> = List::new();
        let mut all_fit = tensors.push(2 * cfg.input * cfg.input);
        for g in &geo {
            all_fit &= tensors.push(g.out_side() * g.out_side() * g.cout);
        }
        all_fit &= tensors.push(padded(cfg.fc)) & tensors.push(padded(cfg.outputs));
        debug_assert!(all_fit, "MAX_CONVS + 3 tensors at most");
        if tensors[geo.len()] != flat {
            return Err(Error::InvalidArgument { op: "Plan::new", detail: format!("flat features {flat} mismatch") });
        }
        let slot = |parity: usize| tensors.iter().enumerate().filter(|(i, _)| i % 2 == parity).map(|(_, &n)| n).max();
        let cols = (workers * geo.iter().map(|g| 2 * g.side * g.k_pad).max().unwrap_or(0)).max(padded(flat));
        let rows = geo.iter().map(|g| 2 * g.side * g.cout).max().unwrap_or(0);
        // The f32 engine's pooled rows are per worker too; the int8 engine's `rows` is not.
        let rows_f32 = if precision == Precision::F32 { workers * rows } else { rows };
        let widest = geo.iter().map(|g| g.cout).chain([cfg.fc, cfg.outputs]).max().unwrap_or(0);
        let spec: [(&'static str, usize, usize, usize); 6] = [
            ("act0", slot(0).unwrap_or(0) * es, 0, layers - 1),
            ("act1", slot(1).unwrap_or(0) * es, 0, layers - 1),
            ("cols", cols * es, 0, layers - 1),
            ("rows", rows_f32 * es, 0, geo.len().saturating_sub(1)),
            ("acc", (workers * rows).max(widest) * 4, 0, layers - 1),
            ("params", widest * 12, 0, layers - 1),
        ];
        let used = if precision == Precision::Int8 { 6 } else { 4 };
        let mut regions = List::new();
        let mut off = 0usize;
        for &(name, bytes, first_layer, last_layer) in &spec[..used] {
            let fits = regions.push(Region { name, offset: off, bytes, first_layer, last_layer });
            debug_assert!(fits, "MAX_REGIONS >= 6");
            off += bytes.div_ceil(ALIGN) * ALIGN;
        }
        Ok(Plan { precision, config: *cfg, geometry: geo, regions, arena_bytes: off + ALIGN - 1, workers })
    }

    /// The region named `name` (one of the planned names).
    pub fn region(&self, name: &str) -> &Region {
        self.regions.iter().find(|r| r.name == name).expect("planned region")
    }

    /// True if no two regions that are live at the same time share a byte.
    pub fn live_regions_are_disjoint(&self) -> bool {
        for (i, a) in self.regions.iter().enumerate() {
            for b in &self.regions[i + 1..] {
                let live_together = a.first_layer <= b.last_layer && b.first_layer <= a.last_layer;
                let overlap = a.offset < b.offset + b.bytes && b.offset < a.offset + a.bytes;
                if live_together && overlap && a.bytes > 0 && b.bytes > 0 {
                    return false;
                }
            }
        }
        true
    }
}

/// The checks every forward pass makes before touching the arena: the plan is for this network
/// and precision, the input is [2][P][P] and finite, the output has one slot per head output.
pub(crate) fn check_call(
    op: &'static str,
    plan: &Plan,
    cfg: &NetConfig,
    precision: Precision,
    input: &[f32],
    out: &[f32],
) -> Result<()> {
    if plan.precision != precision || plan.config != *cfg {
        return Err(Error::InvalidArgument { op, detail: format!("the plan is not this model's {precision:?} plan") });
    }
    let p = cfg.input;
    if input.len() != 2 * p * p || out.len() != cfg.outputs {
        return Err(Error::Shape {
            op,
            expected: format!("input 2x{p}x{p} and {} outputs", cfg.outputs),
            got: format!("input {} and {} outputs", input.len(), out.len()),
        });
    }
    crate::error::check_finite(op, "input", input)
}

/// Most regions a plan has.
pub const MAX_REGIONS: usize = 8;

/// The arena as named, disjoint, aligned slices (a fixed array: carving allocates nothing).
pub(crate) struct Carved<'a> {
    parts: [(&'static str, &'a mut [u8]); MAX_REGIONS],
}

impl<'a> Carved<'a> {
    pub fn new(plan: &Plan, arena: &'a mut [u8]) -> Result<Carved<'a>> {
        if arena.len() < plan.arena_bytes || plan.regions.len() > MAX_REGIONS {
            return Err(Error::InvalidArgument {
                op: "infer",
                detail: format!("the arena has {} bytes, the plan needs {}", arena.len(), plan.arena_bytes),
            });
        }
        let skip = arena.as_ptr().align_offset(ALIGN).min(ALIGN - 1);
        let mut rest = &mut arena[skip..];
        let mut at = 0;
        let mut parts: [(&'static str, &'a mut [u8]); MAX_REGIONS] = Default::default();
        for (slot, r) in parts.iter_mut().zip(&plan.regions) {
            let (_, tail) = core::mem::take(&mut rest).split_at_mut(r.offset - at);
            let (mine, tail) = tail.split_at_mut(r.bytes);
            *slot = (r.name, mine);
            rest = tail;
            at = r.offset + r.bytes;
        }
        Ok(Carved { parts })
    }

    pub fn take(&mut self, name: &str) -> &'a mut [u8] {
        let i = self.parts.iter().position(|(n, _)| *n == name).expect("planned region");
        core::mem::take(&mut self.parts[i].1)
    }
}

/// Views aligned bytes as f32 or i32 (every bit pattern is a valid value of both).
pub(crate) fn as_words<T: Copy>(bytes: &mut [u8]) -> &mut [T] {
    debug_assert!(core::mem::size_of::<T>() == 4);
    // SAFETY: T is f32 or i32 (4 bytes, any bit pattern valid); align_to_mut returns only the
    // aligned middle, which is all of a region because regions start 64-byte aligned and the
    // prefix is therefore empty.
    let (pre, mid, _) = unsafe { bytes.align_to_mut::<T>() };
    debug_assert!(pre.is_empty());
    mid
}

/// Views bytes as int8.
pub(crate) fn as_i8(bytes: &mut [u8]) -> &mut [i8] {
    // SAFETY: i8 and u8 have the same size, alignment and validity.
    unsafe { core::slice::from_raw_parts_mut(bytes.as_mut_ptr() as *mut i8, bytes.len()) }
}
