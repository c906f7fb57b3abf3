//! Parallel loops over disjoint outputs, with or without rayon.
//!
//! The work split is always a function of the problem size alone (fixed chunk lengths), never of
//! the thread count; rayon only decides which thread runs which chunk. Each output element is
//! computed by exactly one chunk in a fixed order, so results are the same bits with 1 or N
//! threads. Without the `rayon` feature the same chunks run in order on the calling thread.

#[cfg(feature = "rayon")]
use rayon::prelude::*;
use std::prelude::v1::*;

/// Runs `f(chunk_index, chunk)` over `data.chunks_mut(chunk_len)`.
pub fn for_each_chunk_mut<T: Send>(data: &mut [T], chunk_len: usize, f: impl Fn(usize, &mut [T]) + Sync + Send) {
    let chunk_len = chunk_len.max(1);
    #[cfg(feature = "rayon")]
    data.par_chunks_mut(chunk_len).enumerate().for_each(|(i, c)| f(i, c));
    #[cfg(not(feature = "rayon"))]
    data.chunks_mut(chunk_len).enumerate().for_each(|(i, c)| f(i, c));
}

/// Like `for_each_chunk_mut`, with a per-worker scratch value made by `init` (reused across the
/// chunks one worker runs; its contents must not influence results).
pub fn for_each_chunk_mut_init<T: Send, S>(
    data: &mut [T],
    chunk_len: usize,
    init: impl Fn() -> S + Sync + Send,
    f: impl Fn(&mut S, usize, &mut [T]) + Sync + Send,
) {
    let chunk_len = chunk_len.max(1);
    #[cfg(feature = "rayon")]
    data.par_chunks_mut(chunk_len).enumerate().for_each_init(init, |s, (i, c)| f(s, i, c));
    #[cfg(not(feature = "rayon"))]
    {
        let mut s = init();
        data.chunks_mut(chunk_len).enumerate().for_each(|(i, c)| f(&mut s, i, c));
    }
}

/// Three slices chunked in lockstep: `f(i, a_chunk, b_chunk, c_chunk)` for chunk lengths `la`,
/// `lb`, `lc`. All must have the same number of chunks.
#[allow(clippy::type_complexity)]
pub fn for_each_chunk_triple_mut<A: Send, B: Send, C: Send>(
    a: &mut [A],
    la: usize,
    b: &mut [B],
    lb: usize,
    c: &mut [C],
    lc: usize,
    f: impl Fn(usize, &mut [A], &mut [B], &mut [C]) + Sync + Send,
) {
    let (la, lb, lc) = (la.max(1), lb.max(1), lc.max(1));
    let n = a.len().div_ceil(la);
    assert!(b.len().div_ceil(lb) == n && c.len().div_ceil(lc) == n, "chunk counts differ");
    #[cfg(feature = "rayon")]
    a.par_chunks_mut(la)
        .zip(b.par_chunks_mut(lb))
        .zip(c.par_chunks_mut(lc))
        .enumerate()
        .for_each(|(i, ((x, y), z))| f(i, x, y, z));
    #[cfg(not(feature = "rayon"))]
    a.chunks_mut(la).zip(b.chunks_mut(lb)).zip(c.chunks_mut(lc)).enumerate().for_each(|(i, ((x, y), z))| f(i, x, y, z));
}

/// Two slices chunked in lockstep: `f(i, a_chunk, b_chunk)` for chunk lengths `la`, `lb`.
/// Both must have the same number of chunks.
pub fn for_each_chunk_pair_mut<A: Send, B: Send>(
    a: &mut [A],
    la: usize,
    b: &mut [B],
    lb: usize,
    f: impl Fn(usize, &mut [A], &mut [B]) + Sync + Send,
) {
    let (la, lb) = (la.max(1), lb.max(1));
    assert_eq!(a.len().div_ceil(la), b.len().div_ceil(lb), "chunk counts differ");
    #[cfg(feature = "rayon")]
    a.par_chunks_mut(la).zip(b.par_chunks_mut(lb)).enumerate().for_each(|(i, (x, y))| f(i, x, y));
    #[cfg(not(feature = "rayon"))]
    a.chunks_mut(la).zip(b.chunks_mut(lb)).enumerate().for_each(|(i, (x, y))| f(i, x, y));
}

/// `(0..n).map(f).collect()`, in parallel; element i is always `f(i)`.
pub fn map_range<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync + Send) -> Vec<T> {
    #[cfg(feature = "rayon")]
    return (0..n).into_par_iter().map(f).collect();
    #[cfg(not(feature = "rayon"))]
    return (0..n).map(f).collect();
}

/// Number of threads the parallel loops may use (1 without rayon).
pub fn threads() -> usize {
    #[cfg(feature = "rayon")]
    return rayon::current_num_threads();
    #[cfg(not(feature = "rayon"))]
    return 1;
}

/// `f(i, chunk, a_slot, b_slot)` over `data.chunks_mut(chunk_len)`, in parallel, each call
/// lent one of the scratch slots `a.chunks_mut(la)` / `b.chunks_mut(lb)` (slot s of both) that
/// no other running call holds; chunks are spread by work stealing, so a slowed thread holds up
/// only the chunk it runs. Needs at least as many slots as the pool has threads (else some
/// calls wait for a slot; at most 64 slots are used); the slots' contents must not influence
/// results. `f` must not start parallel work of its own: a thread waiting inside it could take
/// another chunk and wait for a slot it holds itself (no engine kernel does).
#[cfg(feature = "rayon")]
pub fn for_each_chunk_with_slots<T: Send, A: Send, B: Send>(
    data: &mut [T],
    chunk_len: usize,
    a: &mut [A],
    la: usize,
    b: &mut [B],
    lb: usize,
    f: impl Fn(usize, &mut [T], &mut [A], &mut [B]) + Sync + Send,
) {
    use core::sync::atomic::{AtomicBool, Ordering};
    let (la, lb) = (la.max(1), lb.max(1));
    const MAX_SLOTS: usize = 64;
    let slots = (a.len() / la).min(b.len() / lb).min(MAX_SLOTS);
    assert!(slots >= 1, "for_each_chunk_with_slots: no scratch slot");
    // On the stack: the forward pass asks for no memory.
    let busy: [AtomicBool; MAX_SLOTS] = core::array::from_fn(|_| AtomicBool::new(false));
    /// The slots' base pointers, shared by the calls (each slot used by one call at a time).
    struct Bases<A, B>(*mut A, *mut B);
    // SAFETY: the pointers are only dereferenced for a slot its call has claimed in `busy`.
    unsafe impl<A: Send, B: Send> Sync for Bases<A, B> {}
    let bases = Bases(a.as_mut_ptr(), b.as_mut_ptr());
    let bases = &bases;
    data.par_chunks_mut(chunk_len.max(1)).enumerate().for_each(|(i, c)| {
        let start = rayon::current_thread_index().unwrap_or(0) % slots;
        let s = loop {
            if let Some(s) = (0..slots)
                .map(|k| (start + k) % slots)
                .find(|&s| busy[s].compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed).is_ok())
            {
                break s;
            }
            core::hint::spin_loop();
        };
        // SAFETY: slot s (la elements of `a` from s la, lb of `b` from s lb, inside both slices as
        // s < slots) is claimed by this call alone until it is released below.
        let (sa, sb) = unsafe {
            (
                core::slice::from_raw_parts_mut(bases.0.add(s * la), la),
                core::slice::from_raw_parts_mut(bases.1.add(s * lb), lb),
            )
        };
        f(i, c, sa, sb);
        busy[s].store(false, Ordering::Release);
    });
}
