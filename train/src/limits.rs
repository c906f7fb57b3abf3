//! Every limit on outside input, in one place, so a hostile file cannot make homnet allocate
//! unbounded memory. Each is checked before the allocation it guards. The no_std core enforces
//! its own (re-exported here so this stays the one list): the safetensors header and tensor
//! count of its reader, and the element count of a tensor. `tests/tests/limits.rs` tries each.

/// Largest width or height of an image homnet decodes (pixels). Checked from the file header,
/// before decoding.
pub const MAX_IMAGE_SIDE: u32 = 16_384;
/// Largest image file homnet reads (bytes).
pub const MAX_IMAGE_FILE_BYTES: u64 = 256 << 20;
/// Largest number of pixels of a decoded image (width * height).
pub const MAX_IMAGE_PIXELS: u64 = 64 * 1024 * 1024;
/// Largest allocation the image decoder may make for one image (bytes).
pub const MAX_DECODE_BYTES: u64 = 1 << 30;
/// Largest JSON header of a safetensors file homnet reads (bytes).
pub const MAX_HEADER_BYTES: u64 = 16 << 20;
/// Largest data-set file homnet reads (bytes).
pub const MAX_DATASET_BYTES: u64 = 16 << 30;
/// Largest number of pairs `homnet generate` writes into one file.
pub const MAX_PAIRS: usize = 10_000_000;
/// Largest ground-truth homography file (`--gt`, `H1toNp`): nine numbers (bytes).
pub const MAX_HOMOGRAPHY_FILE_BYTES: u64 = 4096;
/// Largest weights file (f32 or int8) homnet reads (bytes): the paper's f32 model is 137 MB.
pub const MAX_WEIGHTS_BYTES: u64 = 2 << 30;

pub use homnet_core::format::safetensors::{MAX_HEADER as MAX_CORE_HEADER_BYTES, MAX_TENSORS as MAX_CORE_TENSORS};
pub use homnet_core::tensor::MAX_ELEMENTS as MAX_TENSOR_ELEMENTS;

/// Reads a whole file if it is at most `limit` bytes (checked before reading).
pub fn read_limited(path: &std::path::Path, limit: u64) -> crate::error::Result<Vec<u8>> {
    let len = std::fs::metadata(path).map_err(|e| crate::error::Error::io(path, e))?.len();
    if len > limit {
        return Err(crate::error::Error::Dataset {
            path: path.into(),
            detail: format!("file is {len} bytes, above the limit of {limit}"),
        });
    }
    std::fs::read(path).map_err(|e| crate::error::Error::io(path, e))
}
