//! Ranks as MPI processes (`mpirun -np N homnet train ...`; Open MPI through rsmpi).
//!
//! The sum runs as a pipelined chain, in chunks: rank r receives the running sum of ranks
//! 0..r from rank r - 1, adds its own vector and passes it on to rank r + 1; the last rank then
//! broadcasts the total. That is the contract's rank order, whatever the timing of the messages
//! (`MPI_Allreduce` does not promise an order). Each rank sends the vector once and receives it
//! about twice (chain and broadcast); the chain's latency is N - 1 hops plus the chunks in flight.

use super::Collective;
use mpi::topology::{Communicator, SimpleCommunicator};
use mpi::traits::{Destination, Equivalence, Root, Source};

/// Elements per message of the chain (256 KiB of f32).
const CHUNK: usize = 1 << 16;

/// This process's view of `MPI_COMM_WORLD` (keep the universe alive while it is used).
pub struct MpiWorld {
    world: SimpleCommunicator,
}

// SAFETY: homnet calls MPI from the thread that initialised it only (the trainer's main
// thread; rayon's workers never touch the communicator), so the funneled threading level holds.
unsafe impl Send for MpiWorld {}
unsafe impl Sync for MpiWorld {}

impl MpiWorld {
    /// The world communicator of an initialised universe.
    pub fn new(universe: &mpi::environment::Universe) -> MpiWorld {
        MpiWorld { world: universe.world() }
    }

    /// Ends the whole job with `code` (every rank), after the caller printed why.
    pub fn abort(&self, code: i32) -> ! {
        self.world.abort(code)
    }

    fn chain_sum<T: Equivalence + Copy + Default + std::ops::Add<Output = T>>(&self, v: &mut [T]) {
        let (r, n) = (self.world.rank() as usize, self.world.size() as usize);
        if n <= 1 {
            return;
        }
        let mut buf = vec![T::default(); CHUNK.min(v.len())];
        for chunk in v.chunks_mut(CHUNK) {
            if r > 0 {
                let got = &mut buf[..chunk.len()];
                self.world.process_at_rank(r as i32 - 1).receive_into(got);
                for (a, &b) in chunk.iter_mut().zip(got.iter()) {
                    *a = b + *a;
                }
            }
            if r + 1 < n {
                self.world.process_at_rank(r as i32 + 1).send(&*chunk);
            }
        }
        self.world.process_at_rank(n as i32 - 1).broadcast_into(v);
    }
}

impl Collective for MpiWorld {
    fn rank(&self) -> usize {
        self.world.rank() as usize
    }
    fn size(&self) -> usize {
        self.world.size() as usize
    }
    fn sum_f32(&self, v: &mut [f32]) {
        self.chain_sum(v)
    }
    fn sum_f64(&self, v: &mut [f64]) {
        self.chain_sum(v)
    }
    fn broadcast(&self, bytes: &mut Vec<u8>) {
        let root = self.world.process_at_rank(0);
        let mut len = bytes.len() as u64;
        root.broadcast_into(&mut len);
        bytes.resize(len as usize, 0);
        root.broadcast_into(&mut bytes[..]);
    }
}
