//! The one NHWC convolution driver, shared by both forward engines and every engine kernel: a
//! 3x3 same conv (+ 2x2 max pool) two output rows at a time, so the column buffer holds two rows
//! of pixels and pooling happens as soon as its two input rows exist (the plan sizes `cols` and
//! `rows` for that). The precision-specific part, dot products plus epilogue for a batch of
//! pixels, is the caller's closure; the engines split it over threads in chunks of
//! `PAR_PIXELS` pixels. Kernels that read the input themselves use `conv_layer_by_rows`;
//! Winograd, whose outputs come as 2x2 tiles, ends each tile row with `store_tile_row`.

use super::ConvGeom;
#[cfg(feature = "rayon")]
use crate::kernels::par;

/// Pixels per parallel work item: a function of the problem only, never of the thread count
/// (and every output is computed the same way whichever thread runs it).
pub(crate) const PAR_PIXELS: usize = 32;

/// Multiply-adds below which a pair of rows runs in order on the calling thread. Chosen so that
/// compact's convs 2-8 run in order (its batch-1 int8 inference was slower on 2 threads than on 1
/// with every row pair forked) and paper's in parallel; not a measured cost of waking a thread.
/// A function of the layer's shape only; the int8 sums are exact in any order anyway.
pub(crate) const PAR_MIN_MACS: usize = 8 << 20;

/// Output rows per parallel work item of a linear layer (one column).
pub(crate) const PAR_ROWS: usize = 64;

/// Whether the fast kernels may spread over threads: only when called from inside a rayon pool
/// (`pool.install(..)`, a parallel iterator). Called from any other thread they run in order
/// on it, so the forward pass never hands a job to rayon's injector queue, which allocates a
/// block now and then; inside a pool, work-stealing from the workers' own deques does not.
#[cfg(feature = "rayon")]
fn in_thread_pool() -> bool {
    rayon::current_thread_index().is_some()
}

/// `f(i, chunk)` over `data.chunks_mut(len)`: in parallel inside a rayon pool, else in order.
pub(crate) fn chunks<T: Send>(data: &mut [T], len: usize, f: impl Fn(usize, &mut [T]) + Sync + Send) {
    #[cfg(feature = "rayon")]
    if in_thread_pool() {
        return par::for_each_chunk_mut(data, len, f);
    }
    data.chunks_mut(len.max(1)).enumerate().for_each(|(i, c)| f(i, c));
}

/// `f(i, a_chunk, b_chunk)` over two slices chunked in lockstep, like [`chunks`].
pub(crate) fn chunk_pairs<A: Send, B: Send>(
    a: &mut [A],
    la: usize,
    b: &mut [B],
    lb: usize,
    f: impl Fn(usize, &mut [A], &mut [B]) + Sync + Send,
) {
    #[cfg(feature = "rayon")]
    if in_thread_pool() {
        return par::for_each_chunk_pair_mut(a, la, b, lb, f);
    }
    a.chunks_mut(la.max(1)).zip(b.chunks_mut(lb.max(1))).enumerate().for_each(|(i, (x, y))| f(i, x, y));
}

/// `f(i, a_chunk, b_chunk, c_chunk)` over three slices chunked in lockstep, like [`chunks`];
/// in order on the calling thread unless `parallel`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn chunk_triples<A: Send, B: Send, C: Send>(
    parallel: bool,
    a: &mut [A],
    la: usize,
    b: &mut [B],
    lb: usize,
    c: &mut [C],
    lc: usize,
    f: impl Fn(usize, &mut [A], &mut [B], &mut [C]) + Sync + Send,
) {
    #[cfg(feature = "rayon")]
    if parallel && in_thread_pool() {
        return par::for_each_chunk_triple_mut(a, la, b, lb, c, lc, f);
    }
    let _ = parallel;
    a.chunks_mut(la.max(1))
        .zip(b.chunks_mut(lb.max(1)))
        .zip(c.chunks_mut(lc.max(1)))
        .enumerate()
        .for_each(|(i, ((x, y), z))| f(i, x, y, z));
}

/// Runs one conv layer from `src` to `dst`. `compute(cols, pixels, out)` must fill
/// `out` ([pixels][cout]) from the im2col rows `cols` ([pixels][k_pad]).
pub(crate) fn conv_layer<T: Copy + Default + PartialOrd>(
    g: &ConvGeom,
    src: &[T],
    dst: &mut [T],
    cols: &mut [T],
    rows: &mut [T],
    mut compute: impl FnMut(&[T], usize, &mut [T]),
) {
    conv_layer_by_rows(g, dst, rows, |y0, n, out| {
        im2col_rows(src, g, y0, n, cols);
        compute(&cols[..n * g.side * g.k_pad], n * g.side, out)
    })
}

/// The int8 driver for an epilogue that is monotone non-decreasing in the sum (bias, a
/// non-negative requantisation multiplier, ReLU, the clamp: `finish` must be): then the max of
/// four requantised sums is the requantised max of the four sums, so the 2x2 pool runs on the
/// int32 sums and `finish` sees a quarter of them. Same bits as [`conv_layer`] with the
/// epilogue inside `compute`, for a quarter of the epilogue's work on pooled layers.
///
/// A pair of output rows y0, y0 + 1 is one work item: with `im2col`, its im2col rows go into a
/// `cols` slot (`2 side k_pad` long) first; `sums(cols, first, count, acc)` fills an `acc` slot
/// (`2 side cout` long) with the sums of its `count` pixels from image pixel `first` (`cols`
/// their im2col rows, or empty without `im2col`, for kernels that read `src` themselves); the
/// sums are pooled where the layer pools and `finish(sums, out)` writes their int8 outputs
/// into `dst`. The layer is one parallel region: where `cols` and `acc` hold a slot per thread,
/// its row pairs are spread over the threads by work stealing, each lent a free slot
/// ([`par::for_each_chunk_with_slots`]); with fewer slots they split into one contiguous run per
/// slot. Layers whose row pair has fewer than `min_parallel_macs`
/// multiply-adds run in order on the calling thread ([`PAR_MIN_MACS`] in the engine). Which
/// worker computes a row pair never changes its bits.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv_layer_pool_first(
    g: &ConvGeom,
    src: &[i8],
    dst: &mut [i8],
    cols: &mut [i8],
    acc: &mut [i32],
    im2col: bool,
    min_parallel_macs: usize,
    sums: impl Fn(&[i8], usize, usize, &mut [i32]) + Sync + Send,
    finish: impl Fn(&[i32], &mut [i8]) + Sync + Send,
) {
    let (s, co, kp) = (g.side, g.cout, g.k_pad);
    // Slot lengths (a kernel that reads its input in place needs no `cols`: slots of 1).
    let (cols_slot, acc_slot) = (if im2col { 2 * s * kp } else { 1 }, 2 * s * co);
    let (out_per_pair, out_len) = out_rows(g);
    let pair = |y0: usize, c: &mut [i8], a: &mut [i32], o: &mut [i8]| {
        let n = (s - y0).min(2);
        if im2col {
            im2col_rows(src, g, y0, n, c);
        }
        let rows: &[i8] = if im2col { &c[..n * s * kp] } else { &[] };
        let a = &mut a[..n * s * co];
        sums(rows, y0 * s, n * s, a);
        if g.pool {
            // In place: window w's max goes to pixel w, at or below its first input (2 w).
            let (a0, a1) = a.split_at_mut(s * co);
            for w in 0..s / 2 {
                let (p10, p11) = (&a1[2 * w * co..][..co], &a1[(2 * w + 1) * co..][..co]);
                let (lo, hi) = a0.split_at_mut(2 * w * co);
                let (first, rest) = hi.split_at_mut(co);
                if w == 0 {
                    max_in_place(first, &rest[..co], p10, p11);
                } else {
                    max4_into(&mut lo[w * co..][..co], first, &rest[..co], p10, p11);
                }
            }
            finish(&a0[..(s / 2) * co], o);
        } else {
            finish(a, o);
        }
    };
    let parallel = s * s * co * kp >= min_parallel_macs;
    for_each_row_pair(&mut dst[..out_len], out_per_pair, cols, cols_slot, acc, acc_slot, parallel, pair);
}

/// A conv layer's output elements per row pair (a pooled layer's output row is one row pair)
/// and in all (an odd last row of an unpooled layer is a pair of its own, shorter).
fn out_rows(g: &ConvGeom) -> (usize, usize) {
    let (s, co) = (g.side, g.cout);
    if g.pool {
        ((s / 2) * co, (s / 2) * (s / 2) * co)
    } else {
        (2 * s * co, s * s * co)
    }
}

/// `pair(y0, a_slot, b_slot, out)` for every pair of output rows of a layer, `out` its part of
/// `dst` (chunks of `out_per_pair`), with scratch slots `a.chunks_mut(la)`, `b.chunks_mut(lb)`:
/// in order with slot 0 unless `parallel`; in parallel, where there is a slot per thread, row
/// pairs spread by work stealing ([`par::for_each_chunk_with_slots`]), else one contiguous run
/// of row pairs per slot.
#[allow(clippy::too_many_arguments)]
fn for_each_row_pair<T: Send, A: Send, B: Send>(
    dst: &mut [T],
    out_per_pair: usize,
    a: &mut [A],
    la: usize,
    b: &mut [B],
    lb: usize,
    parallel: bool,
    pair: impl Fn(usize, &mut [A], &mut [B], &mut [T]) + Sync + Send,
) {
    let slots = (a.len() / la).min(b.len() / lb);
    assert!(slots >= 1, "the plan holds one row pair's scratch");
    let pairs = dst.len().div_ceil(out_per_pair);
    let workers = if parallel { slots.min(threads_here()).min(pairs).max(1) } else { 1 };
    #[cfg(feature = "rayon")]
    if workers > 1 && slots >= threads_here() {
        return par::for_each_chunk_with_slots(dst, out_per_pair, a, la, b, lb, |i, o, x, y| pair(2 * i, x, y, o));
    }
    let per = pairs.div_ceil(workers).max(1);
    let runs = pairs.div_ceil(per);
    chunk_triples(runs > 1, &mut a[..runs * la], la, &mut b[..runs * lb], lb, dst, per * out_per_pair, |r, x, y, o| {
        for (k, o) in o.chunks_mut(out_per_pair).enumerate() {
            pair(2 * (r * per + k), x, y, o);
        }
    });
}

/// [`conv_layer`] as one parallel region, for a `compute` that needs no state of its own: a
/// pair of output rows is one work item (its im2col rows into a `cols` slot of `2 side k_pad`,
/// `compute(cols, pixels, out)` into the output rows, or for a pooled layer into a `rows` slot
/// of `2 side cout` that is then pooled into `dst`), the layer's row pairs spread over the
/// threads as [`conv_layer_pool_first`] does. Layers of fewer than
/// `min_parallel_macs` multiply-adds run in order. The same bits as [`conv_layer`] when
/// `compute`'s outputs for a pixel do not depend on which other pixels it is given.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv_layer_split<T: Copy + Default + PartialOrd + Send + Sync>(
    g: &ConvGeom,
    src: &[T],
    dst: &mut [T],
    cols: &mut [T],
    rows: &mut [T],
    min_parallel_macs: usize,
    compute: impl Fn(&[T], usize, &mut [T]) + Sync + Send,
) {
    let (s, co, kp) = (g.side, g.cout, g.k_pad);
    let (cols_slot, rows_slot) = (2 * s * kp, if g.pool { 2 * s * co } else { 1 });
    let (out_per_pair, out_len) = out_rows(g);
    let pair = |y0: usize, c: &mut [T], r: &mut [T], o: &mut [T]| {
        let n = (s - y0).min(2);
        im2col_rows(src, g, y0, n, c);
        if g.pool {
            compute(&c[..2 * s * kp], 2 * s, &mut r[..2 * s * co]);
            pool_rows(&r[..2 * s * co], s, co, o);
        } else {
            compute(&c[..n * s * kp], n * s, &mut o[..n * s * co]);
        }
    };
    let parallel = s * s * co * kp >= min_parallel_macs;
    for_each_row_pair(&mut dst[..out_len], out_per_pair, cols, cols_slot, rows, rows_slot, parallel, pair);
}

/// The driver for kernels whose work item is a whole tile row (two output rows) that they
/// compute themselves (f32 Winograd): `item(y0, slot, out)` fills `out`, the row pair's part of
/// `dst` (a pooled layer's output row, else the two output rows), using a `cols` slot of
/// `2 side k_pad` as scratch (one per worker). Spread over the threads as [`conv_layer_split`]
/// does, with the same parallel threshold.
pub(crate) fn conv_layer_tiles<T: Send>(
    g: &ConvGeom,
    dst: &mut [T],
    cols: &mut [T],
    min_parallel_macs: usize,
    item: impl Fn(usize, &mut [T], &mut [T]) + Sync + Send,
) {
    let (s, co, kp) = (g.side, g.cout, g.k_pad);
    let (out_per_pair, out_len) = out_rows(g);
    let parallel = s * s * co * kp >= min_parallel_macs;
    let cols_slot = 2 * s * kp;
    // The driver lends two slots per item; these items need one, so the second is empty: as
    // many `()` slots as any plan has workers (`infer::plan::MAX_WORKERS`), which take no memory.
    let mut none = [(); 256];
    for_each_row_pair(&mut dst[..out_len], out_per_pair, cols, cols_slot, &mut none, 1, parallel, |y0, c, _, o| {
        item(y0, c, o)
    });
}

/// Threads a parallel loop started here may use: the rayon pool's inside one, else 1.
fn threads_here() -> usize {
    #[cfg(feature = "rayon")]
    if in_thread_pool() {
        return rayon::current_num_threads();
    }
    1
}

/// o = max(a, b, c, d) lane by lane (equal lengths, so the loop vectorises).
#[inline]
fn max4_into(o: &mut [i32], a: &[i32], b: &[i32], c: &[i32], d: &[i32]) {
    let n = o.len();
    let (a, b, c, d) = (&a[..n], &b[..n], &c[..n], &d[..n]);
    for i in 0..n {
        o[i] = a[i].max(b[i]).max(c[i]).max(d[i]);
    }
}

/// o = max(o, b, c, d) lane by lane.
#[inline]
fn max_in_place(o: &mut [i32], b: &[i32], c: &[i32], d: &[i32]) {
    let n = o.len();
    let (b, c, d) = (&b[..n], &c[..n], &d[..n]);
    for i in 0..n {
        o[i] = o[i].max(b[i]).max(c[i]).max(d[i]);
    }
}

/// The same driver for kernels that read the input themselves: `compute(y0, n, out)` must fill
/// `out` ([n * side][cout]) with output rows y0 .. y0 + n; pooling or the copy into `dst`
/// follows.
pub(crate) fn conv_layer_by_rows<T: Copy + PartialOrd>(
    g: &ConvGeom,
    dst: &mut [T],
    rows: &mut [T],
    mut compute: impl FnMut(usize, usize, &mut [T]),
) {
    let (s, co) = (g.side, g.cout);
    let mut y0 = 0;
    while y0 < s {
        let n = (s - y0).min(2);
        compute(y0, n, &mut rows[..n * s * co]);
        if g.pool {
            pool_rows(&rows[..2 * s * co], s, co, &mut dst[(y0 / 2) * (s / 2) * co..][..(s / 2) * co]);
        } else {
            dst[y0 * s * co..][..n * s * co].copy_from_slice(&rows[..n * s * co]);
        }
        y0 += n;
    }
}

/// im2col of output rows y0 .. y0 + n of a 3x3 same conv on NHWC `x`: one k_pad row per pixel,
/// columns (ky, kx, cin), zero outside the image and in the padding.
fn im2col_rows<T: Copy + Default>(x: &[T], g: &ConvGeom, y0: usize, n: usize, cols: &mut [T]) {
    // HomographyNet's first layer (2 channels, k 18 padded to 32) with every size known at
    // compile time: its copies are a few moves instead of calls (the same values).
    if g.cin == 2 && g.k_pad == 32 {
        return im2col_rows_fixed::<T, 2, 32>(x, g.side, y0, n, cols);
    }
    let (s, c) = (g.side, g.cin);
    for dy in 0..n {
        let y = y0 + dy;
        for xo in 0..s {
            let row = &mut cols[(dy * s + xo) * g.k_pad..][..g.k_pad];
            for ky in 0..3 {
                let sy = y as isize + ky as isize - 1;
                let taps = &mut row[ky * 3 * c..][..3 * c];
                if sy < 0 || sy as usize >= s {
                    taps.fill(T::default());
                } else if xo > 0 && xo + 1 < s {
                    // Inside the row: the three taps are three neighbouring pixels, contiguous.
                    copy_run(taps, &x[(sy as usize * s + xo - 1) * c..][..3 * c]);
                } else {
                    for kx in 0..3 {
                        let sx = xo as isize + kx as isize - 1;
                        let dst = &mut taps[kx * c..][..c];
                        if sx >= 0 && (sx as usize) < s {
                            dst.copy_from_slice(&x[(sy as usize * s + sx as usize) * c..][..c]);
                        } else {
                            dst.fill(T::default());
                        }
                    }
                }
            }
            row[g.k..].fill(T::default());
        }
    }
}

/// `dst.copy_from_slice(src)`, in pieces of 32 elements when the length allows (every
/// HomographyNet layer after the first: 3 x 32 or more channels), which compile to a few vector
/// moves where a copy of unknown length calls `memcpy`.
#[inline]
fn copy_run<T: Copy>(dst: &mut [T], src: &[T]) {
    if dst.len().is_multiple_of(32) {
        for (d, s) in dst.chunks_exact_mut(32).zip(src.chunks_exact(32)) {
            let d: &mut [T; 32] = d.try_into().expect("32 elements");
            *d = *<&[T; 32]>::try_from(s).expect("32 elements");
        }
    } else {
        dst.copy_from_slice(src);
    }
}

/// [`im2col_rows`] for `C` input channels and rows of `KP` (= `padded(9 C)`).
fn im2col_rows_fixed<T: Copy + Default, const C: usize, const KP: usize>(
    x: &[T],
    s: usize,
    y0: usize,
    n: usize,
    cols: &mut [T],
) {
    let zero = [T::default(); KP];
    for dy in 0..n {
        let y = y0 + dy;
        for (xo, row) in cols[dy * s * KP..][..s * KP].chunks_exact_mut(KP).enumerate() {
            let row: &mut [T; KP] = row.try_into().expect("KP elements");
            *row = zero;
            for ky in 0..3 {
                let sy = y as isize + ky as isize - 1;
                if sy < 0 || sy as usize >= s {
                    continue;
                }
                let src = &x[sy as usize * s * C..][..s * C];
                if xo > 0 && xo + 1 < s {
                    // Inside the row: the three taps are contiguous, one fixed-size copy.
                    let to = &mut row[ky * 3 * C..][..3 * C];
                    for (d, &v) in to.iter_mut().zip(&src[(xo - 1) * C..][..3 * C]) {
                        *d = v;
                    }
                    continue;
                }
                for kx in 0..3 {
                    let sx = xo as isize + kx as isize - 1;
                    if sx >= 0 && (sx as usize) < s {
                        let from: &[T; C] = src[sx as usize * C..][..C].try_into().expect("C elements");
                        let to: &mut [T; C] = (&mut row[(ky * 3 + kx) * C..][..C]).try_into().expect("C elements");
                        *to = *from;
                    }
                }
            }
        }
    }
}

/// 2x2 max pool of two NHWC rows (`rows`: [2][s][c]) into one output row.
fn pool_rows<T: Copy + PartialOrd>(rows: &[T], s: usize, c: usize, out: &mut [T]) {
    for xo in 0..s / 2 {
        for ch in 0..c {
            let v = |dy: usize, dx: usize| rows[(dy * s + 2 * xo + dx) * c + ch];
            out[xo * c + ch] = max4(v(0, 0), v(0, 1), v(1, 0), v(1, 1));
        }
    }
}

/// The largest of a 2x2 window, the first one met on ties.
#[inline]
fn max4<T: Copy + PartialOrd>(a: T, b: T, c: T, d: T) -> T {
    let mut m = a;
    for v in [b, c, d] {
        if v > m {
            m = v;
        }
    }
    m
}

/// The driver's last step for kernels whose outputs come in 2x2 tiles (Winograd F(2x2, 3x3)):
/// stores the tile row covering output rows `y0` and `y0 + 1`. `tile(t)` holds tile t's four
/// pixels, (0, 0), (0, 1), (1, 0), (1, 1), each `cout` channels; with the layer's pool each
/// tile is exactly one pooling window.
/// int8 only (the one tile kernel is), so the pool is `Ord::max`, which vectorises (NEON `smax`).
#[inline]
pub(crate) fn store_tile_row<'c>(g: &ConvGeom, y0: usize, dst: &mut [i8], tile: impl Fn(usize) -> &'c [i8]) {
    let (s, co) = (g.side, g.cout);
    for t in 0..s / 2 {
        let y = tile(t);
        let px = |o: usize| &y[o * co..][..co];
        if g.pool {
            let out = &mut dst[((y0 / 2) * (s / 2) + t) * co..][..co];
            for (c, o) in out.iter_mut().enumerate() {
                *o = px(0)[c].max(px(1)[c]).max(px(2)[c]).max(px(3)[c]);
            }
        } else {
            for o in 0..4 {
                dst[((y0 + o / 2) * s + 2 * t + o % 2) * co..][..co].copy_from_slice(px(o));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::nhwc::dots_int8::{dots_reference, requantize};
    use crate::kernels::nhwc::padded;
    use crate::kernels::nhwc::requant::Requant;
    use crate::rng::Rng;
    use std::prelude::v1::*;

    /// The pool-first driver, in order and as one parallel region over 2 threads (forced by its
    /// threshold) with scratch for 1, 2 and 3 workers, against the plain order: im2col, sums,
    /// requantise every pixel, then max-pool the int8 outputs.
    #[test]
    fn pool_first_equals_requantise_then_pool_in_order_and_in_one_region() {
        let mut rng = Rng::new(9);
        for &(side, cin, cout, pool) in &[(8, 3, 16, true), (30, 4, 32, false), (26, 2, 16, true), (7, 5, 16, false)] {
            let k = 9 * cin;
            let g = ConvGeom { side, cin, cout, pool, k, k_pad: padded(k) };
            let src: Vec<i8> = (0..side * side * cin).map(|_| rng.below(128) as i8).collect();
            let mut w = vec![0i8; cout * g.k_pad];
            for r in 0..cout {
                for i in 0..k {
                    w[r * g.k_pad + i] = (rng.below(255) as i32 - 127) as i8;
                }
            }
            let bias: Vec<i32> = (0..cout).map(|_| rng.below(2000) as i32 - 1000).collect();
            let rq: Vec<Requant> =
                (0..cout).map(|_| Requant::from_real(0.001 + rng.uniform() as f64 * 0.01).unwrap()).collect();
            // The plain order.
            let os = if pool { side / 2 } else { side };
            let mut want = vec![0i8; os * os * cout];
            let mut cols = vec![0i8; 2 * side * g.k_pad];
            let mut rows = vec![0i8; 2 * side * cout];
            let mut acc = vec![0i32; 2 * side * cout];
            conv_layer(&g, &src, &mut want, &mut cols, &mut rows, |c, n, out| {
                dots_reference(&w, cout, c, n, g.k_pad, &mut acc[..n * cout]);
                for (a, o) in acc[..n * cout].chunks_exact(cout).zip(out.chunks_exact_mut(cout)) {
                    requantize(a, &bias, &rq, true, o);
                }
            });
            for (threshold, slots) in [(usize::MAX, 1), (0, 1), (0, 2), (0, 3)] {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
                let mut got = vec![0x55i8; os * os * cout];
                let mut cols = vec![0x33i8; slots * 2 * side * g.k_pad];
                let mut acc = vec![7i32; slots * 2 * side * cout];
                pool.install(|| {
                    conv_layer_pool_first(
                        &g,
                        &src,
                        &mut got,
                        &mut cols,
                        &mut acc,
                        true,
                        threshold,
                        |x, _, n, a| dots_reference(&w, cout, x, n, g.k_pad, a),
                        |a, o| {
                            for (a, o) in a.chunks_exact(cout).zip(o.chunks_exact_mut(cout)) {
                                requantize(a, &bias, &rq, true, o);
                            }
                        },
                    )
                });
                assert_eq!(
                    got, want,
                    "side {side} cin {cin} cout {cout} pool {} threshold {threshold} slots {slots}",
                    g.pool
                );
            }
        }
    }
}
