//! What data-parallel training needs from the processes that share it: a rank, a size, a sum
//! over every rank in a fixed order, and rank 0's bytes on every rank.
//!
//! The order of the sum is part of the contract, so that a run's bits depend on its number of
//! ranks and nothing else (not on message timing): every implementation adds rank by rank,
//! `((v0 + v1) + v2) + ...`, and leaves the same bits on every rank. Two implementations:
//! [`threads::ThreadWorld`] (ranks as threads of one process, for tests and as the reference) and
//! `mpi::MpiWorld` (feature `mpi`: processes under `mpirun`, a pipelined chain then a broadcast).

pub mod threads;

#[cfg(feature = "mpi")]
pub mod mpi;

use homnet_core::ops::batchnorm::BatchShares;
use std::cell::Cell;

/// The processes of a data-parallel run, seen from one of them.
pub trait Collective: Send + Sync {
    /// This process's rank, 0-based.
    fn rank(&self) -> usize;
    /// Number of ranks.
    fn size(&self) -> usize;
    /// Replaces `v` by its sum over every rank, `((v0 + v1) + v2) + ...`, the same on all ranks.
    fn sum_f32(&self, v: &mut [f32]);
    /// [`Collective::sum_f32`] in f64.
    fn sum_f64(&self, v: &mut [f64]);
    /// Replaces `bytes` by rank 0's on every rank.
    fn broadcast(&self, bytes: &mut Vec<u8>);
}

/// Batch norm over a batch split across ranks: its per-channel sums go through the collective
/// (counted: seconds spent and bytes contributed).
pub struct RankShares<'a> {
    world: &'a dyn Collective,
    /// Seconds inside the sums so far.
    pub seconds: Cell<f64>,
    /// Bytes contributed so far.
    pub bytes: Cell<u64>,
}

impl<'a> RankShares<'a> {
    /// Batch-norm sums over `world`'s ranks.
    pub fn new(world: &'a dyn Collective) -> RankShares<'a> {
        RankShares { world, seconds: Cell::new(0.0), bytes: Cell::new(0) }
    }
}

impl BatchShares for RankShares<'_> {
    fn sum(&self, values: &mut [f64]) {
        let t = std::time::Instant::now();
        self.world.sum_f64(values);
        self.seconds.set(self.seconds.get() + t.elapsed().as_secs_f64());
        self.bytes.set(self.bytes.get() + values.len() as u64 * 8);
    }
}

/// Rank 0's value of a text on every rank, and whether this rank's differs.
pub fn agree(world: &dyn Collective, mine: &str) -> (String, bool) {
    let mut bytes = mine.as_bytes().to_vec();
    world.broadcast(&mut bytes);
    let theirs = String::from_utf8_lossy(&bytes).into_owned();
    let differs = theirs != mine;
    (theirs, differs)
}

/// The ranks for which `flag` is true, known to every rank.
pub fn ranks_where(world: &dyn Collective, flag: bool) -> Vec<usize> {
    let mut v = vec![0.0f64; world.size()];
    v[world.rank()] = if flag { 1.0 } else { 0.0 };
    world.sum_f64(&mut v);
    v.iter().enumerate().filter(|(_, &x)| x > 0.0).map(|(r, _)| r).collect()
}
