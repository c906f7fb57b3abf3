//! Fixed data sets of pairs on disk, in the safetensors layout (so PyTorch users can read them):
//!
//! | tensor | dtype | shape | what |
//! |---|---|---|---|
//! | `patches` | U8 | [N, 2, P, P] | channel 0 = patch A, channel 1 = patch B, round(255 v) |
//! | `offsets` | F32 | [N, 8] | the labels (du1, dv1, ..., du4, dv4), pixels |
//! | `corners` | F32 | [N, 4, 2] | patch A's corners in the resized source image |
//!
//! Metadata (all strings): `format` = "homnet-pairs/2", `preset`, `seed`, `width`, `height`,
//! `patch`, `rho`, `pairs`, `sources` (image count), `source_hash` (FNV-1a 64 of the sorted
//! source paths and sizes), `augment`, `program` (homnet version).
//!
//! The writer streams patches to disk as they are generated (a paper-test set is 655 MB of
//! patches) into a temporary file that is fsynced and renamed into place, so a crash never
//! leaves a torn file under the final name.

use super::pairs::{Pair, PairGenerator};
use crate::error::{Error, Result};
use crate::limits;
use homnet_core::format::checksum;
use homnet_core::format::safetensors::Dtype;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Format tag of pair data sets.
pub const FORMAT: &str = homnet_core::format::PAIRS;
/// Pairs generated (in parallel) per write.
const CHUNK: usize = 256;

/// FNV-1a 64 over each path and its byte length, in order: identifies the source image list.
pub fn source_hash(paths: &[PathBuf]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    };
    for p in paths {
        eat(p.to_string_lossy().as_bytes());
        eat(&std::fs::metadata(p).map(|m| m.len()).unwrap_or(0).to_le_bytes());
        eat(b"\n");
    }
    format!("{h:016x}")
}

fn header(n: usize, p: usize, meta: &BTreeMap<String, String>) -> Vec<u8> {
    let patches = n * 2 * p * p;
    let offsets = n * 8 * 4;
    let json = serde_json::json!({
        "patches": {"dtype": "U8", "shape": [n, 2, p, p], "data_offsets": [0, patches]},
        "offsets": {"dtype": "F32", "shape": [n, 8], "data_offsets": [patches, patches + offsets]},
        "corners": {"dtype": "F32", "shape": [n, 4, 2], "data_offsets": [patches + offsets, patches + 2 * offsets]},
        "__metadata__": meta,
    });
    let mut h = serde_json::to_vec(&json).expect("JSON of plain values");
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    h
}

/// Writes pairs 0..n of `gen` to `out` (atomically), calling `progress(done)` after each chunk.
/// `extra` metadata is added to the standard keys.
pub fn write_dataset(
    out: &Path,
    gen: &PairGenerator,
    n: usize,
    extra: &BTreeMap<String, String>,
    progress: &dyn Fn(usize),
) -> Result<()> {
    if n == 0 || n > limits::MAX_PAIRS {
        return Err(Error::Config(format!("the number of pairs must be in 1..={}, got {n}", limits::MAX_PAIRS)));
    }
    let pr = gen.preset();
    let p = pr.patch;
    let mut meta: BTreeMap<String, String> = extra.clone();
    for (k, v) in [
        ("format", FORMAT.to_string()),
        ("preset", pr.name.to_string()),
        ("seed", gen.seed().to_string()),
        ("width", pr.width.to_string()),
        ("height", pr.height.to_string()),
        ("patch", p.to_string()),
        ("rho", pr.rho.to_string()),
        ("pairs", n.to_string()),
        ("program", format!("homnet {}", env!("CARGO_PKG_VERSION"))),
        (checksum::KEY, checksum::PLACEHOLDER.to_string()),
    ] {
        meta.insert(k.into(), v);
    }
    let h = header(n, p, &meta);
    crate::atomic::write_sealed(out, &h, |w| {
        let mut offsets = Vec::with_capacity(n * 8);
        let mut corners = Vec::with_capacity(n * 8);
        let mut bytes = vec![0u8; CHUNK * 2 * p * p];
        for start in (0..n).step_by(CHUNK) {
            let count = CHUNK.min(n - start);
            let pairs: Vec<Pair> = gen.batch(start as u64, count)?;
            for (i, pair) in pairs.iter().enumerate() {
                pair_bytes(pair, &mut bytes[i * 2 * p * p..(i + 1) * 2 * p * p]);
                offsets.extend_from_slice(&pair.offsets);
                corners.extend(pair.corners.iter().flatten());
            }
            w.put(&bytes[..count * 2 * p * p])?;
            progress(start + count);
        }
        let tail: Vec<u8> = offsets.iter().chain(&corners).flat_map(|v| v.to_le_bytes()).collect();
        w.put(&tail)?;
        Ok(())
    })
}

/// A pair's two patches as a data set stores them: A's pixels then B's, each value in [0, 1] as
/// u8 (`image_io::to_u8`), into `dst` of 2 P^2 bytes. The one conversion `write_dataset` and the
/// Python package's generator share, so both give the same bytes.
pub fn pair_bytes(pair: &Pair, dst: &mut [u8]) {
    debug_assert_eq!(dst.len(), pair.a.len() + pair.b.len());
    for (d, &v) in dst.iter_mut().zip(pair.a.iter().chain(&pair.b)) {
        *d = crate::image_io::to_u8(v);
    }
}

/// A data set read back into memory.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Number of pairs.
    pub pairs: usize,
    /// Patch side in pixels.
    pub patch: usize,
    /// [N, 2, P, P]
    pub patches: Vec<u8>,
    /// [N, 8]
    pub offsets: Vec<f32>,
    /// [N, 4, 2]
    pub corners: Vec<f32>,
    /// The file's metadata (preset, seed, source hash, ...).
    pub metadata: BTreeMap<String, String>,
}

impl Dataset {
    /// Offsets of pair i.
    pub fn offsets_of(&self, i: usize) -> [f32; 8] {
        self.offsets[i * 8..(i + 1) * 8].try_into().expect("8 offsets")
    }

    /// Patch A and B of pair i.
    pub fn patches_of(&self, i: usize) -> (&[u8], &[u8]) {
        let pp = self.patch * self.patch;
        let base = i * 2 * pp;
        (&self.patches[base..base + pp], &self.patches[base + pp..base + 2 * pp])
    }
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

/// Reads and validates a data set written by `write_dataset`: size limits, format tag, tensor
/// names, dtypes, shapes against each other and against the metadata, finite labels.
pub fn read_dataset(path: &Path) -> Result<Dataset> {
    let bad =
        |detail: String| Error::Dataset { path: path.into(), detail: format!("not a valid homnet data set: {detail}") };
    let len = std::fs::metadata(path).map_err(|e| Error::io(path, e))?.len();
    if len > limits::MAX_DATASET_BYTES {
        return Err(bad(format!("file is {len} bytes, above the limit of {}", limits::MAX_DATASET_BYTES)));
    }
    if len < 8 {
        return Err(bad(format!("file is {len} bytes, too short for a header")));
    }
    let buf = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_dataset(&buf, path)
}

/// Parses and validates a data set held in memory (`path` only names it in errors).
pub fn parse_dataset(buf: &[u8], path: &Path) -> Result<Dataset> {
    let bad =
        |detail: String| Error::Dataset { path: path.into(), detail: format!("not a valid homnet data set: {detail}") };
    let len = buf.len() as u64;
    if len < 8 {
        return Err(bad(format!("file is {len} bytes, too short for a header")));
    }
    let hlen = u64::from_le_bytes(buf[..8].try_into().expect("8 bytes"));
    if hlen > limits::MAX_HEADER_BYTES || hlen > len - 8 {
        return Err(bad(format!(
            "header length {hlen} is impossible for a {len}-byte file (limit {})",
            limits::MAX_HEADER_BYTES
        )));
    }
    // homnet-core's reader, the one reader of homnet files: checksum, offsets, overlaps and
    // sizes are checked there.
    let file = homnet_core::format::safetensors::SafeTensors::parse(buf).map_err(|e| bad(e.to_string()))?;
    let metadata: BTreeMap<String, String> = file.metadata.iter().cloned().collect();
    homnet_core::format::check_format(file.meta("format"), FORMAT, file.checked).map_err(|e| bad(e.to_string()))?;
    let get = |name: &str, dtype: Dtype| {
        let t = file.tensor(name).map_err(|e| bad(e.to_string()))?;
        if t.dtype != dtype {
            return Err(bad(format!("tensor '{name}' has dtype {:?}, expected {dtype:?}", t.dtype)));
        }
        Ok(t)
    };
    let patches = get("patches", Dtype::U8)?;
    let offsets = get("offsets", Dtype::F32)?;
    let corners = get("corners", Dtype::F32)?;
    let (n, p) = match *patches.shape.as_slice() {
        [n, 2, p, q] if p == q && n > 0 && p > 0 => (n, p),
        ref s => return Err(bad(format!("tensor 'patches' has shape {s:?}, expected [N, 2, P, P]"))),
    };
    if offsets.shape != [n, 8] || corners.shape != [n, 4, 2] {
        return Err(bad(format!(
            "shapes disagree: patches {:?}, offsets {:?}, corners {:?}",
            patches.shape, offsets.shape, corners.shape
        )));
    }
    for (key, want) in [("pairs", n), ("patch", p)] {
        if metadata.get(key).and_then(|v| v.parse::<usize>().ok()) != Some(want) {
            return Err(bad(format!("metadata '{key}' is {:?}, the tensors say {want}", metadata.get(key))));
        }
    }
    let ds = Dataset {
        pairs: n,
        patch: p,
        patches: patches.bytes.to_vec(),
        offsets: f32s(offsets.bytes),
        corners: f32s(corners.bytes),
        metadata,
    };
    if let Some(i) = ds.offsets.iter().chain(&ds.corners).position(|v| !v.is_finite()) {
        return Err(bad(format!("label or corner value {i} is not finite")));
    }
    Ok(ds)
}
