//! Winograd F(2x2, 3x3) in f32 for the f32 engine's fast mode ([`crate::infer::Kernels::FastFma`]):
//! a 3x3 same convolution where each 2x2 block of outputs comes from a 4x4 block of inputs with
//! 16 multiply-adds per (input channel, output channel) instead of the direct method's 36
//! (Lavin and Gray, "Fast Algorithms for Convolutional Neural Networks", 2016).
//!
//! ```text
//! U = G g G^T        per (output, input) channel, made once at load (in f64, rounded to f32)
//! V = B^T d B        per tile and input channel (additions only: exact up to one rounding each)
//! M_xi = V_xi U_xi   16 products, one per transformed position xi, summed over input channels
//! y = A^T M A + bias, then ReLU (and the 2x2 max pool: one tile is one pooling window)
//! ```
//!
//! The 16 products are [`super::channels_f32`]'s FMA kernel with the transformed weights of one
//! position as its matrix (`rows` = output channels, `k_pad` = input channels) and the tiles as
//! its pixels. Unlike [`super::winograd`] (int8, exact), this is not the direct sum in another
//! order: the transforms round, so the outputs differ from the exact mode by a few more roundings
//! than the direct FMA kernel does (bounded in the tests here and in tests/tests/infer.rs). Each
//! tile's outputs depend on its own inputs only, through operations fixed by the layer's shape,
//! so the bits do not depend on the thread count or on how a tile row is cut into chunks.
//!
//! Layouts (f32): transformed inputs `v[xi][tile][cin]`, products `m[xi][tile][cout]`, both in
//! the row pair's column slot of the plan (2 side k_pad floats), a chunk of tiles at a time.

#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]

use super::channels_f32;
use super::rows::conv_layer_tiles;
use super::ConvGeom;
use std::prelude::v1::*;

/// Input channels transformed per register.
const LANES: usize = 16;

/// G for F(2, 3) (Lavin and Gray), exact in binary.
const G: [[f64; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];

/// Whether a layer runs on this kernel: a side of whole tiles, channel counts of whole registers
/// (the channel kernel's rule for the outputs), and room in a row pair's column slot
/// (2 side k_pad floats) for one tile's 16 transformed inputs and 16 products.
pub fn eligible(g: &ConvGeom) -> bool {
    g.side >= 2
        && g.side.is_multiple_of(2)
        && g.cin >= LANES
        && g.cin.is_multiple_of(LANES)
        && channels_f32::eligible(g.cout)
        && g.k == 9 * g.cin
        && g.k_pad >= g.k
        && 16 * (g.cin + g.cout + 2 * PLANE_PAD) <= 2 * g.side * g.k_pad
}

/// Floats between the 16 planes of the transformed inputs and of the products beyond their
/// contents: planes a multiple of 4 KB apart map to the same L1 sets, and the transforms touch
/// all 16 at once (on conv2 of the paper preset the planes are 16 KB apart without the gap; a
/// profile while the kernel was written showed the input transform's share of the layer fall
/// with it).
const PLANE_PAD: usize = LANES;

/// True if this machine runs the kernel (the channel kernel's AVX-512F).
pub fn available() -> bool {
    channels_f32::available()
}

/// Tiles per chunk of a tile row: as many as the column slot holds, at most the whole row.
fn chunk_tiles(g: &ConvGeom) -> usize {
    ((2 * g.side * g.k_pad).saturating_sub(32 * PLANE_PAD) / (16 * (g.cin + g.cout))).clamp(1, g.side / 2)
}

/// A layer's transformed weights: per position xi, `U_xi` as the channel kernel's matrix
/// (`[cin][cout]`, zero bias), and the layer's bias, added after the output transform.
#[derive(Clone, PartialEq)]
pub struct Weights {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// The 16 transformed matrices, xi = 4 a + b.
    pub positions: Vec<channels_f32::Weights>,
    /// The bias per output channel.
    pub bias: Vec<f32>,
}

impl core::fmt::Debug for Weights {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "winograd_f32::Weights {{ cin: {}, cout: {} }}", self.cin, self.cout)
    }
}

impl Weights {
    /// From the engine's `[cout][k_pad]` weights (columns (ky, kx, cin)) and `cout` biases.
    ///
    /// # Panics
    /// If the layer is not [`eligible`] or the slices are short.
    pub fn new(w: &[f32], bias: &[f32], g: &ConvGeom) -> Weights {
        assert!(eligible(g) && w.len() >= g.cout * g.k_pad && bias.len() >= g.cout);
        let (cin, cout) = (g.cin, g.cout);
        let zeros = vec![0.0f32; cout];
        let mut u = vec![0.0f32; cout * cin];
        let positions = (0..16)
            .map(|xi| {
                let (a, b) = (xi / 4, xi % 4);
                for co in 0..cout {
                    let row = &w[co * g.k_pad..][..g.k];
                    for ci in 0..cin {
                        let mut s = 0.0f64;
                        for ky in 0..3 {
                            for kx in 0..3 {
                                s += G[a][ky] * row[(ky * 3 + kx) * cin + ci] as f64 * G[b][kx];
                            }
                        }
                        u[co * cin + ci] = s as f32;
                    }
                }
                channels_f32::Weights::new(&u, &zeros, cout, cin)
            })
            .collect();
        Weights { cin, cout, positions, bias: bias[..cout].to_vec() }
    }
}

/// One conv layer (+ bias, ReLU, + 2x2 max pool) as Winograd, one tile row (two output rows)
/// per work item, in chunks of tiles inside it; the layer is one parallel region when it has at
/// least `min_parallel_macs` direct multiply-adds (the rule the other fast kernels follow).
/// `cols` holds the plan's column slots (2 side k_pad floats each), one per worker.
///
/// # Panics
/// If the layer is not [`eligible`], the weights are another layer's, or this CPU lacks the kernel.
pub fn layer(g: &ConvGeom, wl: &Weights, src: &[f32], dst: &mut [f32], cols: &mut [f32], min_parallel_macs: usize) {
    assert!(eligible(g) && wl.cin == g.cin && wl.cout == g.cout && wl.positions.len() == 16);
    assert!(available(), "winograd_f32 needs AVX-512F");
    assert!(src.len() >= g.side * g.side * g.cin);
    let (cin, co, ct, tiles) = (g.cin, g.cout, chunk_tiles(g), g.side / 2);
    conv_layer_tiles(g, dst, cols, min_parallel_macs, |y0, slot, out| {
        let mut t0 = 0;
        while t0 < tiles {
            let nt = (tiles - t0).min(ct);
            let (vs, ms) = (nt * cin + PLANE_PAD, nt * co + PLANE_PAD);
            let (v, rest) = slot.split_at_mut(16 * vs);
            let m = &mut rest[..16 * ms];
            input_transform(g, src, y0, t0, nt, vs, v);
            for (xi, u) in wl.positions.iter().enumerate() {
                channels_f32::dots(u, &v[xi * vs..][..nt * cin], nt, &mut m[xi * ms..][..nt * co]);
            }
            output_transform(g, &wl.bias, m, ms, t0, nt, out);
            t0 += nt;
        }
    });
}

/// v\[xi\]\[tile\]\[cin\] = B^T d B for tiles `t0 .. t0 + nt` of the tile row at output rows
/// y0, y0 + 1, with d the 4x4 input block at (y0 - 1, 2 t - 1), zero outside the image; plane xi
/// starts at `xi * stride`.
fn input_transform(g: &ConvGeom, src: &[f32], y0: usize, t0: usize, nt: usize, stride: usize, v: &mut [f32]) {
    assert!(available() && src.len() >= g.side * g.side * g.cin && stride >= nt * g.cin && v.len() >= 16 * stride);
    assert!(2 * (t0 + nt) <= g.side && y0 < g.side && g.cin.is_multiple_of(LANES));
    #[cfg(target_arch = "x86_64")]
    // SAFETY: AVX-512F is available and the sizes are asserted above.
    unsafe {
        avx512::input_transform(g, src, y0, t0, nt, stride, v)
    }
}

/// The outputs of tiles `t0 .. t0 + nt` from their products `m[xi][tile][cout]`: A^T M A + bias,
/// ReLU, and the 2x2 max (a pooled layer: `out` is the pooled row, tile t its pixel t) or the four
/// pixels (`out` is the two output rows). Plane xi of `m` starts at `xi * stride`.
fn output_transform(g: &ConvGeom, bias: &[f32], m: &[f32], stride: usize, t0: usize, nt: usize, out: &mut [f32]) {
    let (s, co) = (g.side, g.cout);
    assert!(available() && stride >= nt * co && m.len() >= 16 * stride && bias.len() >= co && co % LANES == 0);
    assert!(2 * (t0 + nt) <= s && out.len() >= if g.pool { (t0 + nt) * co } else { 2 * s * co });
    #[cfg(target_arch = "x86_64")]
    // SAFETY: AVX-512F is available and the sizes are asserted above.
    unsafe {
        avx512::output_transform(g, bias, m, stride, t0, nt, out)
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{ConvGeom, LANES};
    use core::arch::x86_64::*;

    /// B^T x for four vectors (one 4-point transform, lane by lane).
    #[inline(always)]
    unsafe fn bt(x: [__m512; 4]) -> [__m512; 4] {
        // SAFETY: register-only AVX-512F arithmetic (enabled by the callers).
        unsafe {
            [_mm512_sub_ps(x[0], x[2]), _mm512_add_ps(x[1], x[2]), _mm512_sub_ps(x[2], x[1]), _mm512_sub_ps(x[1], x[3])]
        }
    }

    /// A^T x for four vectors: the two outputs of a 4-point product.
    #[inline(always)]
    unsafe fn at(x: [__m512; 4]) -> [__m512; 2] {
        // SAFETY: register-only AVX-512F arithmetic (enabled by the callers).
        unsafe { [_mm512_add_ps(_mm512_add_ps(x[0], x[1]), x[2]), _mm512_sub_ps(_mm512_sub_ps(x[1], x[2]), x[3])] }
    }

    /// 16 lanes at `p`, or zeros where the pixel is outside the image.
    #[inline(always)]
    unsafe fn load_or_zero(p: *const f32, inside: bool) -> __m512 {
        // SAFETY: read only when the caller says the pixel is inside the image.
        unsafe {
            if inside {
                _mm512_loadu_ps(p)
            } else {
                _mm512_setzero_ps()
            }
        }
    }

    /// # Safety
    /// AVX-512F present; the extents as asserted by `super::input_transform`.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn input_transform(
        g: &ConvGeom,
        src: &[f32],
        y0: usize,
        t0: usize,
        nt: usize,
        stride: usize,
        v: &mut [f32],
    ) {
        let (s, cin) = (g.side as isize, g.cin);
        let (sp, vp) = (src.as_ptr(), v.as_mut_ptr());
        for tl in 0..nt {
            let x0 = 2 * (t0 + tl) as isize - 1;
            let col_in = [0, 1, 2, 3].map(|c| x0 + c >= 0 && x0 + c < s);
            for c0 in (0..cin).step_by(LANES) {
                // SAFETY: every load is one pixel's channels c0..c0+16 inside the image, every
                // store inside v (16 nt cin floats), as asserted by the caller.
                unsafe {
                    // Each input row's 4-point transform along x, then down the rows.
                    let mut rows = [[_mm512_setzero_ps(); 4]; 4];
                    for (r, row) in rows.iter_mut().enumerate() {
                        let y = y0 as isize - 1 + r as isize;
                        if y < 0 || y >= s {
                            continue;
                        }
                        let p = sp.offset((y * s + x0) * cin as isize + c0 as isize);
                        *row = bt([
                            load_or_zero(p, col_in[0]),
                            load_or_zero(p.add(cin), col_in[1]),
                            load_or_zero(p.add(2 * cin), col_in[2]),
                            load_or_zero(p.add(3 * cin), col_in[3]),
                        ]);
                    }
                    let out = vp.add(tl * cin + c0);
                    #[allow(clippy::needless_range_loop)]
                    for b in 0..4 {
                        let t = bt([rows[0][b], rows[1][b], rows[2][b], rows[3][b]]);
                        _mm512_storeu_ps(out.add(b * stride), t[0]);
                        _mm512_storeu_ps(out.add((4 + b) * stride), t[1]);
                        _mm512_storeu_ps(out.add((8 + b) * stride), t[2]);
                        _mm512_storeu_ps(out.add((12 + b) * stride), t[3]);
                    }
                }
            }
        }
    }

    /// # Safety
    /// AVX-512F present; the extents as asserted by `super::output_transform`.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn output_transform(
        g: &ConvGeom,
        bias: &[f32],
        m: &[f32],
        stride: usize,
        t0: usize,
        nt: usize,
        out: &mut [f32],
    ) {
        let (s, co) = (g.side, g.cout);
        let (mp, op) = (m.as_ptr(), out.as_mut_ptr());
        for tl in 0..nt {
            let t = t0 + tl;
            for c0 in (0..co).step_by(LANES) {
                // SAFETY: the loads are inside m (16 nt co floats) and bias, the stores inside
                // out (the pooled row, or the two output rows), as asserted by the caller.
                unsafe {
                    let p = mp.add(tl * co + c0);
                    // A^T along each transformed row a, then down the rows; + bias, ReLU.
                    let mut rows = [[_mm512_setzero_ps(); 2]; 4];
                    for (a, row) in rows.iter_mut().enumerate() {
                        let q = p.add(4 * a * stride);
                        *row = at([
                            _mm512_loadu_ps(q),
                            _mm512_loadu_ps(q.add(stride)),
                            _mm512_loadu_ps(q.add(2 * stride)),
                            _mm512_loadu_ps(q.add(3 * stride)),
                        ]);
                    }
                    let (bv, zero) = (_mm512_loadu_ps(bias.as_ptr().add(c0)), _mm512_setzero_ps());
                    let mut y = [[zero; 2]; 2];
                    for j in 0..2 {
                        let col = at([rows[0][j], rows[1][j], rows[2][j], rows[3][j]]);
                        y[0][j] = _mm512_max_ps(_mm512_add_ps(col[0], bv), zero);
                        y[1][j] = _mm512_max_ps(_mm512_add_ps(col[1], bv), zero);
                    }
                    if g.pool {
                        let p = _mm512_max_ps(_mm512_max_ps(y[0][0], y[0][1]), _mm512_max_ps(y[1][0], y[1][1]));
                        _mm512_storeu_ps(op.add(t * co + c0), p);
                    } else {
                        for (i, yi) in y.iter().enumerate() {
                            _mm512_storeu_ps(op.add((i * s + 2 * t) * co + c0), yi[0]);
                            _mm512_storeu_ps(op.add((i * s + 2 * t + 1) * co + c0), yi[1]);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(all(test, target_arch = "x86_64", feature = "rayon"))]
mod tests {
    use super::*;
    use crate::kernels::nhwc::padded;
    use crate::rng::Rng;

    fn geom(side: usize, cin: usize, cout: usize, pool: bool) -> ConvGeom {
        ConvGeom { side, cin, cout, pool, k: 9 * cin, k_pad: padded(9 * cin) }
    }

    /// The direct convolution in f64 (+ bias, ReLU, pool) and, per output, the sum of the
    /// magnitudes of its terms (the scale its rounding error is measured against).
    fn direct(g: &ConvGeom, w: &[f32], bias: &[f32], src: &[f32]) -> (Vec<f64>, Vec<f64>) {
        let (s, cin, co) = (g.side, g.cin, g.cout);
        let (mut y, mut mag) = (vec![0.0f64; s * s * co], vec![0.0f64; s * s * co]);
        for py in 0..s {
            for px in 0..s {
                for o in 0..co {
                    let (mut acc, mut m) = (bias[o] as f64, (bias[o] as f64).abs());
                    for ky in 0..3 {
                        for kx in 0..3 {
                            let (sy, sx) = (py as isize + ky as isize - 1, px as isize + kx as isize - 1);
                            if sy < 0 || sx < 0 || sy >= s as isize || sx >= s as isize {
                                continue;
                            }
                            for c in 0..cin {
                                let t = w[o * g.k_pad + (ky * 3 + kx) * cin + c] as f64
                                    * src[(sy as usize * s + sx as usize) * cin + c] as f64;
                                acc += t;
                                m += t.abs();
                            }
                        }
                    }
                    y[(py * s + px) * co + o] = acc.max(0.0);
                    mag[(py * s + px) * co + o] = m;
                }
            }
        }
        if !g.pool {
            return (y, mag);
        }
        let h = s / 2;
        let (mut p, mut pm) = (vec![0.0f64; h * h * co], vec![0.0f64; h * h * co]);
        for py in 0..h {
            for px in 0..h {
                for o in 0..co {
                    let at = |dy: usize, dx: usize| ((2 * py + dy) * s + 2 * px + dx) * co + o;
                    let idx = [at(0, 0), at(0, 1), at(1, 0), at(1, 1)];
                    p[(py * h + px) * co + o] = idx.iter().map(|&i| y[i]).fold(f64::MIN, f64::max);
                    pm[(py * h + px) * co + o] = idx.iter().map(|&i| mag[i]).fold(0.0, f64::max);
                }
            }
        }
        (p, pm)
    }

    fn run(g: &ConvGeom, wl: &Weights, src: &[f32], workers: usize) -> Vec<f32> {
        let out_len = g.out_side() * g.out_side() * g.cout;
        let mut dst = vec![f32::NAN; out_len];
        let mut cols = vec![f32::NAN; workers * 2 * g.side * g.k_pad];
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("a 2-thread pool");
        pool.install(|| layer(g, wl, src, &mut dst, &mut cols, 0));
        dst
    }

    #[test]
    fn close_to_the_direct_convolution() {
        if !available() {
            eprintln!("skipped: no AVX-512F on this CPU");
            return;
        }
        let mut rng = Rng::new(11);
        // Odd tile counts, chunks shorter than a tile row (wide outputs on a narrow side),
        // pooled and not, more outputs than inputs and fewer.
        for (side, cin, cout, pool) in [
            (8, 16, 16, false),
            (10, 16, 32, true),
            (6, 16, 32, false),
            (16, 64, 128, true),
            (4, 16, 16, false),
            (14, 48, 48, true),
        ] {
            let g = geom(side, cin, cout, pool);
            assert!(eligible(&g), "{g:?}");
            let mut w = vec![0.0f32; cout * g.k_pad];
            for row in w.chunks_mut(g.k_pad) {
                row[..g.k].iter_mut().for_each(|x| *x = rng.range(-1.0, 1.0));
            }
            let bias: Vec<f32> = (0..cout).map(|_| rng.range(-1.0, 1.0)).collect();
            let src: Vec<f32> = (0..side * side * cin).map(|_| rng.range(0.0, 2.0)).collect();
            let wl = Weights::new(&w, &bias, &g);
            let got = run(&g, &wl, &src, 1);
            let (want, mag) = direct(&g, &w, &bias, &src);
            for (i, ((&y, &x), &m)) in got.iter().zip(&want).zip(&mag).enumerate() {
                // The transforms add a few roundings of the magnitudes to the direct sum's.
                let tol = 1e-6 * m * (g.k as f64).sqrt() * 4.0 + 1e-6;
                assert!((y as f64 - x).abs() <= tol, "{g:?} output {i}: {y} vs {x} (tolerance {tol})");
            }
            // One worker or three (on two threads): the same bits.
            let three = run(&g, &wl, &src, 3);
            assert!(got.iter().zip(&three).all(|(a, b)| a.to_bits() == b.to_bits()), "{g:?}: workers changed bits");
        }
    }

    #[test]
    fn eligibility_rules() {
        assert!(eligible(&geom(128, 64, 64, true)));
        assert!(!eligible(&geom(128, 2, 64, false)), "too few input channels");
        assert!(!eligible(&geom(7, 64, 64, false)), "odd side");
        assert!(!eligible(&geom(8, 64, 24, false)), "outputs not whole registers");
        assert!(!eligible(&geom(2, 16, 128, false)), "one tile's buffers exceed the column slot");
        assert_eq!(chunk_tiles(&geom(16, 128, 128, false)), 8, "a whole tile row fits");
        assert_eq!(chunk_tiles(&geom(6, 16, 32, false)), 1, "one tile at a time");
    }
}
