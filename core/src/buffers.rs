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
/// A cached buffer that no request has taken within this many cache operations (takes and
/// gives) is freed. A training step's buffers come back within one step (at most a few hundred
/// operations even for the paper preset), so they stay; a buffer that nothing of its size ever
/// asks for again (a tensor built from a plain `Vec`, such as a batch's input) would otherwise
/// sit in the cache until `LIMIT_BYTES`: gigabytes of idle memory on a long run.
pub const MAX_IDLE_OPS: u64 = 1024;

/// The cache's bookkeeping, without the lock: best-fit reuse, idle eviction, the byte limit.
#[derive(Debug)]
pub struct Cache {
    /// Each buffer with the operation count at which it was given.
    bufs: Vec<(Vec<f32>, u64)>,
    /// Bytes held (capacities).
    bytes: usize,
    /// Operations so far.
    clock: u64,
    /// Most bytes held at once.
    limit: usize,
}

impl Default for Cache {
    fn default() -> Cache {
        Cache::new()
    }
}

impl Cache {
    /// An empty cache holding at most `LIMIT_BYTES`.
    pub const fn new() -> Cache {
        Cache::with_limit(LIMIT_BYTES)
    }

    /// An empty cache holding at most `limit` bytes.
    pub const fn with_limit(limit: usize) -> Cache {
        Cache { bufs: Vec::new(), bytes: 0, clock: 0, limit }
    }

    /// Bytes held now.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// Takes and gives so far.
    pub fn ops(&self) -> u64 {
        self.clock
    }

    /// Buffers held now.
    pub fn len(&self) -> usize {
        self.bufs.len()
    }

    /// True if nothing is held.
    pub fn is_empty(&self) -> bool {
        self.bufs.is_empty()
    }

    /// The best-fitting buffer with capacity in [len, len + len/4], if one is held.
    pub fn take(&mut self, len: usize) -> Option<Vec<f32>> {
        self.clock += 1;
        let mut best: Option<(usize, usize)> = None;
        for (i, (b, _)) in self.bufs.iter().enumerate() {
            let cap = b.capacity();
            if cap >= len && cap <= len + len / 4 && best.is_none_or(|(_, bc)| cap < bc) {
                best = Some((i, cap));
            }
        }
        let (i, cap) = best?;
        self.bytes -= cap * 4;
        Some(self.bufs.swap_remove(i).0)
    }

    /// Keeps `v` (or frees it if the cache is full), and frees what has been idle too long.
    pub fn give(&mut self, v: Vec<f32>) {
        self.clock += 1;
        let now = self.clock;
        let mut freed = 0;
        self.bufs.retain(|(b, at)| {
            let keep = now - at <= MAX_IDLE_OPS;
            if !keep {
                freed += b.capacity() * 4;
            }
            keep
        });
        self.bytes -= freed;
        let cap = v.capacity();
        if self.bytes + cap * 4 <= self.limit {
            self.bytes += cap * 4;
            self.bufs.push((v, now));
        }
    }
}

#[cfg(feature = "std")]
mod imp {
    use super::Cache;
    use std::prelude::v1::*;
    use std::sync::Mutex;

    pub static CACHE: Mutex<Cache> = Mutex::new(Cache::new());

    pub fn take(len: usize) -> Option<Vec<f32>> {
        CACHE.lock().ok()?.take(len)
    }

    pub fn give(v: Vec<f32>) {
        if let Ok(mut c) = CACHE.lock() {
            c.give(v);
        }
    }
}

/// Takes and gives the process-wide cache has served so far (0 without std).
pub fn cache_ops() -> u64 {
    #[cfg(feature = "std")]
    {
        imp::CACHE.lock().map(|c| c.ops()).unwrap_or(0)
    }
    #[cfg(not(feature = "std"))]
    {
        0
    }
}

/// Bytes the process-wide cache holds now (0 without std).
pub fn cached_bytes() -> usize {
    #[cfg(feature = "std")]
    {
        imp::CACHE.lock().map(|c| c.bytes()).unwrap_or(0)
    }
    #[cfg(not(feature = "std"))]
    {
        0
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_buffer_given_back_is_reused_by_a_similar_request() {
        let mut c = Cache::new();
        c.give(Vec::with_capacity(1000));
        assert_eq!((c.len(), c.bytes()), (1, 4000));
        assert!(c.take(1300).is_none(), "too small");
        assert!(c.take(700).is_none(), "more than a quarter too big");
        let v = c.take(900).expect("within [900, 1125]");
        assert_eq!(v.capacity(), 1000);
        assert!(c.is_empty() && c.bytes() == 0);
    }

    #[test]
    fn the_best_fit_is_taken() {
        let mut c = Cache::new();
        for cap in [1200, 1000, 1100] {
            c.give(Vec::with_capacity(cap));
        }
        assert_eq!(c.take(1000).unwrap().capacity(), 1000);
        assert_eq!(c.take(1000).unwrap().capacity(), 1100);
        assert_eq!(c.bytes(), 4800);
    }

    /// Buffers that no request ever takes (a tensor built from a plain Vec every step) are
    /// freed once idle for MAX_IDLE_OPS operations, so the cache stays bounded, while a buffer
    /// that a request takes back every step stays cached.
    #[test]
    fn buffers_nobody_takes_are_freed_and_the_cache_stays_bounded() {
        let mut c = Cache::new();
        let mut reused = Vec::with_capacity(5000);
        for step in 0..20_000u64 {
            c.give(Vec::with_capacity(1000 + (step % 7) as usize)); // never asked for again
            c.give(reused);
            reused = c.take(5000).expect("the step's own buffer comes back");
            assert!(c.len() as u64 <= MAX_IDLE_OPS / 3 + 2, "step {step}: {} buffers held", c.len());
        }
        assert_eq!(reused.capacity(), 5000);
        // Idle long enough, everything goes.
        for _ in 0..MAX_IDLE_OPS + 1 {
            c.take(1);
        }
        c.give(Vec::with_capacity(10));
        assert_eq!(c.len(), 1);
    }

    #[test]
    fn the_byte_limit_holds() {
        let mut c = Cache::with_limit(1000);
        c.give(Vec::with_capacity(200));
        c.give(Vec::with_capacity(100));
        assert_eq!((c.len(), c.bytes()), (1, 800), "the second would pass 1000 bytes");
    }
}
