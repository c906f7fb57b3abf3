//! The container's limits, shared by every reader of homnet files (the allocating reader
//! [`super::safetensors`], the in-place one [`super::scan`] and [`super::checksum`]): a hostile
//! length or count is refused before anything is allocated or walked.

/// Largest header accepted (a hostile length cannot make the reader allocate more).
pub const MAX_HEADER: usize = 1 << 20;
/// Most tensors accepted in one file.
pub const MAX_TENSORS: usize = 4096;
