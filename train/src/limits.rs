//! Every limit on outside input, in one place, so a hostile file cannot make homnet allocate
//! unbounded memory. Each is checked before the allocation it guards.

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
