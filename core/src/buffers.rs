//! A process-wide cache of large f32 buffers (std builds only).
//!
//! Training allocates and frees the same few hundred-megabyte activations every step. Returned
//! to the OS, each one page-faults again on its next first touch, which costs more than the
//! arithmetic of a ReLU on the same data. Buffers of at least `MIN_POOLED` floats are kept here
//! when dropped and handed out again to requests of a similar size, up to `LIMIT_BYTES` in all.
//!
//! The cache never changes a result: `take_zeroed` zeroes what it hands out, and `take_scratch`
//! is only used where the caller overwrites every element (the kernels' tests start their
//! outputs poisoned with NaN to prove that). Without std this module allocates directly.

use std::prelude::v1::*;

/// Buffers smaller than this (in floats) are not pooled: the allocator handles them well.
pub const MIN_POOLED: usize = 1 << 18;
/// Most bytes the cache holds at once; beyond that, dropped buffers go back to the allocator.
pub const LIMIT_BYTES: usize = 8 << 30;

#[cfg(feature = "std")]
mod imp {
    use std::prelude::v1::*;
    use std::sync::Mutex;

    pub struct Cache {
        pub bufs: Vec<Vec<f32>>,
        pub bytes: usize,
    }

    pub static CACHE: Mutex<Cache> = Mutex::new(Cache { bufs: Vec::new(), bytes: 0 });

    pub fn take(len: usize) -> Option<Vec<f32>> {
        let mut c = CACHE.lock().ok()?;
        // Best fit among buffers with capacity in [len, len + len/4].
        let mut best: Option<(usize, usize)> = None;
        for (i, b) in c.bufs.iter().enumerate() {
            let cap = b.capacity();
            if cap >= len && cap <= len + len / 4 && best.is_none_or(|(_, bc)| cap < bc) {
                best = Some((i, cap));
            }
        }
        let (i, cap) = best?;
        c.bytes -= cap * 4;
        Some(c.bufs.swap_remove(i))
    }

    pub fn give(v: Vec<f32>) {
        let cap = v.capacity();
        if let Ok(mut c) = CACHE.lock() {
            if c.bytes + cap * 4 <= super::LIMIT_BYTES {
                c.bytes += cap * 4;
                c.bufs.push(v);
            }
        }
    }
}

/// A buffer of `len` zeros.
pub fn take_zeroed(len: usize) -> Vec<f32> {
    #[cfg(feature = "std")]
    if len >= MIN_POOLED {
        if let Some(mut v) = imp::take(len) {
            v.clear();
            v.resize(len, 0.0);
            return v;
        }
    }
    vec![0.0; len]
}

/// A buffer of `len` floats with unspecified (but initialised) contents, for callers that
/// overwrite every element.
pub fn take_scratch(len: usize) -> Vec<f32> {
    #[cfg(feature = "std")]
    if len >= MIN_POOLED {
        if let Some(mut v) = imp::take(len) {
            if v.len() > len {
                v.truncate(len);
            } else {
                v.resize(len, 0.0);
            }
            return v;
        }
    }
    vec![0.0; len]
}

/// Returns a buffer to the cache (or frees it).
pub fn give(v: Vec<f32>) {
    #[cfg(feature = "std")]
    if v.capacity() >= MIN_POOLED {
        imp::give(v);
        return;
    }
    drop(v);
}

/// A pooled scratch buffer that returns itself to the cache when dropped.
pub struct Scratch(Vec<f32>);

impl Scratch {
    /// A buffer of `len` floats from the cache (contents unspecified but initialised).
    pub fn new(len: usize) -> Scratch {
        Scratch(take_scratch(len))
    }
}

impl core::ops::Deref for Scratch {
    type Target = Vec<f32>;
    fn deref(&self) -> &Vec<f32> {
        &self.0
    }
}

impl core::ops::DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut Vec<f32> {
        &mut self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        give(core::mem::take(&mut self.0));
    }
}
