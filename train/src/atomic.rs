//! Atomic file writes: the content goes to a temporary file in the target's directory, which is
//! flushed, fsynced and renamed over the target (then the directory is fsynced). A crash, a full
//! disk or an error from the writer leaves the previous file untouched and no temporary behind.

use crate::error::{Error, Result};
use homnet_core::format::checksum;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

/// Writes `path` atomically with `fill`, which receives a buffered writer and the temporary
/// file's path (for error messages).
pub fn write_atomically(path: &Path, fill: impl FnOnce(&mut BufWriter<File>, &Path) -> Result<()>) -> Result<()> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|f| f.to_str()).unwrap_or("file");
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| -> Result<()> {
        let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        let mut w = BufWriter::with_capacity(1 << 22, file);
        fill(&mut w, &tmp)?;
        let file = w.into_inner().map_err(|e| Error::io(&tmp, e.into_error()))?;
        file.sync_all().map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
        if let Ok(d) = File::open(dir) {
            let _ = d.sync_all();
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Bytes of a sealed file being written: every byte is summed as it goes out.
pub struct Sealer<'a> {
    w: &'a mut BufWriter<File>,
    tmp: &'a Path,
    sum: checksum::Crc32,
}

impl Sealer<'_> {
    /// Writes `bytes` and adds them to the sum.
    pub fn put(&mut self, bytes: &[u8]) -> Result<()> {
        self.sum.update(bytes);
        self.w.write_all(bytes).map_err(|e| Error::io(self.tmp, e))
    }
}

/// [`write_atomically`] for a file in the safetensors layout sealed with a CRC-32
/// (`homnet_core::format::checksum`): writes the header's length and `header` (whose metadata
/// holds the checksum placeholder), then what `body` puts, summing every byte with the digits as
/// zeros, and finally writes the sum over the digits.
pub fn write_sealed(path: &Path, header: &[u8], body: impl FnOnce(&mut Sealer<'_>) -> Result<()>) -> Result<()> {
    let at = 8 + checksum::placeholder_offset(header).expect("the caller put the checksum placeholder in the header");
    write_atomically(path, |w, tmp| {
        let mut s = Sealer { w, tmp, sum: checksum::Crc32::new() };
        s.put(&(header.len() as u64).to_le_bytes())?;
        s.put(header)?;
        body(&mut s)?;
        let digits = checksum::value(s.sum.finish());
        s.w.seek(std::io::SeekFrom::Start(at as u64)).map_err(|e| Error::io(tmp, e))?;
        s.w.write_all(&digits).map_err(|e| Error::io(tmp, e))
    })
}
