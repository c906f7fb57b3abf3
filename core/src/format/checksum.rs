//! The checksum every homnet file carries in its safetensors metadata, and the format tags.
//!
//! **What is summed**: the whole file, header included, with the eight hex digits of the
//! checksum's own value read as `00000000`. The value is `crc32:` and eight lower-case hex
//! digits of CRC-32 (IEEE 802.3, reflected, polynomial 0xEDB88320, initial value and final XOR
//! 0xFFFFFFFF: the zlib / PNG / gzip CRC). A writer puts `"checksum":"crc32:00000000"` in the
//! metadata, writes the file while summing it, then overwrites the eight zeros with the sum
//! ([`seal`] does that for a file in memory). So any flipped bit, in the tensors or in the
//! header, changes the sum.
//!
//! Whether a file must carry the checksum is decided by its format tag (`super::check_format`).

use crate::error::{Error, Result};
use std::prelude::v1::*;

/// Metadata key of the checksum.
pub const KEY: &str = "checksum";

/// The value a writer puts in first; [`seal`] (or the writer) replaces the zeros.
pub const PLACEHOLDER: &str = "crc32:00000000";

const fn table() -> [u32; 256] {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

static TABLE: [u32; 256] = table();

/// CRC-32, fed in pieces.
#[derive(Debug, Clone, Copy)]
pub struct Crc32(u32);

impl Default for Crc32 {
    fn default() -> Self {
        Crc32(0xFFFF_FFFF)
    }
}

impl Crc32 {
    /// A sum not yet fed anything.
    pub fn new() -> Crc32 {
        Crc32::default()
    }

    /// Feeds `bytes`.
    pub fn update(&mut self, bytes: &[u8]) {
        let mut c = self.0;
        for &b in bytes {
            c = TABLE[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
        }
        self.0 = c;
    }

    /// The CRC-32 of everything fed.
    pub fn finish(self) -> u32 {
        self.0 ^ 0xFFFF_FFFF
    }
}

/// CRC-32 of one buffer.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = Crc32::new();
    c.update(bytes);
    c.finish()
}

fn bad(detail: String) -> Error {
    Error::InvalidArgument { op: "checksum", detail }
}

/// Where the eight digits of the checksum value sit in `file` (a safetensors file), if the
/// header has a `crc32:` value. More than one is an error (the sum would be ambiguous).
fn digits_at(file: &[u8]) -> Result<Option<usize>> {
    find_digits(file).map_err(|f| bad(f.into()))
}

/// [`digits_at`] with a fixed description as the error (allocates nothing).
fn find_digits(file: &[u8]) -> core::result::Result<Option<usize>, &'static str> {
    if file.len() < 8 {
        return Err("too short for a safetensors header");
    }
    let n = u64::from_le_bytes(file[..8].try_into().expect("8 bytes"));
    if n as usize > file.len() - 8 || n > super::limits::MAX_HEADER as u64 {
        return Err("the header length exceeds the file or the limit");
    }
    let header = &file[8..8 + n as usize];
    let key = b"\"checksum\":\"crc32:";
    let mut found = None;
    let mut i = 0;
    while i + key.len() <= header.len() {
        if &header[i..i + key.len()] == key {
            if found.is_some() {
                return Err("the header holds more than one checksum");
            }
            found = Some(8 + i + key.len());
            i += key.len();
        } else {
            i += 1;
        }
    }
    Ok(found)
}

/// The sum of `file` with the digits at `at` read as zeros.
fn sum_with_zeroed_digits(file: &[u8], at: usize) -> u32 {
    let mut c = Crc32::new();
    c.update(&file[..at]);
    c.update(b"00000000");
    c.update(&file[at + 8..]);
    c.finish()
}

fn hex8(v: u32) -> [u8; 8] {
    let mut o = [0u8; 8];
    for (i, d) in o.iter_mut().enumerate() {
        let nib = (v >> (28 - 4 * i)) & 0xF;
        *d = b"0123456789abcdef"[nib as usize];
    }
    o
}

/// Fills in the checksum of a file in memory whose metadata holds [`PLACEHOLDER`].
pub fn seal(file: &mut [u8]) -> Result<()> {
    let at = digits_at(file)?.ok_or_else(|| bad("no checksum placeholder in the header".into()))?;
    if at + 8 > file.len() || &file[at..at + 8] != b"00000000" {
        return Err(bad("the checksum placeholder is not 'crc32:00000000'".into()));
    }
    let sum = sum_with_zeroed_digits(file, at);
    file[at..at + 8].copy_from_slice(&hex8(sum));
    Ok(())
}

/// Recomputes the checksum of an edited file in place, whatever its digits hold (for tests
/// and fuzzing that edit files on purpose and want the parser behind the check exercised).
pub fn reseal(file: &mut [u8]) -> Result<()> {
    let at = digits_at(file)?.ok_or_else(|| bad("no checksum in the header".into()))?;
    if at + 8 > file.len() {
        return Err(bad("the checksum value is cut off".into()));
    }
    file[at..at + 8].copy_from_slice(b"00000000");
    seal(file)
}

/// The value to write for a file whose bytes, with the digits as zeros, summed to `sum`, and
/// the digits' offset within the header text (for writers that stream and patch afterwards).
pub fn value(sum: u32) -> [u8; 8] {
    hex8(sum)
}

/// Offset of the digits within a header's JSON text, if it holds the placeholder.
pub fn placeholder_offset(header_json: &[u8]) -> Option<usize> {
    let key = b"\"checksum\":\"crc32:00000000\"";
    header_json.windows(key.len()).position(|w| w == key).map(|p| p + key.len() - 9)
}

/// What [`check`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Check {
    /// The file carries a checksum and its bytes sum to it.
    Matched,
    /// The file carries no checksum.
    Absent,
    /// The file's bytes sum to `computed`, not to the `stored` value (the file is corrupt).
    Mismatch {
        /// The eight hex digits the file carries.
        stored: [u8; 8],
        /// The eight hex digits its bytes sum to.
        computed: [u8; 8],
    },
    /// The checksum value or the header around it is malformed.
    Malformed(&'static str),
}

/// Checks a whole safetensors file against its checksum, allocating nothing.
pub fn check(file: &[u8]) -> Check {
    let at = match find_digits(file) {
        Ok(Some(at)) => at,
        Ok(None) => return Check::Absent,
        Err(detail) => return Check::Malformed(detail),
    };
    if at + 8 > file.len() {
        return Check::Malformed("the checksum value is cut off");
    }
    let mut stored = [0u8; 8];
    stored.copy_from_slice(&file[at..at + 8]);
    if !stored.iter().all(|c| c.is_ascii_digit() || (b'a'..=b'f').contains(c)) {
        return Check::Malformed("the checksum value is not 8 lower-case hex digits");
    }
    let computed = hex8(sum_with_zeroed_digits(file, at));
    if computed != stored {
        return Check::Mismatch { stored, computed };
    }
    Check::Matched
}

/// Checks a whole safetensors file: Ok(true) when it carries a checksum and the sum matches,
/// Ok(false) when it carries none, an error naming both sums when they differ.
pub fn verify(file: &[u8]) -> Result<bool> {
    match check(file) {
        Check::Matched => Ok(true),
        Check::Absent => Ok(false),
        Check::Malformed(detail) => Err(bad(detail.into())),
        Check::Mismatch { stored, computed } => Err(bad(format!(
            "checksum mismatch: the file says crc32:{} but its bytes sum to crc32:{} (the file is corrupt)",
            String::from_utf8_lossy(&stored),
            String::from_utf8_lossy(&computed)
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_matches_the_standard_check_value() {
        // The CRC-32 catalogue's check value: CRC of the ASCII digits "123456789".
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
        let mut c = Crc32::new();
        c.update(b"1234");
        c.update(b"56789");
        assert_eq!(c.finish(), 0xCBF4_3926);
    }
}
