//! How homnet names the files a result came from, in what it writes (configs, metadata, JSON):
//! the file's name and a CRC-32 of its bytes, never a machine's absolute path, so a record made
//! on one machine means the same on another and a changed file is told apart.

use crate::error::Result;
use std::path::{Path, PathBuf};

/// "name (crc32:...) -> name (crc32:...)" for files used in order (one file: "name (crc32:...)").
pub fn describe(paths: &[PathBuf]) -> Result<String> {
    let parts: Result<Vec<String>> = paths.iter().map(|p| Ok(format!("{} ({})", file_name(p), file_crc(p)?))).collect();
    Ok(parts?.join(" -> "))
}

/// The last component of a path (what homnet records instead of a machine's path).
pub fn file_name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| p.display().to_string())
}

/// CRC-32 of a whole file, as 8 hex digits (the checksum homnet's files carry is over their
/// bytes with the digits zeroed; this one identifies the file as it is).
pub fn file_crc(p: &Path) -> Result<String> {
    let bytes = crate::limits::read_limited(p, crate::limits::MAX_WEIGHTS_BYTES)?;
    Ok(format!("crc32:{:08x}", homnet_core::format::checksum::crc32(&bytes)))
}
