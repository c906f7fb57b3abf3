//! The channel kernel's AVX-512 VNNI intrinsics: register tiles over im2col rows, the direct
//! conv tiles, the first layer's tiles.

use super::{Weights, LANES};
use core::arch::x86_64::*;

/// Pixels `c0..c0 + P` x channels `r0..r0 + 16 V`.
///
/// # Safety
/// AVX-512 F/BW/VNNI present; the pixels and channels lie inside `x` and `out`
/// (`(c0 + P) * k_pad <= x.len()`, `r0 + 16 V <= rows`, `(c0 + P) * rows <= out.len()`).
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
unsafe fn tile<const P: usize, const V: usize, const OFFSET: bool>(
    wl: &Weights,
    x: &[i8],
    c0: usize,
    r0: usize,
    out: &mut [i32],
) {
    let (rows, k_pad) = (wl.rows, wl.k_pad);
    let mut acc = [[_mm512_setzero_si512(); V]; P];
    // SAFETY (whole body): every offset is inside the slices, as the caller guarantees.
    unsafe {
        let wp = wl.values.as_ptr().add(r0 * 4);
        let xp = x.as_ptr().add(c0 * k_pad);
        for k4 in 0..wl.k_used / 4 {
            let wk = wp.add(k4 * rows * 4);
            let mut wv = [_mm512_setzero_si512(); V];
            for (v, r) in wv.iter_mut().enumerate() {
                *r = _mm512_loadu_si512(wk.add(64 * v) as *const _);
            }
            for (p, a) in acc.iter_mut().enumerate() {
                let four = (xp.add(p * k_pad + 4 * k4) as *const i32).read_unaligned();
                let four = if OFFSET { four ^ 0x8080_8080u32 as i32 } else { four };
                let b = _mm512_set1_epi32(four);
                for (av, w) in a.iter_mut().zip(&wv) {
                    *av = _mm512_dpbusd_epi32(*av, b, *w);
                }
            }
        }
        for (p, a) in acc.iter().enumerate() {
            for (v, &av) in a.iter().enumerate() {
                let ch = r0 + LANES * v;
                let y = if OFFSET {
                    _mm512_sub_epi32(av, _mm512_loadu_si512(wl.offset_sums.as_ptr().add(ch) as *const _))
                } else {
                    av
                };
                _mm512_storeu_si512(out.as_mut_ptr().add((c0 + p) * rows + ch) as *mut _, y);
            }
        }
    }
}

/// Every channel block (32 wide, then 16) of pixels `c0..c0 + P`.
///
/// # Safety
/// As [`tile`], for all `rows` channels.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
unsafe fn pixels<const P: usize, const OFFSET: bool>(wl: &Weights, x: &[i8], c0: usize, out: &mut [i32]) {
    let mut r0 = 0;
    // SAFETY: r0 + 32 (or 16) <= rows in each call; the pixels as the caller guarantees.
    unsafe {
        while r0 + 2 * LANES <= wl.rows {
            tile::<P, 2, OFFSET>(wl, x, c0, r0, out);
            r0 += 2 * LANES;
        }
        if r0 < wl.rows {
            tile::<P, 1, OFFSET>(wl, x, c0, r0, out);
        }
    }
}

/// The direct kernel's tile: pixels x0 .. x0 + P of output row y (all interior: x0 >= 1,
/// x0 + P <= side - 1) x channels r0 .. r0 + 16 V, into `out` at pixel 0 = x0.
///
/// # Safety
/// AVX-512 F/BW/VNNI present; `src` holds side x side x CIN; the pixels interior as said;
/// `out` holds P * rows values; r0 + 16 V <= rows.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[allow(clippy::too_many_arguments)]
unsafe fn direct_tile<const P: usize, const V: usize, const CIN: usize>(
    wl: &Weights,
    src: &[i8],
    side: usize,
    y: usize,
    x0: usize,
    r0: usize,
    out: &mut [i32],
) {
    let rows = wl.rows;
    let mut acc = [[_mm512_setzero_si512(); V]; P];
    // SAFETY (whole body): every offset is inside the slices, as the caller guarantees.
    unsafe {
        for ky in 0..3 {
            let sy = y + ky;
            if sy == 0 || sy > side {
                continue; // the tap row is the zero padding
            }
            for kx in 0..3 {
                let base = src.as_ptr().add(((sy - 1) * side + x0 + kx - 1) * CIN);
                let wt = wl.values.as_ptr().add(((ky * 3 + kx) * (CIN / 4) * rows + r0) * 4);
                for j in 0..CIN / 4 {
                    let wk = wt.add(j * rows * 4);
                    let mut wv = [_mm512_setzero_si512(); V];
                    for (v, r) in wv.iter_mut().enumerate() {
                        *r = _mm512_loadu_si512(wk.add(64 * v) as *const _);
                    }
                    for (p, a) in acc.iter_mut().enumerate() {
                        let b = _mm512_set1_epi32((base.add(p * CIN + 4 * j) as *const i32).read_unaligned());
                        for (av, w) in a.iter_mut().zip(&wv) {
                            *av = _mm512_dpbusd_epi32(*av, b, *w);
                        }
                    }
                }
            }
        }
        for (p, a) in acc.iter().enumerate() {
            for (v, &av) in a.iter().enumerate() {
                _mm512_storeu_si512(out.as_mut_ptr().add(p * rows + r0 + LANES * v) as *mut _, av);
            }
        }
    }
}

/// Every channel block of the direct tile.
///
/// # Safety
/// As [`direct_tile`], for all `rows` channels.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
unsafe fn direct_pixels<const P: usize, const CIN: usize>(
    wl: &Weights,
    src: &[i8],
    side: usize,
    y: usize,
    x0: usize,
    out: &mut [i32],
) {
    let mut r0 = 0;
    // SAFETY: r0 + 32 (or 16) <= rows in each call; the pixels as the caller guarantees.
    unsafe {
        while r0 + 2 * LANES <= wl.rows {
            direct_tile::<P, 2, CIN>(wl, src, side, y, x0, r0, out);
            r0 += 2 * LANES;
        }
        if r0 < wl.rows {
            direct_tile::<P, 1, CIN>(wl, src, side, y, x0, r0, out);
        }
    }
}

/// Interior pixels lo .. hi of output row y, into `out` (pixel lo first).
///
/// # Safety
/// AVX-512 F/BW/VNNI present; 1 <= lo <= hi <= side - 1; `src` side x side x CIN; `out`
/// (hi - lo) * rows values.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub unsafe fn direct_run<const CIN: usize>(
    wl: &Weights,
    src: &[i8],
    side: usize,
    y: usize,
    lo: usize,
    hi: usize,
    out: &mut [i32],
) {
    let rows = wl.rows;
    let mut x = lo;
    // SAFETY: each call covers interior pixels x .. x + P <= hi.
    unsafe {
        while x + 12 <= hi {
            direct_pixels::<12, CIN>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
            x += 12;
        }
        if x + 8 <= hi {
            direct_pixels::<8, CIN>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
            x += 8;
        }
        if x + 4 <= hi {
            direct_pixels::<4, CIN>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
            x += 4;
        }
        if x + 2 <= hi {
            direct_pixels::<2, CIN>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
            x += 2;
        }
        while x < hi {
            direct_pixels::<1, CIN>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
            x += 1;
        }
    }
}

/// The first-layer tile: interior pixels x0 .. x0 + P of output row y x channels
/// r0 .. r0 + 16 V, into `out` at pixel 0 = x0; the input offset by 128.
///
/// # Safety
/// AVX-512 F/BW/VNNI present; `src` holds side x side x 2; 1 <= y <= side - 2, x0 >= 1,
/// x0 + P <= side - 1; `out` holds P * rows values; r0 + 16 V <= rows.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
#[allow(clippy::too_many_arguments)]
unsafe fn first_tile<const P: usize, const V: usize>(
    wl: &Weights,
    src: &[i8],
    side: usize,
    y: usize,
    x0: usize,
    r0: usize,
    out: &mut [i32],
) {
    let rows = wl.rows;
    let mut acc = [[_mm512_setzero_si512(); V]; P];
    // SAFETY (whole body): every offset is inside the slices, as the caller guarantees.
    unsafe {
        for ky in 0..3 {
            let base = src.as_ptr().add(((y + ky - 1) * side + x0 - 1) * 2);
            for h in 0..2 {
                let wk = wl.first_taps.as_ptr().add(((ky * 2 + h) * rows + r0) * 4);
                let mut wv = [_mm512_setzero_si512(); V];
                for (v, r) in wv.iter_mut().enumerate() {
                    *r = _mm512_loadu_si512(wk.add(64 * v) as *const _);
                }
                for (p, a) in acc.iter_mut().enumerate() {
                    let four = (base.add(p * 2 + 2 * h) as *const i32).read_unaligned() ^ 0x8080_8080u32 as i32;
                    let b = _mm512_set1_epi32(four);
                    for (av, w) in a.iter_mut().zip(&wv) {
                        *av = _mm512_dpbusd_epi32(*av, b, *w);
                    }
                }
            }
        }
        for (p, a) in acc.iter().enumerate() {
            for (v, &av) in a.iter().enumerate() {
                let ch = r0 + LANES * v;
                let sums = _mm512_loadu_si512(wl.offset_sums.as_ptr().add(ch) as *const _);
                _mm512_storeu_si512(out.as_mut_ptr().add(p * rows + ch) as *mut _, _mm512_sub_epi32(av, sums));
            }
        }
    }
}

/// Every channel block of the first-layer tile.
///
/// # Safety
/// As [`first_tile`], for all `rows` channels.
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
unsafe fn first_pixels<const P: usize>(wl: &Weights, src: &[i8], side: usize, y: usize, x0: usize, out: &mut [i32]) {
    let mut r0 = 0;
    // SAFETY: r0 + 32 (or 16) <= rows in each call; the pixels as the caller guarantees.
    unsafe {
        while r0 + 2 * LANES <= wl.rows {
            first_tile::<P, 2>(wl, src, side, y, x0, r0, out);
            r0 += 2 * LANES;
        }
        if r0 < wl.rows {
            first_tile::<P, 1>(wl, src, side, y, x0, r0, out);
        }
    }
}

/// Interior pixels lo .. hi of output row y of the first layer, into `out` (pixel lo first).
///
/// # Safety
/// AVX-512 F/BW/VNNI present; 1 <= y <= side - 2; 1 <= lo <= hi <= side - 1; `src`
/// side x side x 2; `out` (hi - lo) * rows values; `wl.first_taps` filled.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub unsafe fn first_run(wl: &Weights, src: &[i8], side: usize, y: usize, lo: usize, hi: usize, out: &mut [i32]) {
    let rows = wl.rows;
    let mut x = lo;
    // SAFETY: each call covers interior pixels x .. x + P <= hi.
    unsafe {
        if rows.is_multiple_of(4 * LANES) {
            // 64 channels per tile: each broadcast feeds four registers.
            while x + 6 <= hi {
                let mut r0 = 0;
                while r0 < rows {
                    first_tile::<6, 4>(wl, src, side, y, x, r0, &mut out[(x - lo) * rows..]);
                    r0 += 4 * LANES;
                }
                x += 6;
            }
        }
        while x + 12 <= hi {
            first_pixels::<12>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
            x += 12;
        }
        if x + 8 <= hi {
            first_pixels::<8>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
            x += 8;
        }
        if x + 4 <= hi {
            first_pixels::<4>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
            x += 4;
        }
        if x + 2 <= hi {
            first_pixels::<2>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
            x += 2;
        }
        while x < hi {
            first_pixels::<1>(wl, src, side, y, x, &mut out[(x - lo) * rows..]);
            x += 1;
        }
    }
}

/// # Safety
/// AVX-512 F/BW/VNNI present; `x` holds `cols` rows of `k_pad`, `out` `cols * rows` values.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub unsafe fn dots<const OFFSET: bool>(wl: &Weights, x: &[i8], cols: usize, out: &mut [i32]) {
    let mut c0 = 0;
    // SAFETY: each call covers pixels c0..c0 + P <= cols.
    unsafe {
        while c0 + 12 <= cols {
            pixels::<12, OFFSET>(wl, x, c0, out);
            c0 += 12;
        }
        if c0 + 8 <= cols {
            pixels::<8, OFFSET>(wl, x, c0, out);
            c0 += 8;
        }
        if c0 + 4 <= cols {
            pixels::<4, OFFSET>(wl, x, c0, out);
            c0 += 4;
        }
        if c0 + 2 <= cols {
            pixels::<2, OFFSET>(wl, x, c0, out);
            c0 += 2;
        }
        while c0 < cols {
            pixels::<1, OFFSET>(wl, x, c0, out);
            c0 += 1;
        }
    }
}
