//! The safetensors layout, read without std or serde: an 8-byte little-endian header length,
//! a JSON header (`{"name": {"dtype", "shape", "data_offsets": [begin, end]}, "__metadata__":
//! {string: string}}`), then the data. Every tensor is checked: known dtype, shape product times
//! the dtype's size equals its byte range, range inside the file, ranges not overlapping.
//! Tensors are borrowed from the input bytes (no copy): on a board they stay in flash.

use super::json::{parse, Json};
use crate::error::{Error, Result};
use std::prelude::v1::*;

pub use super::limits::{MAX_HEADER, MAX_TENSORS};

/// Element types homnet's files use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    /// 32-bit IEEE float.
    F32,
    /// 32-bit signed integer.
    I32,
    /// 8-bit signed integer.
    I8,
    /// 8-bit unsigned integer.
    U8,
}

impl Dtype {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            Dtype::F32 | Dtype::I32 => 4,
            Dtype::I8 | Dtype::U8 => 1,
        }
    }
    fn parse(s: &str) -> Option<Dtype> {
        Some(match s {
            "F32" => Dtype::F32,
            "I32" => Dtype::I32,
            "I8" => Dtype::I8,
            "U8" => Dtype::U8,
            _ => return None,
        })
    }
}

/// A tensor's bytes as little-endian 4-byte words (F32 or I32), borrowed from the file: what
/// the engines keep of a tensor (no name, no shape: they were checked at load).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Words<'a>(pub &'a [u8]);

impl Words<'_> {
    /// Number of words.
    pub fn len(&self) -> usize {
        self.0.len() / 4
    }
    /// True if there is not one whole word.
    pub fn is_empty(&self) -> bool {
        self.0.len() < 4
    }
    /// Word i as f32.
    pub fn f32_at(&self, i: usize) -> f32 {
        f32::from_le_bytes(self.0[4 * i..4 * i + 4].try_into().expect("4 bytes"))
    }
    /// Word i as i32.
    pub fn i32_at(&self, i: usize) -> i32 {
        i32::from_le_bytes(self.0[4 * i..4 * i + 4].try_into().expect("4 bytes"))
    }
}

/// One tensor, borrowed from the file.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorView<'a> {
    /// The tensor's name in the file.
    pub name: String,
    /// Its element type.
    pub dtype: Dtype,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its data, little-endian, borrowed from the file.
    pub bytes: &'a [u8],
}

impl<'a> TensorView<'a> {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.bytes.len() / self.dtype.size()
    }
    /// True if the tensor has no elements.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }
    /// The data as int8 (dtype I8 only).
    pub fn as_i8(&self) -> Option<&'a [i8]> {
        (self.dtype == Dtype::I8).then(|| {
            // SAFETY: i8 and u8 have the same size and alignment; the slice is valid for reads.
            unsafe { core::slice::from_raw_parts(self.bytes.as_ptr() as *const i8, self.bytes.len()) }
        })
    }
    /// Element i as f32 (F32) or i32 (I32), read little-endian (no alignment needed).
    pub fn f32_at(&self, i: usize) -> f32 {
        f32::from_le_bytes(self.bytes[4 * i..4 * i + 4].try_into().expect("4 bytes"))
    }
    /// Element i as i32 (I32), read little-endian.
    pub fn i32_at(&self, i: usize) -> i32 {
        i32::from_le_bytes(self.bytes[4 * i..4 * i + 4].try_into().expect("4 bytes"))
    }
    /// The bytes as little-endian words.
    pub fn words(&self) -> Words<'a> {
        Words(self.bytes)
    }
}

/// A parsed file: tensors in file order (sorted by offset) and the metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct SafeTensors<'a> {
    /// Every tensor, sorted by offset.
    pub tensors: Vec<TensorView<'a>>,
    /// The `__metadata__` entries, in file order.
    pub metadata: Vec<(String, String)>,
    /// The file carried a checksum and it matched ([`super::checksum`]); false: it had none.
    pub checked: bool,
}

fn bad(detail: String) -> Error {
    Error::InvalidArgument { op: "safetensors", detail }
}

impl<'a> SafeTensors<'a> {
    /// Reads and checks a whole file (see the module docs); the tensors borrow from `bytes`.
    pub fn parse(bytes: &'a [u8]) -> Result<SafeTensors<'a>> {
        if bytes.len() < 8 {
            return Err(bad(format!("{} bytes: too short for the 8-byte header length", bytes.len())));
        }
        let n = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
        if n > MAX_HEADER as u64 || n as usize > bytes.len() - 8 {
            return Err(bad(format!(
                "header length {n} exceeds the file ({} bytes) or the limit {MAX_HEADER}",
                bytes.len()
            )));
        }
        let header = parse(&bytes[8..8 + n as usize]).map_err(|e| bad(format!("header: {e}")))?;
        let checked = super::checksum::verify(bytes)?;
        let data = &bytes[8 + n as usize..];
        let Json::Object(entries) = header else { return Err(bad("header is not a JSON object".into())) };
        if entries.len() > MAX_TENSORS + 1 {
            return Err(bad(format!("{} entries; at most {MAX_TENSORS} tensors", entries.len())));
        }
        let count = entries.iter().filter(|(k, _)| k != "__metadata__").count();
        if count > MAX_TENSORS {
            return Err(bad(format!("{count} tensors; at most {MAX_TENSORS}")));
        }
        let mut tensors = Vec::new();
        let mut metadata = Vec::new();
        for (name, v) in &entries {
            if name == "__metadata__" {
                let Json::Object(kv) = v else { return Err(bad("__metadata__ is not an object".into())) };
                for (k, val) in kv {
                    let s = val.as_str().ok_or_else(|| bad(format!("metadata '{k}' is not a string")))?;
                    metadata.push((k.clone(), s.to_string()));
                }
                continue;
            }
            let field = |f: &str| v.get(f).ok_or_else(|| bad(format!("tensor '{name}': no '{f}'")));
            let dtype = field("dtype")?.as_str().and_then(Dtype::parse);
            let dtype = dtype.ok_or_else(|| bad(format!("tensor '{name}': unsupported dtype {:?}", v.get("dtype"))))?;
            let shape = field("shape")?
                .as_array()
                .ok_or_else(|| bad(format!("tensor '{name}': shape is not a list")))?
                .iter()
                .map(|d| d.as_usize().ok_or_else(|| bad(format!("tensor '{name}': bad dimension {d:?}"))))
                .collect::<Result<Vec<usize>>>()?;
            let offs = field("data_offsets")?
                .as_array()
                .filter(|a| a.len() == 2)
                .ok_or_else(|| bad(format!("tensor '{name}': data_offsets is not [begin, end]")))?;
            let (b, e) = match (offs[0].as_usize(), offs[1].as_usize()) {
                (Some(b), Some(e)) if b <= e && e <= data.len() => (b, e),
                _ => {
                    return Err(bad(format!(
                        "tensor '{name}': data_offsets {:?} outside the {} data bytes",
                        offs,
                        data.len()
                    )))
                }
            };
            let elems = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
            if elems.and_then(|n| n.checked_mul(dtype.size())) != Some(e - b) {
                return Err(bad(format!(
                    "tensor '{name}': shape {shape:?} of {dtype:?} needs {:?} bytes, the offsets give {}",
                    elems.map(|n| n * dtype.size()),
                    e - b
                )));
            }
            tensors.push(TensorView { name: name.clone(), dtype, shape, bytes: &data[b..e] });
        }
        // No two tensors may share bytes.
        let mut ranges: Vec<(usize, usize, &str)> = tensors
            .iter()
            .map(|t| {
                let b = t.bytes.as_ptr() as usize - data.as_ptr() as usize;
                (b, b + t.bytes.len(), t.name.as_str())
            })
            .collect();
        ranges.sort();
        for w in ranges.windows(2) {
            if w[1].0 < w[0].1 {
                return Err(bad(format!("tensors '{}' and '{}' overlap", w[0].2, w[1].2)));
            }
        }
        Ok(SafeTensors { tensors, metadata, checked })
    }

    /// The tensor `name`, or an error naming it.
    pub fn tensor(&self, name: &str) -> Result<&TensorView<'a>> {
        self.tensors.iter().find(|t| t.name == name).ok_or_else(|| bad(format!("tensor '{name}' is missing")))
    }

    /// The tensor `name`, which must have this dtype and shape.
    pub fn expect(&self, name: &str, dtype: Dtype, shape: &[usize]) -> Result<&TensorView<'a>> {
        let t = self.tensor(name)?;
        if t.dtype != dtype || t.shape != shape {
            return Err(bad(format!("tensor '{name}' is {:?} {:?}, expected {dtype:?} {shape:?}", t.dtype, t.shape)));
        }
        Ok(t)
    }

    /// The metadata value of `key`, if present.
    pub fn meta(&self, key: &str) -> Option<&str> {
        self.metadata.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
    }
}

/// Serialises tensors (name, dtype, shape, little-endian bytes) and metadata in this layout
/// (the std side writes files with it; the reader above reads them back), sealed with the
/// checksum ([`super::checksum`]; a `checksum` entry in `metadata` is replaced).
pub fn serialize(tensors: &[(String, Dtype, Vec<usize>, Vec<u8>)], metadata: &[(String, String)]) -> Vec<u8> {
    fn quote(s: &str) -> String {
        let mut o = String::from("\"");
        for c in s.chars() {
            match c {
                '"' => o.push_str("\\\""),
                '\\' => o.push_str("\\\\"),
                '\n' => o.push_str("\\n"),
                c if (c as u32) < 0x20 => o.push_str(&format!("\\u{:04x}", c as u32)),
                c => o.push(c),
            }
        }
        o.push('"');
        o
    }
    let mut h = String::from("{");
    h.push_str("\"__metadata__\":{");
    let mut kv: Vec<String> = metadata
        .iter()
        .filter(|(k, _)| k != super::checksum::KEY)
        .map(|(k, v)| format!("{}:{}", quote(k), quote(v)))
        .collect();
    kv.push(format!("{}:{}", quote(super::checksum::KEY), quote(super::checksum::PLACEHOLDER)));
    h.push_str(&kv.join(","));
    h.push_str("},");
    let mut off = 0;
    let mut parts = Vec::new();
    for (name, dtype, shape, bytes) in tensors {
        let dt = match dtype {
            Dtype::F32 => "F32",
            Dtype::I32 => "I32",
            Dtype::I8 => "I8",
            Dtype::U8 => "U8",
        };
        let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
        parts.push(format!(
            "{}:{{\"dtype\":\"{dt}\",\"shape\":[{}],\"data_offsets\":[{off},{}]}}",
            quote(name),
            dims.join(","),
            off + bytes.len()
        ));
        off += bytes.len();
    }
    h.push_str(&parts.join(","));
    h.push('}');
    // Pad the header with spaces so the data starts 8-byte aligned (as the reference writer).
    while (8 + h.len()) % 8 != 0 {
        h.push(' ');
    }
    let mut out = Vec::with_capacity(8 + h.len() + off);
    out.extend_from_slice(&(h.len() as u64).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    for (_, _, _, bytes) in tensors {
        out.extend_from_slice(bytes);
    }
    super::checksum::seal(&mut out).expect("the header written above holds one placeholder");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Vec<u8> {
        serialize(
            &[
                ("a".into(), Dtype::I8, vec![2, 2], vec![1, 255, 3, 4]),
                ("b".into(), Dtype::F32, vec![1], 1.5f32.to_le_bytes().to_vec()),
            ],
            &[("format".into(), "x\"1".into())],
        )
    }

    #[test]
    fn round_trip() {
        let bytes = sample();
        let f = SafeTensors::parse(&bytes).unwrap();
        assert!(f.checked, "serialize seals its output");
        assert_eq!(f.meta("format"), Some("x\"1"));
        assert_eq!(f.expect("a", Dtype::I8, &[2, 2]).unwrap().as_i8().unwrap(), &[1, -1, 3, 4]);
        assert_eq!(f.tensor("b").unwrap().f32_at(0), 1.5);
        assert!(f.expect("a", Dtype::I8, &[4]).is_err());
        assert!(f.tensor("c").is_err());
    }

    #[test]
    fn every_truncation_and_header_corruption_is_an_error() {
        let bytes = sample();
        for n in 0..bytes.len() {
            assert!(SafeTensors::parse(&bytes[..n]).is_err(), "truncated to {n}");
        }
        let mut huge = bytes.clone();
        huge[..8].copy_from_slice(&(u64::MAX).to_le_bytes());
        assert!(SafeTensors::parse(&huge).is_err());
        // Offsets past the end, overlapping tensors, wrong size for the shape: each edit keeps the
        // file's length, is made on the bytes of the header and resealed, so the parser behind the
        // checksum sees it and must name the fault.
        for (from, to, expect) in [
            ("[0,4]", "[0,9]", "outside the 8 data bytes"),
            ("[4,8]", "[2,6]", "overlap"),
            ("[2,2]", "[2,3]", "needs Some(6) bytes, the offsets give 4"),
        ] {
            let patched = patched_and_resealed(&bytes, from, to);
            let e = SafeTensors::parse(&patched).expect_err(from);
            assert!(e.to_string().contains(expect), "{from} -> {to}: {e}");
        }
    }

    /// `bytes` with the first occurrence of `from` in its header replaced by `to` (same length),
    /// and its checksum recomputed.
    fn patched_and_resealed(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
        assert_eq!(from.len(), to.len());
        let header_end = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let at = bytes[8..header_end]
            .windows(from.len())
            .position(|w| w == from.as_bytes())
            .expect("the pattern is in the header")
            + 8;
        let mut out = bytes.to_vec();
        out[at..at + to.len()].copy_from_slice(to.as_bytes());
        super::super::checksum::reseal(&mut out).unwrap();
        assert!(SafeTensors::parse(bytes).is_ok());
        out
    }

    #[test]
    fn every_single_bit_flip_is_caught() {
        // Each flip either fails to parse (bad header, checksum mismatch) or leaves a file that
        // no longer carries a checksum, which the format check of a version-2 reader refuses.
        let bytes = sample();
        for i in 0..bytes.len() {
            for bit in 0..8 {
                let mut b = bytes.clone();
                b[i] ^= 1 << bit;
                if let Ok(f) = SafeTensors::parse(&b) {
                    assert!(!f.checked, "flip of bit {bit} of byte {i} went unnoticed");
                }
            }
        }
    }
}
