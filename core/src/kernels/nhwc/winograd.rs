//! Exact integer Winograd F(2x2, 3x3) (Lavin and Gray, "Fast Algorithms for Convolutional Neural
//! Networks", 2016) for the int8 engine's 3x3 same convolutions, on x86_64 with AVX2 and on
//! AArch64 with NEON: each 2x2 block of outputs comes from a 4x4 block of inputs with 16
//! multiplications per (input channel, output channel) instead of the direct method's 36.
//!
//! With G scaled by 2 so that it has no halves, everything is an integer:
//!
//! ```text
//! U = (2G) g (2G)^T            int16 per (output, input) channel; |U| <= 9 * 128 (|2G| row sums <= 3)
//! V = B^T d B                  int16 per input channel;           |V| <= 4 * 128
//! 4 y = A^T (sum_cin U . V) A  int32
//! ```
//!
//! For cin <= [`MAX_CIN`] no partial sum leaves int32 (|sum| <= 9 * 1152 * 512 * cin < 2^31), and
//! 4 y is exactly four times the direct sum, so `y = (4 y) >> 2` is the direct convolution's
//! int32 accumulator bit for bit; bias, requantisation and ReLU then run unchanged
//! ([`super::dots_int8::requantize`]). The tests compare the whole layer with the direct reference
//! (`dots_reference` on im2col rows), extremes included.
//!
//! Layouts (int16): transformed weights `[16 xi][cout / 16][cin / 2][16 cout][2 cin]`, so one
//! 256-bit load holds 8 output channels x 2 input channels for `vpmaddwd` against a broadcast
//! pair of transformed inputs; transformed inputs `[16 xi][tiles][cin]`.

// The tables and the tile driver serve the x86_64 kernel; elsewhere only `eligible` and
// `available` (false) are used.
#![cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(dead_code))]

use super::dots_int8::requantize_pixels;
use super::requant::Requant;
use super::rows::{chunk_pairs, store_tile_row};
use super::ConvGeom;
use super::Relaid;
use std::prelude::v1::*;

/// Largest input channel count for which every sum stays inside int32 (see the module docs).
pub const MAX_CIN: usize = 256;

/// Output channels per weight block (two 8-lane registers).
pub const COUT_BLOCK: usize = 16;

/// Tiles (2x2 output blocks) per work item: 16 (64 output pixels), or fewer on narrow layers so
/// that a tile row still splits into at least two items. (Measured on the paper preset, int8, 2
/// threads: 8 tiles 24.5 ms, 16 tiles 21.7 ms, 32 tiles 24-27 ms; fewer, larger items cost less
/// scheduling and reuse the transformed weights longer, but two per row balance badly.)
pub fn chunk_tiles(side: usize) -> usize {
    (side / 4).clamp(1, 16)
}

/// Whether a layer can run as Winograd here: a 2x2-tileable side, channel counts that fill the
/// blocks and keep the sums in int32, and room for the outputs in the transformed-input buffer
/// (4 x cout bytes per tile inside 32 x cin).
pub fn eligible(g: &ConvGeom) -> bool {
    g.side >= 2
        && g.side.is_multiple_of(2)
        && g.cin >= 16
        && g.cin.is_multiple_of(16)
        && g.cin <= MAX_CIN
        && g.cout.is_multiple_of(COUT_BLOCK)
        && g.cout <= 8 * g.cin
        && g.k == 9 * g.cin
}

/// True if this machine runs the Winograd kernel (x86_64 with AVX2, AArch64 with NEON).
pub fn available() -> bool {
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    return true;
    #[cfg(not(all(target_arch = "aarch64", target_feature = "neon")))]
    return crate::kernels::simd::available(crate::kernels::simd::Isa::Avx2);
}

/// Marks [`Relaid`] weights in this kernel's layout (`[16][cout / 16][cin / 2][16][2]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WinogradLayout {}

/// A layer's weights for this kernel.
pub type Weights = Relaid<WinogradLayout>;

/// 2G: rows of Lavin and Gray's G for F(2, 3), doubled.
const G2: [[i32; 3]; 4] = [[2, 0, 0], [1, 1, 1], [1, -1, 1], [0, 0, 2]];

/// A^T for F(2, 3): output i of a tile is sum_a AT[i][a] m[a].
const AT: [[i32; 4]; 2] = [[1, 1, 1, 0], [0, 1, -1, -1]];

/// Index into the packed weights.
fn u_index(cin: usize, cout: usize, xi: usize, co: usize, ci: usize) -> usize {
    let (cb, lane) = (co / COUT_BLOCK, co % COUT_BLOCK);
    (((xi * (cout / COUT_BLOCK) + cb) * (cin / 2) + ci / 2) * COUT_BLOCK + lane) * 2 + ci % 2
}

impl Relaid<WinogradLayout> {
    /// Transforms an int8 conv layer's weights (\[cout\]\[k_pad\], columns (ky, kx, cin)).
    pub fn new(w: &[i8], g: &ConvGeom) -> Weights {
        assert!(eligible(g) && w.len() >= g.cout * g.k_pad);
        let (cin, cout) = (g.cin, g.cout);
        let mut u = vec![0i16; 16 * cout * cin];
        for co in 0..cout {
            let row = &w[co * g.k_pad..][..g.k];
            for ci in 0..cin {
                let tap = |ky: usize, kx: usize| row[(ky * 3 + kx) * cin + ci] as i32;
                for a in 0..4 {
                    for b in 0..4 {
                        let s: i32 = (0..9).map(|t| G2[a][t / 3] * tap(t / 3, t % 3) * G2[b][t % 3]).sum();
                        u[u_index(cin, cout, a * 4 + b, co, ci)] = s as i16;
                    }
                }
            }
        }
        Relaid::from_values(cin, cout, u)
    }
}

/// For transformed position xi = (a, b): the tile outputs o = 2 i + j it feeds, with sign
/// AT[i][a] * AT[j][b] (+1 or -1; zeros left out). At most 4 entries, `n` used.
#[derive(Clone, Copy)]
struct Feeds {
    n: usize,
    to: [(usize, i32); 4],
}

const fn feeds(xi: usize) -> Feeds {
    let (a, b) = (xi / 4, xi % 4);
    let mut f = Feeds { n: 0, to: [(0, 0); 4] };
    let mut o = 0;
    while o < 4 {
        let c = AT[o / 2][a] * AT[o % 2][b];
        if c != 0 {
            f.to[f.n] = (o, c);
            f.n += 1;
        }
        o += 1;
    }
    f
}

const FEEDS: [Feeds; 16] = {
    let mut t = [Feeds { n: 0, to: [(0, 0); 4] }; 16];
    let mut xi = 0;
    while xi < 16 {
        t[xi] = feeds(xi);
        xi += 1;
    }
    t
};

/// One work item of one tile row: tiles `t0 .. t0 + nt` of output rows `y0, y0 + 1` of a 3x3
/// same conv on NHWC int8 `src` (side x side x cin). On return `acc` (\[nt\]\[4\]\[cout\], output
/// o = 2 dy + dx of each tile) holds the direct convolution's int32 sums, bias not added.
/// `v` is scratch of 16 * nt * cin values.
///
/// # Panics
/// If the geometry is not [`eligible`], the buffers are short, or this CPU lacks AVX2.
#[allow(clippy::too_many_arguments)]
pub fn tile_sums(
    g: &ConvGeom,
    w: &Weights,
    src: &[i8],
    y0: usize,
    t0: usize,
    nt: usize,
    v: &mut [i16],
    acc: &mut [i32],
) {
    assert!(eligible(g) && w.cin == g.cin && w.cout == g.cout && y0.is_multiple_of(2) && y0 < g.side);
    assert!(2 * (t0 + nt) <= g.side && src.len() >= g.side * g.side * g.cin);
    assert!(v.len() >= 16 * nt * g.cin && acc.len() >= nt * 4 * g.cout && w.values.len() == 16 * g.cin * g.cout);
    assert!(available(), "the Winograd kernel needs AVX2 or NEON");
    #[cfg(target_arch = "x86_64")]
    // SAFETY: AVX2 is available (asserted); the sizes are asserted above.
    unsafe {
        avx2::input_transform(g, src, y0, t0, nt, v);
        avx2::products(g, w, nt, v, acc);
    }
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    {
        neon::input_transform(g, src, y0, t0, nt, v);
        neon::products(g, w, nt, v, acc);
    }
}

/// The products loop both kernels share, expanded inside the kernel's module so that `block` and
/// `scatter` are that module's: for every transformed position and block of 16 output channels,
/// the tiles in blocks of 4 (then the remainder), each block's sums folded into the tile outputs
/// it feeds; then the exact division by 4 (4 y is exact and a multiple of 4).
#[allow(unused_macros)] // no kernel of this kind on some targets
macro_rules! products_loop {
    ($g:expr, $w:expr, $nt:expr, $v:expr, $acc:expr) => {{
        let (cin, cout, nt, v) = ($g.cin, $g.cout, $nt, $v);
        let acc = &mut $acc[..nt * 4 * cout];
        acc.fill(0);
        for xi in 0..16 {
            let vx = &v[xi * nt * cin..][..nt * cin];
            for cb in 0..cout / COUT_BLOCK {
                let u = &$w.values[(xi * (cout / COUT_BLOCK) + cb) * cin * COUT_BLOCK..][..cin * COUT_BLOCK];
                let co = cb * COUT_BLOCK;
                let mut t = 0;
                while t + 4 <= nt {
                    scatter(&block::<4>(u, &vx[t * cin..], cin), xi, t, co, cout, acc);
                    t += 4;
                }
                match nt - t {
                    3 => scatter(&block::<3>(u, &vx[t * cin..], cin), xi, t, co, cout, acc),
                    2 => scatter(&block::<2>(u, &vx[t * cin..], cin), xi, t, co, cout, acc),
                    1 => scatter(&block::<1>(u, &vx[t * cin..], cin), xi, t, co, cout, acc),
                    _ => {}
                }
            }
        }
        for a in acc.iter_mut() {
            *a >>= 2;
        }
    }};
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{ConvGeom, Weights, COUT_BLOCK, FEEDS};
    use core::arch::x86_64::*;

    const L: usize = 16;
    type Lanes = [i16; L];

    #[inline(always)]
    fn sub(a: &Lanes, b: &Lanes) -> Lanes {
        core::array::from_fn(|i| a[i] - b[i])
    }

    #[inline(always)]
    fn add(a: &Lanes, b: &Lanes) -> Lanes {
        core::array::from_fn(|i| a[i] + b[i])
    }

    /// B^T x for four vectors x[0..4] (rows of a 4-point transform).
    #[inline(always)]
    fn bt(x: &[Lanes; 4]) -> [Lanes; 4] {
        [sub(&x[0], &x[2]), add(&x[1], &x[2]), sub(&x[2], &x[1]), sub(&x[1], &x[3])]
    }

    /// V = B^T d B for every tile of the item and every input channel, 16 channels at a time
    /// (plain array code, vectorised by the compiler inside this AVX2 function).
    #[target_feature(enable = "avx2")]
    pub unsafe fn input_transform(g: &ConvGeom, src: &[i8], y0: usize, t0: usize, nt: usize, v: &mut [i16]) {
        let (s, cin) = (g.side, g.cin);
        for tl in 0..nt {
            let x0 = 2 * (t0 + tl) as isize - 1;
            let y_top = y0 as isize - 1;
            for c0 in (0..cin).step_by(L) {
                // d[r][c]: input pixel (y_top + r, x0 + c), channels c0 .. c0 + 16; zero outside.
                let mut d = [[[0i16; L]; 4]; 4];
                for (r, dr) in d.iter_mut().enumerate() {
                    let y = y_top + r as isize;
                    if y < 0 || y >= s as isize {
                        continue;
                    }
                    for (c, dc) in dr.iter_mut().enumerate() {
                        let x = x0 + c as isize;
                        if x < 0 || x >= s as isize {
                            continue;
                        }
                        let px = &src[(y as usize * s + x as usize) * cin + c0..][..L];
                        for (o, &p) in dc.iter_mut().zip(px) {
                            *o = p as i16;
                        }
                    }
                }
                // Columns first (B^T along r for each c), then rows (along c).
                let cols: [[Lanes; 4]; 4] = core::array::from_fn(|c| bt(&[d[0][c], d[1][c], d[2][c], d[3][c]]));
                for a in 0..4 {
                    let t = bt(&[cols[0][a], cols[1][a], cols[2][a], cols[3][a]]);
                    for (b, tb) in t.iter().enumerate() {
                        v[((a * 4 + b) * nt + tl) * cin + c0..][..L].copy_from_slice(tb);
                    }
                }
            }
        }
    }

    /// `NT` tiles x 16 output channels of one transformed position: the int32 sums over input
    /// channels, as [tile][half] (8 output channels per register).
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn block<const NT: usize>(u: &[i16], v: &[i16], cin: usize) -> [[__m256i; 2]; NT] {
        debug_assert!(u.len() >= cin * COUT_BLOCK && v.len() >= NT * cin);
        let mut acc = [[_mm256_setzero_si256(); 2]; NT];
        let (up, vp) = (u.as_ptr(), v.as_ptr());
        for cp in 0..cin / 2 {
            // SAFETY: cp * 32 + 32 <= cin * 16 <= u.len(); (t * cin + 2 cp) + 2 <= NT * cin <= v.len().
            unsafe {
                let u0 = _mm256_loadu_si256(up.add(cp * 32) as *const __m256i);
                let u1 = _mm256_loadu_si256(up.add(cp * 32 + 16) as *const __m256i);
                for (t, a) in acc.iter_mut().enumerate() {
                    let pair = (vp.add(t * cin + 2 * cp) as *const i32).read_unaligned();
                    let x = _mm256_set1_epi32(pair);
                    a[0] = _mm256_add_epi32(a[0], _mm256_madd_epi16(x, u0));
                    a[1] = _mm256_add_epi32(a[1], _mm256_madd_epi16(x, u1));
                }
            }
        }
        acc
    }

    /// Adds (or subtracts) a block's sums into the tile outputs it feeds.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn scatter<const NT: usize>(
        m: &[[__m256i; 2]; NT],
        xi: usize,
        t0: usize,
        co: usize,
        cout: usize,
        acc: &mut [i32],
    ) {
        let f = &FEEDS[xi];
        for (t, mt) in m.iter().enumerate() {
            for &(o, sign) in &f.to[..f.n] {
                let at = &mut acc[((t0 + t) * 4 + o) * cout + co..][..COUT_BLOCK];
                let p = at.as_mut_ptr() as *mut __m256i;
                // SAFETY: `at` holds 16 int32 = two 256-bit vectors.
                unsafe {
                    for (h, &mh) in mt.iter().enumerate() {
                        let cur = _mm256_loadu_si256(p.add(h));
                        let new = if sign > 0 { _mm256_add_epi32(cur, mh) } else { _mm256_sub_epi32(cur, mh) };
                        _mm256_storeu_si256(p.add(h), new);
                    }
                }
            }
        }
    }

    /// acc = the direct convolution's sums for the item's tiles: the 16 products summed over
    /// input channels, folded through A^T . A, divided by 4.
    #[target_feature(enable = "avx2")]
    pub unsafe fn products(g: &ConvGeom, w: &Weights, nt: usize, v: &[i16], acc: &mut [i32]) {
        // SAFETY (every block and scatter): AVX2 is enabled here; each block reads tiles
        // t .. t + NT of the position's inputs (t + NT <= nt) and writes those tiles' outputs.
        unsafe { products_loop!(g, w, nt, v, acc) }
    }
}

/// NEON: per group of 8 input channels, the tiles' transformed inputs as lanes; `ld2` splits the
/// packed weight pairs into even and odd input channels, and `smlal` (by lane) adds 4 products
/// into 4 output channels' int32 lanes. The same sums as the AVX2 kernel (exact in int32).
#[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
mod neon {
    use super::{ConvGeom, Weights, COUT_BLOCK, FEEDS};
    use core::arch::aarch64::*;
    use core::arch::asm;

    /// 8 int16 with `ld1 {v.8h}`: element alignment is enough on the strict-alignment target.
    #[inline(always)]
    unsafe fn load8(p: *const i16) -> int16x8_t {
        let v: int16x8_t;
        // SAFETY: the caller keeps p..p+8 inside one slice.
        unsafe {
            asm!("ld1 {{{v:v}.8h}}, [{p}]", v = out(vreg) v, p = in(reg) p, options(pure, readonly, nostack, preserves_flags))
        };
        v
    }

    /// 16 bytes with `ld1 {v.16b}` (see `load8`).
    #[inline(always)]
    unsafe fn load16b(p: *const i8) -> int8x16_t {
        let v: int8x16_t;
        // SAFETY: the caller keeps p..p+16 inside one slice.
        unsafe {
            asm!("ld1 {{{v:v}.16b}}, [{p}]", v = out(vreg) v, p = in(reg) p, options(pure, readonly, nostack, preserves_flags))
        };
        v
    }

    /// 8 int16 with `st1 {v.8h}`.
    #[inline(always)]
    unsafe fn store8(p: *mut i16, v: int16x8_t) {
        // SAFETY: the caller keeps p..p+8 inside one mutable slice.
        unsafe { asm!("st1 {{{v:v}.8h}}, [{p}]", v = in(vreg) v, p = in(reg) p, options(nostack, preserves_flags)) };
    }

    /// 16 channels as two int16x8 halves.
    type Px = [int16x8_t; 2];

    #[inline(always)]
    fn add(a: Px, b: Px) -> Px {
        // SAFETY: register-only NEON arithmetic.
        unsafe { [vaddq_s16(a[0], b[0]), vaddq_s16(a[1], b[1])] }
    }

    #[inline(always)]
    fn sub(a: Px, b: Px) -> Px {
        // SAFETY: register-only NEON arithmetic.
        unsafe { [vsubq_s16(a[0], b[0]), vsubq_s16(a[1], b[1])] }
    }

    #[inline(always)]
    fn bt(x: [Px; 4]) -> [Px; 4] {
        [sub(x[0], x[2]), add(x[1], x[2]), sub(x[2], x[1]), sub(x[1], x[3])]
    }

    /// The portable `input_transform` with NEON loads and stores: on the strict-alignment
    /// target the compiler turns the plain version's 16-byte copies into single bytes.
    pub fn input_transform(g: &ConvGeom, src: &[i8], y0: usize, t0: usize, nt: usize, v: &mut [i16]) {
        let (s, cin) = (g.side, g.cin);
        assert!(src.len() >= s * s * cin && v.len() >= 16 * nt * cin && cin % 16 == 0);
        for tl in 0..nt {
            let x0 = 2 * (t0 + tl) as isize - 1;
            let y_top = y0 as isize - 1;
            for c0 in (0..cin).step_by(16) {
                // SAFETY: register-only NEON; each load reads 16 bytes of one pixel inside the
                // image (c0 + 16 <= cin), each store 8 values inside v
                // (((a * 4 + b) * nt + tl) * cin + c0 + 16 <= 16 * nt * cin).
                unsafe {
                    let zero = vdupq_n_s16(0);
                    let mut d = [[[zero; 2]; 4]; 4];
                    for (r, dr) in d.iter_mut().enumerate() {
                        let y = y_top + r as isize;
                        if y < 0 || y >= s as isize {
                            continue;
                        }
                        for (c, dc) in dr.iter_mut().enumerate() {
                            let x = x0 + c as isize;
                            if x < 0 || x >= s as isize {
                                continue;
                            }
                            let b = load16b(src.as_ptr().add((y as usize * s + x as usize) * cin + c0));
                            *dc = [vmovl_s8(vget_low_s8(b)), vmovl_high_s8(b)];
                        }
                    }
                    let cols: [[Px; 4]; 4] = core::array::from_fn(|c| bt([d[0][c], d[1][c], d[2][c], d[3][c]]));
                    for a in 0..4 {
                        let t = bt([cols[0][a], cols[1][a], cols[2][a], cols[3][a]]);
                        for (b, tb) in t.iter().enumerate() {
                            let at = v.as_mut_ptr().add(((a * 4 + b) * nt + tl) * cin + c0);
                            store8(at, tb[0]);
                            store8(at.add(8), tb[1]);
                        }
                    }
                }
            }
        }
    }

    /// Two input channels (lanes E, O of `x`) into 16 output channels' accumulators.
    #[inline(always)]
    fn pair<const E: i32, const O: i32>(a: &mut [int32x4_t; 4], lo: int16x8x2_t, hi: int16x8x2_t, x: int16x8_t) {
        // SAFETY: register-only NEON arithmetic (NEON is enabled for this module).
        unsafe {
            a[0] = vmlal_laneq_s16::<E>(a[0], vget_low_s16(lo.0), x);
            a[1] = vmlal_high_laneq_s16::<E>(a[1], lo.0, x);
            a[2] = vmlal_laneq_s16::<E>(a[2], vget_low_s16(hi.0), x);
            a[3] = vmlal_high_laneq_s16::<E>(a[3], hi.0, x);
            a[0] = vmlal_laneq_s16::<O>(a[0], vget_low_s16(lo.1), x);
            a[1] = vmlal_high_laneq_s16::<O>(a[1], lo.1, x);
            a[2] = vmlal_laneq_s16::<O>(a[2], vget_low_s16(hi.1), x);
            a[3] = vmlal_high_laneq_s16::<O>(a[3], hi.1, x);
        }
    }

    /// `NT` tiles x 16 output channels of one transformed position, as [tile][4 channels].
    #[inline(always)]
    fn block<const NT: usize>(u: &[i16], v: &[i16], cin: usize) -> [[int32x4_t; 4]; NT] {
        assert!(u.len() >= cin * COUT_BLOCK && v.len() >= NT * cin && cin % 8 == 0);
        // SAFETY: every load below stays inside u (cp * 32 + 32 <= cin * 16) and v
        // (t * cin + c8 * 8 + 8 <= NT * cin), as asserted.
        unsafe {
            let mut acc = [[vdupq_n_s32(0); 4]; NT];
            let (up, vp) = (u.as_ptr(), v.as_ptr());
            for c8 in 0..cin / 8 {
                let x: [int16x8_t; NT] = core::array::from_fn(|t| load8(vp.add(t * cin + c8 * 8)));
                let w = |q: usize| (vld2q_s16(up.add((c8 * 4 + q) * 32)), vld2q_s16(up.add((c8 * 4 + q) * 32 + 16)));
                // One channel pair's weights at a time, so that 16 accumulators, the tiles'
                // inputs and 4 weight registers fit the 32 vector registers.
                let (l, h) = w(0);
                acc.iter_mut().zip(&x).for_each(|(a, &xt)| pair::<0, 1>(a, l, h, xt));
                let (l, h) = w(1);
                acc.iter_mut().zip(&x).for_each(|(a, &xt)| pair::<2, 3>(a, l, h, xt));
                let (l, h) = w(2);
                acc.iter_mut().zip(&x).for_each(|(a, &xt)| pair::<4, 5>(a, l, h, xt));
                let (l, h) = w(3);
                acc.iter_mut().zip(&x).for_each(|(a, &xt)| pair::<6, 7>(a, l, h, xt));
            }
            acc
        }
    }

    fn scatter<const NT: usize>(
        m: &[[int32x4_t; 4]; NT],
        xi: usize,
        t0: usize,
        co: usize,
        cout: usize,
        acc: &mut [i32],
    ) {
        let f = &FEEDS[xi];
        for (t, mt) in m.iter().enumerate() {
            for &(o, sign) in &f.to[..f.n] {
                let at = &mut acc[((t0 + t) * 4 + o) * cout + co..][..COUT_BLOCK];
                for (q, &mq) in mt.iter().enumerate() {
                    // SAFETY: `at` holds 16 int32, four per q; int32 loads and stores need only
                    // element alignment.
                    unsafe {
                        let p = at.as_mut_ptr().add(4 * q);
                        let cur: int32x4_t;
                        asm!("ld1 {{{v:v}.4s}}, [{p}]", v = out(vreg) cur, p = in(reg) p, options(pure, readonly, nostack, preserves_flags));
                        let new = if sign > 0 { vaddq_s32(cur, mq) } else { vsubq_s32(cur, mq) };
                        asm!("st1 {{{v:v}.4s}}, [{p}]", v = in(vreg) new, p = in(reg) p, options(nostack, preserves_flags));
                    }
                }
            }
        }
    }

    /// As the AVX2 `products`.
    pub fn products(g: &ConvGeom, w: &Weights, nt: usize, v: &[i16], acc: &mut [i32]) {
        products_loop!(g, w, nt, v, acc)
    }
}

/// One conv layer (+ ReLU, + 2x2 max pool) as Winograd F(2x2, 3x3), one tile row (two output
/// rows) at a time, split over threads in items of [`chunk_tiles`] tiles. Each item
/// uses its own part of `cols` for the transformed inputs and then for its int8 outputs (tile
/// by tile), and of `acc` for the sums; pooling or the copy into `dst` follows in order
/// (`store_tile_row`).
#[allow(clippy::too_many_arguments)]
pub fn layer(
    g: &ConvGeom,
    wl: &Weights,
    src: &[i8],
    dst: &mut [i8],
    cols: &mut [i8],
    acc: &mut [i32],
    bias: &[i32],
    rq: &[Requant],
) {
    let (s, cin, co) = (g.side, g.cin, g.cout);
    let (tiles, ct) = (s / 2, chunk_tiles(s));
    let (acc_len, col_len) = (ct * 4 * co, ct * 32 * cin);
    let acc = &mut acc[..tiles * 4 * co];
    let cols = &mut cols[..tiles * 32 * cin];
    for y0 in (0..s).step_by(2) {
        chunk_pairs(acc, acc_len, cols, col_len, |i, a, c| {
            let nt = a.len() / (4 * co);
            // SAFETY: i16 has no invalid bit patterns; the item starts a multiple of 32 bytes
            // into the 64-byte aligned region, so the aligned middle is all of it.
            let (pre, v, _) = unsafe { c.align_to_mut::<i16>() };
            debug_assert!(pre.is_empty());
            tile_sums(g, wl, src, y0, i * ct, nt, v, a);
            requantize_pixels(a, co, bias, rq, true, &mut c[..a.len()]);
        });
        store_tile_row(g, y0, dst, |t| &cols[(t / ct) * col_len + (t % ct) * 4 * co..][..4 * co]);
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::*;
    use crate::kernels::nhwc::dots_int8::dots_reference;
    use crate::kernels::nhwc::padded;
    use crate::kernels::nhwc::ConvGeom;
    use crate::rng::Rng;

    fn geom(side: usize, cin: usize, cout: usize) -> ConvGeom {
        ConvGeom { side, cin, cout, pool: false, k: 9 * cin, k_pad: padded(9 * cin) }
    }

    /// The direct sums of output pixel (y, x), all output channels, through im2col + the
    /// reference dot products.
    fn direct(g: &ConvGeom, w: &[i8], src: &[i8], y: usize, x: usize) -> Vec<i32> {
        let mut col = vec![0i8; g.k_pad];
        for ky in 0..3 {
            for kx in 0..3 {
                let (sy, sx) = (y as isize + ky as isize - 1, x as isize + kx as isize - 1);
                if sy >= 0 && sx >= 0 && (sy as usize) < g.side && (sx as usize) < g.side {
                    let p = &src[(sy as usize * g.side + sx as usize) * g.cin..][..g.cin];
                    col[(ky * 3 + kx) * g.cin..][..g.cin].copy_from_slice(p);
                }
            }
        }
        let mut out = vec![0i32; g.cout];
        dots_reference(w, g.cout, &col, 1, g.k_pad, &mut out);
        out
    }

    fn check(g: &ConvGeom, w: &[i8], src: &[i8]) {
        let wt = Weights::new(w, g);
        let ct = chunk_tiles(g.side);
        let tiles = g.side / 2;
        let mut v = vec![0i16; 16 * ct * g.cin];
        let mut acc = vec![0i32; ct * 4 * g.cout];
        for y0 in (0..g.side).step_by(2) {
            for t0 in (0..tiles).step_by(ct) {
                let nt = (tiles - t0).min(ct);
                tile_sums(g, &wt, src, y0, t0, nt, &mut v, &mut acc);
                for tl in 0..nt {
                    for o in 0..4 {
                        let (y, x) = (y0 + o / 2, 2 * (t0 + tl) + o % 2);
                        let want = direct(g, w, src, y, x);
                        let got = &acc[(tl * 4 + o) * g.cout..][..g.cout];
                        assert!(
                            got == &want[..],
                            "side {} cin {} cout {}: pixel ({y}, {x}) differs",
                            g.side,
                            g.cin,
                            g.cout
                        );
                    }
                }
            }
        }
    }

    fn random(n: usize, rng: &mut Rng, lo: i32, hi: i32) -> Vec<i8> {
        (0..n).map(|_| (lo + (rng.next_u64() % (hi - lo + 1) as u64) as i32) as i8).collect()
    }

    fn weights(g: &ConvGeom, rng: &mut Rng, lo: i32, hi: i32) -> Vec<i8> {
        let mut w = vec![0i8; g.cout * g.k_pad];
        for co in 0..g.cout {
            let r = random(g.k, rng, lo, hi);
            w[co * g.k_pad..][..g.k].copy_from_slice(&r);
        }
        w
    }

    #[test]
    fn equals_the_direct_convolution_exactly() {
        if !available() {
            eprintln!("skipped: no AVX2 on this CPU");
            return;
        }
        let mut rng = Rng::new(5);
        // Odd tile counts (remainder blocks), narrow and wide layers, cout = 8 cin.
        for (side, cin, cout) in [(8, 16, 16), (10, 16, 32), (6, 32, 16), (16, 64, 128), (4, 16, 128), (14, 48, 48)] {
            let g = geom(side, cin, cout);
            let w = weights(&g, &mut rng, -128, 127);
            let src = random(side * side * cin, &mut rng, -128, 127);
            check(&g, &w, &src);
        }
    }

    #[test]
    fn extremes_at_the_channel_limit_stay_exact() {
        if !available() {
            eprintln!("skipped: no AVX2 on this CPU");
            return;
        }
        // cin = MAX_CIN with every weight and input at the extremes: the largest sums there are.
        let g = geom(4, MAX_CIN, 16);
        let mut rng = Rng::new(6);
        for (w, x) in [(-128i8, -128i8), (127, -128), (-128, 127), (127, 127)] {
            let mut wv = vec![w; g.cout * g.k_pad];
            for r in wv.chunks_mut(g.k_pad) {
                r[g.k..].fill(0);
            }
            check(&g, &wv, &vec![x; 16 * g.cin]);
        }
        // Alternating signs, so that the transformed values reach their bounds too.
        let w = weights(&g, &mut rng, -128, 127).iter().map(|&v| if v >= 0 { 127 } else { -128 }).collect::<Vec<_>>();
        let src = random(16 * g.cin, &mut rng, -128, 127)
            .iter()
            .map(|&v| if v >= 0 { 127 } else { -128 })
            .collect::<Vec<_>>();
        check(&g, &w, &src);
    }

    #[test]
    fn eligibility_rules() {
        assert!(eligible(&geom(128, 64, 64)));
        assert!(!eligible(&geom(128, 2, 64)), "too few input channels");
        assert!(!eligible(&geom(7, 64, 64)), "odd side");
        assert!(!eligible(&geom(8, 64, 24)), "cout not a multiple of 16");
        assert!(!eligible(&geom(8, 16, 256)), "outputs would not fit the transform buffer");
        assert!(!eligible(&geom(8, 2 * MAX_CIN, 16)), "sums could leave int32");
        assert_eq!(FEEDS.iter().map(|f| f.n).sum::<usize>(), 36, "A^T . A has 36 non-zero terms");
    }
}
