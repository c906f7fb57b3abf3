//! Choosing between two kernels that give the same bits, by timing them on the first calls of
//! each shape in the process (std builds): calls of a shape alternate between the two until
//! each has run [`TIMED_CALLS`] times (every call computes its outputs once, on one of them, so
//! the timing costs nothing but the slower kernel's share), each kernel's least time per
//! column is kept, and from then on the faster one runs. A [`Table`] is a fixed set of atomics,
//! so that no call allocates (the planned engines' promise); shapes beyond its [`SLOTS`] get
//! `None` from [`Table::run`] and the caller runs its static choice.
//!
//! With `HOMNET_KERNEL_CHOICE=static` ([`static_choice`], read once per process) a table times
//! nothing and [`Table::run`] returns None, so the caller keeps its static kernel, as builds
//! without std always do.

use core::sync::atomic::{AtomicU32, AtomicU64, AtomicU8, Ordering};
use std::time::Instant;

/// Timed calls per kernel before the choice is made.
pub const TIMED_CALLS: u32 = 8;
/// Shapes a table remembers.
pub const SLOTS: usize = 64;

/// True when the environment asks for the static kernel choice (`HOMNET_KERNEL_CHOICE=static`),
/// read on the first call and kept.
pub fn static_choice() -> bool {
    static CACHE: AtomicU8 = AtomicU8::new(0); // 0 unknown, 1 no, 2 yes
    match CACHE.load(Ordering::Relaxed) {
        1 => false,
        2 => true,
        _ => {
            let yes = super::simd::env_is(c"HOMNET_KERNEL_CHOICE", "static");
            CACHE.store(if yes { 2 } else { 1 }, Ordering::Relaxed);
            yes
        }
    }
}

/// A dot kernel's shape as a table key: (rows, k_pad), never 0 for a real shape.
fn shape_key(rows: usize, k_pad: usize) -> u64 {
    ((rows as u64) << 32) | k_pad as u64
}

/// One kernel pair's choices, per (rows, k_pad) shape.
pub struct Table {
    keys: [AtomicU64; SLOTS],
    /// 0 undecided, 1 the first kernel, 2 the second.
    kinds: [AtomicU8; SLOTS],
    calls: [AtomicU32; SLOTS],
    /// Per slot, each kernel's least picoseconds per column so far.
    best: [[AtomicU64; 2]; SLOTS],
}

impl Default for Table {
    fn default() -> Self {
        Table::new()
    }
}

impl Table {
    /// An empty table (for a `static`).
    pub const fn new() -> Table {
        Table {
            keys: [const { AtomicU64::new(0) }; SLOTS],
            kinds: [const { AtomicU8::new(0) }; SLOTS],
            calls: [const { AtomicU32::new(0) }; SLOTS],
            best: [const { [AtomicU64::new(u64::MAX), AtomicU64::new(u64::MAX)] }; SLOTS],
        }
    }

    /// The slot of a key, claiming a free one if it has none; None when the table is full.
    /// Occupied slots are only read (a failed compare-exchange would still take their cache
    /// line from the other cores on every call).
    fn slot(&self, key: u64) -> Option<usize> {
        for (i, s) in self.keys.iter().enumerate() {
            match s.load(Ordering::Acquire) {
                held if held == key => return Some(i),
                0 => match s.compare_exchange(0, key, Ordering::AcqRel, Ordering::Acquire) {
                    Ok(_) => return Some(i),
                    Err(held) if held == key => return Some(i),
                    Err(_) => {}
                },
                _ => {}
            }
        }
        None
    }

    /// The kernel chosen for shape (rows, k_pad) (0 or 1), once it has been timed.
    pub fn chosen(&self, rows: usize, k_pad: usize) -> Option<usize> {
        let key = shape_key(rows, k_pad);
        let i = self.keys.iter().position(|s| s.load(Ordering::Acquire) == key)?;
        match self.kinds[i].load(Ordering::Acquire) {
            0 => None,
            k => Some(k as usize - 1),
        }
    }

    /// Every shape chosen so far, with its kernel: (rows, k_pad, 0 or 1).
    pub fn entries(&self) -> impl Iterator<Item = (usize, usize, usize)> + '_ {
        self.keys.iter().zip(&self.kinds).filter_map(|(k, c)| match c.load(Ordering::Acquire) {
            0 => None,
            c => {
                let k = k.load(Ordering::Acquire);
                Some(((k >> 32) as usize, (k & 0xffff_ffff) as usize, c as usize - 1))
            }
        })
    }

    /// Runs `kernel(0)` or `kernel(1)` once for a call of shape (rows, k_pad) over `cols`
    /// columns: the chosen one, or while the shape is being timed the next in turn (timed).
    /// None (nothing run) with `HOMNET_KERNEL_CHOICE=static` or when the table is full: the
    /// caller runs its static choice.
    pub fn run(&self, (rows, k_pad): (usize, usize), cols: usize, mut kernel: impl FnMut(usize)) -> Option<()> {
        if static_choice() {
            return None;
        }
        let i = self.slot(shape_key(rows, k_pad))?;
        match self.kinds[i].load(Ordering::Acquire) {
            0 => {}
            k => {
                kernel(k as usize - 1);
                return Some(());
            }
        }
        let n = self.calls[i].fetch_add(1, Ordering::AcqRel);
        let which = (n % 2) as usize;
        let t = Instant::now();
        kernel(which);
        let per_col = (t.elapsed().as_nanos() as u64).saturating_mul(1000) / cols.max(1) as u64;
        self.best[i][which].fetch_min(per_col, Ordering::AcqRel);
        if n + 1 == 2 * TIMED_CALLS {
            let (a, b) = (self.best[i][0].load(Ordering::Acquire), self.best[i][1].load(Ordering::Acquire));
            self.kinds[i].store(if b < a { 2 } else { 1 }, Ordering::Release);
        }
        Some(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::prelude::v1::*;

    /// A shape's first 2 x TIMED_CALLS calls alternate between the kernels; then the one with
    /// the least time per column runs every call; another key is timed on its own.
    #[test]
    fn calls_alternate_until_the_faster_kernel_is_kept() {
        let t = Table::new();
        let mut ran = Vec::new();
        for _ in 0..2 * TIMED_CALLS {
            assert_eq!(t.chosen(7, 8), None);
            t.run((7, 8), 1, |k| {
                ran.push(k);
                // Kernel 1 is slower by far.
                if k == 1 {
                    std::thread::sleep(std::time::Duration::from_millis(2));
                }
            })
            .unwrap();
        }
        assert_eq!(ran, (0..2 * TIMED_CALLS as usize).map(|n| n % 2).collect::<Vec<_>>());
        assert_eq!(t.chosen(7, 8), Some(0));
        let mut after = Vec::new();
        for _ in 0..5 {
            t.run((7, 8), 1, |k| after.push(k)).unwrap();
        }
        assert_eq!(after, vec![0; 5]);
        assert_eq!(t.chosen(8, 8), None);
        assert_eq!(t.entries().collect::<Vec<_>>(), vec![(7, 8, 0)]);
    }

    /// A full table runs nothing and says so.
    #[test]
    fn a_full_table_leaves_the_call_to_the_caller() {
        let t = Table::new();
        for rows in 1..=SLOTS {
            t.run((rows, 8), 1, |_| {}).unwrap();
        }
        let mut ran = false;
        assert!(t.run((SLOTS + 1, 8), 1, |_| ran = true).is_none());
        assert!(!ran);
    }
}
