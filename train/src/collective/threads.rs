//! Ranks as threads of one process: the reference [`Collective`], with the contract's order
//! of summation, for tests of data-parallel training without `mpirun`.

use super::Collective;
use std::sync::{Arc, Barrier, Mutex};

struct Shared {
    barrier: Barrier,
    f32s: Mutex<Vec<Vec<f32>>>,
    f64s: Mutex<Vec<Vec<f64>>>,
    bytes: Mutex<Vec<u8>>,
}

/// One rank of a world of threads (every rank must call each collective, in the same order).
pub struct ThreadWorld {
    rank: usize,
    size: usize,
    shared: Arc<Shared>,
}

impl ThreadWorld {
    /// The `size` ranks of a new world; hand one to each thread.
    pub fn new(size: usize) -> Vec<ThreadWorld> {
        let shared = Arc::new(Shared {
            barrier: Barrier::new(size.max(1)),
            f32s: Mutex::new(vec![Vec::new(); size]),
            f64s: Mutex::new(vec![Vec::new(); size]),
            bytes: Mutex::new(Vec::new()),
        });
        (0..size).map(|rank| ThreadWorld { rank, size, shared: shared.clone() }).collect()
    }

    fn sum<T: Copy + std::ops::Add<Output = T>>(&self, slots: &Mutex<Vec<Vec<T>>>, v: &mut [T]) {
        slots.lock().unwrap_or_else(|p| p.into_inner())[self.rank] = v.to_vec();
        self.shared.barrier.wait();
        {
            let all = slots.lock().unwrap_or_else(|p| p.into_inner());
            v.copy_from_slice(&all[0]);
            for other in &all[1..] {
                for (a, &b) in v.iter_mut().zip(other) {
                    *a = *a + b;
                }
            }
        }
        self.shared.barrier.wait();
    }
}

impl Collective for ThreadWorld {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }
    fn sum_f32(&self, v: &mut [f32]) {
        self.sum(&self.shared.f32s, v)
    }
    fn sum_f64(&self, v: &mut [f64]) {
        self.sum(&self.shared.f64s, v)
    }
    fn broadcast(&self, bytes: &mut Vec<u8>) {
        if self.rank == 0 {
            *self.shared.bytes.lock().unwrap_or_else(|p| p.into_inner()) = bytes.clone();
        }
        self.shared.barrier.wait();
        if self.rank != 0 {
            *bytes = self.shared.bytes.lock().unwrap_or_else(|p| p.into_inner()).clone();
        }
        self.shared.barrier.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_in_rank_order_and_broadcasts_rank_0() {
        let world = ThreadWorld::new(3);
        let out: Vec<(Vec<f32>, Vec<u8>)> = std::thread::scope(|s| {
            let hs: Vec<_> = world
                .iter()
                .map(|w| {
                    s.spawn(move || {
                        // 1e8 + 1 - 1e8 in f32 depends on the order: rank order gives 0.
                        let mut v = [[1e8f32, 0.0], [1.0, 2.0], [-1e8, 3.0]][w.rank()];
                        w.sum_f32(&mut v);
                        let mut b = vec![w.rank() as u8; w.rank() + 1];
                        w.broadcast(&mut b);
                        (v.to_vec(), b)
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for (v, b) in out {
            assert_eq!(v, [(1e8f32 + 1.0) - 1e8, 5.0]);
            assert_eq!(b, [0u8]);
        }
    }
}
