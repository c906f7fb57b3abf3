//! Winograd F(2x2, 3x3) for the trainer's 3x3 "same" convolutions (stride 1, pad 1), on
//! AVX-512F: the forward pass, and the input gradient, which for a same conv is itself such a
//! convolution (of dY with the flipped, transposed kernel, which `conv::conv2d_backward` builds).
//!
//! Per sample and per block of [`BLOCK_TILES`] tiles (2 x 2 output pixels each, in row order):
//! the input transform `V = B^T d B` of every tile's 4 x 4 input patch, per
//! channel, written straight into the GEMM's B panel layout; 16 GEMMs `M_xi = U_xi V_xi`
//! (`U = G g G^T`, the transformed weights, packed once per call); the output transform
//! `Y = A^T M A`, stored (or added) into the output rows. A 3x3 conv's 9 multiply-adds per
//! output pixel and channel pair become 16 per 4 pixels: 2.25x fewer, the transforms being
//! additions. The transforms run on 16 tiles at once (32 pixels of a row, or two rows of 16): the
//! image's width must be 16 or a multiple of 32.
//!
//! The weight gradient ([`transformed_weight_grad`]) works in the same domain with the 16 positions as the
//! vector lanes: per tile, the input patch's `B^T d B` and the output gradient's `A dY A^T` (a
//! 4 x 4 from 2 x 2) are one vector each, `dU[m][c] += dM[m] * V[c]` is one fused multiply-add
//! per tile, channel pair and 16 positions (no lane sums); the batch's dU is summed and
//! `dW = G^T dU G` taken once per backward call ([`fold_weight_grad`]).
//!
//! Every sum's order is fixed by the shape, so the bits do not depend on threads (each sample is
//! one task's). They differ from the GEMM route's by rounding: the transforms add inputs before
//! the products. Tested against `reference::conv2d_forward` (here and through `conv`'s tests).

use super::ConvShape;
use crate::buffers::Scratch;
use crate::kernels::simd::{self, packed, Isa};
use std::prelude::v1::*;

/// Tiles per block (one GEMM panel of 48 columns): the block's transformed input and products
/// (16 x channels x 48 floats each, 192 KB apiece for 64 channels) stay in L2 beside the 16
/// packed weight matrices.
pub const BLOCK_TILES: usize = 48;

/// Fewest input channels the kernel takes: the GEMMs' inner dimension (conv1's 2 channels
/// would leave the 16 GEMMs almost empty).
pub const MIN_CHANNELS: usize = 16;

/// `G` of F(2x2, 3x3): `U = G g G^T`.
const G: [[f64; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];

/// True if this machine runs the kernel: AVX-512F, and `HOMNET_NO_WINOGRAD` not set (std; it
/// sends every conv back to the GEMM route, for comparison).
pub fn available() -> bool {
    #[cfg(feature = "std")]
    {
        use core::sync::atomic::{AtomicU8, Ordering};
        static OFF: AtomicU8 = AtomicU8::new(0); // 0 unknown, 1 on, 2 off
        let off = match OFF.load(Ordering::Relaxed) {
            0 => {
                let off = crate::kernels::simd::env_set(c"HOMNET_NO_WINOGRAD");
                OFF.store(if off { 2 } else { 1 }, Ordering::Relaxed);
                off
            }
            v => v == 2,
        };
        !off && simd::available(Isa::Avx512)
    }
    #[cfg(not(feature = "std"))]
    {
        simd::available(Isa::Avx512)
    }
}

/// Whether this kernel computes `s`: 3x3, stride 1, pad 1, at least [`MIN_CHANNELS`] input
/// channels, a width of 16 or a multiple of 32, and [`available`].
pub fn eligible(s: &ConvShape) -> bool {
    s.kh == 3
        && s.kw == 3
        && s.stride == 1
        && s.pad == 1
        && s.c >= MIN_CHANNELS
        && (s.w.is_multiple_of(32) || s.w == 16)
        && available()
}

/// A conv's transformed weights: `U_xi` (xi = 4 a + b) as packed GEMM operands, [M, C] each.
pub struct Weights {
    m: usize,
    c: usize,
    u: Vec<packed::PackedA>,
}

impl core::fmt::Debug for Weights {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "nchw::winograd::Weights {{ m: {}, c: {} }}", self.m, self.c)
    }
}

impl Weights {
    /// `U_xi[m][c] = sum G[a][ky] w[m][c][ky][kx] G[b][kx]` from `w` [M, C, 3, 3], in f64
    /// rounded once to f32.
    ///
    /// # Panics
    /// If `s` is not [`eligible`] or `w` is short.
    pub fn new(s: &ConvShape, w: &[f32]) -> Weights {
        assert!(eligible(s) && w.len() >= s.m * s.c * 9, "winograd::Weights: shape not eligible");
        let (m, c) = (s.m, s.c);
        let mut ux = vec![0.0f32; m * c];
        let u = (0..16)
            .map(|xi| {
                let (a, b) = (xi / 4, xi % 4);
                for (o, g) in ux.iter_mut().zip(w.chunks_exact(9)) {
                    let mut acc = 0.0f64;
                    for ky in 0..3 {
                        for kx in 0..3 {
                            acc += G[a][ky] * g[ky * 3 + kx] as f64 * G[b][kx];
                        }
                    }
                    *o = acc as f32;
                }
                packed::PackedA::new(Isa::Avx512, m, c, &ux, c, 1)
            })
            .collect();
        Weights { m, c, u }
    }
}

/// y\[M, H, W\] (+)= conv(x \[C, H, W\], w) for one sample, with `u` = `Weights::new(s, w)`;
/// `scratch` is grown as needed and may be reused across calls.
///
/// # Panics
/// If `s` is not [`eligible`], `u` is another shape's, or a slice is short.
// Off x86_64 nothing is eligible and the kernels are compiled out, which leaves arguments unread.
#[cfg_attr(not(target_arch = "x86_64"), allow(unused_variables))]
pub fn conv(s: &ConvShape, u: &Weights, x: &[f32], y: &mut [f32], accumulate: bool, scratch: &mut Scratch) {
    assert!(eligible(s) && u.m == s.m && u.c == s.c && u.u.len() == 16, "winograd::conv: shape");
    assert!(x.len() >= s.c * s.h * s.w && y.len() >= s.m * s.h * s.w, "winograd::conv: slices");
    let nr = packed::panel_width(Isa::Avx512);
    // Whole vectors of 16 tiles (at 16 px a vector is two tile rows; past the last row, the
    // tiles read zeros and their outputs are dropped).
    let tiles = ((s.w / 2) * s.h.div_ceil(2)).next_multiple_of(16);
    let tb = BLOCK_TILES.min(tiles);
    let panels = tb.div_ceil(nr);
    let (v_len, m_len) = (16 * panels * s.c * nr, 16 * s.m * tb);
    // 16 floats of slack to start both buffers on a 64-byte line.
    if scratch.len() < v_len + m_len + 32 {
        *scratch = Scratch::new(v_len + m_len + 32);
    }
    let skip = scratch.as_ptr().align_offset(64).min(16);
    let (v, mb) = scratch[skip..].split_at_mut(v_len.next_multiple_of(16));
    for t0 in (0..tiles).step_by(tb) {
        let nt = tb.min(tiles - t0);
        #[cfg(target_arch = "x86_64")]
        // SAFETY: AVX-512F is available (eligible); the slices hold the shape (asserted) and the
        // buffers the block (sized above).
        unsafe {
            avx512::input_transform(s, x, t0, nt, panels, v)
        };
        for (xi, ux) in u.u.iter().enumerate() {
            // SAFETY: the ISA is available; V_xi holds the block's panels; M_xi is m rows of tb.
            unsafe {
                packed::gemm_panels(ux, nt, &v[xi * panels * s.c * nr..], mb[xi * s.m * tb..].as_mut_ptr(), tb, false)
            };
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as for the input transform.
        unsafe {
            avx512::output_transform(s, mb, tb, t0, nt, y, accumulate)
        };
    }
}

/// Tiles per block of the weight gradient: the block's transformed input and output gradient
/// (channels x tiles x 16 floats each: 256 KB apiece for 64 channels) stay in L2 while the
/// channel tiles pass over them.
pub const WGRAD_TILES: usize = 64;

/// Output channels per register tile of the weight gradient (the channel counts must be whole
/// tiles of it; input channels run in tiles of 6 and a remainder).
const WGRAD_TILE_M: usize = 4;

/// Whether [`transformed_weight_grad`] computes `s`'s weight gradient: [`eligible`], and output channels in
/// whole tiles of 4.
pub fn weight_grad_eligible(s: &ConvShape) -> bool {
    eligible(s) && s.m.is_multiple_of(WGRAD_TILE_M)
}

/// dU\[M, C, 16\] (+)= one sample's weight gradient in the transformed domain: the sum over
/// tiles of `A dY A^T` times `B^T d B`, position by position (a batch's samples accumulate here;
/// [`fold_weight_grad`] turns the sum into dW once).
///
/// # Panics
/// If `s` is not [`weight_grad_eligible`] or a slice is short.
// Off x86_64 nothing is eligible and the kernels are compiled out, which leaves arguments unread.
#[cfg_attr(not(target_arch = "x86_64"), allow(unused_variables))]
pub fn transformed_weight_grad(
    s: &ConvShape,
    x: &[f32],
    dy: &[f32],
    du: &mut [f32],
    accumulate: bool,
    scratch: &mut Scratch,
) {
    assert!(weight_grad_eligible(s), "winograd::transformed_weight_grad: shape not eligible");
    assert!(x.len() >= s.c * s.h * s.w && dy.len() >= s.m * s.h * s.w && du.len() >= s.m * s.c * 16);
    let tiles = (s.w / 2) * s.h.div_ceil(2);
    let tb = WGRAD_TILES.min(tiles);
    let (v_len, d_len) = (s.c * tb * 16, s.m * tb * 16);
    if scratch.len() < v_len + d_len + 16 {
        *scratch = Scratch::new(v_len + d_len + 16);
    }
    let skip = scratch.as_ptr().align_offset(64).min(16);
    let (v, rest) = scratch[skip..].split_at_mut(v_len);
    let dm = &mut rest[..d_len];
    let du = &mut du[..s.m * s.c * 16];
    if !accumulate {
        du.fill(0.0);
    }
    for t0 in (0..tiles).step_by(tb) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: AVX-512F is available (eligible); the slices hold the shape (asserted) and the
        // buffers the block (sized above).
        unsafe {
            let nt = tb.min(tiles - t0);
            avx512::input_patches(s, x, t0, nt, tb, v);
            avx512::output_grad_patches(s, dy, t0, nt, tb, dm);
            avx512::accumulate_products(s, v, dm, nt, tb, du);
        }
    }
}

/// dW\[M, C, 3, 3\] += G^T dU G for the transformed gradient `du` \[M, C, 16\], in f64 (G^T dU
/// first, then times G).
pub fn fold_weight_grad(s: &ConvShape, du: &[f32], dw: &mut [f32]) {
    for (g, u) in dw[..s.m * s.c * 9].chunks_exact_mut(9).zip(du.chunks_exact(16)) {
        let mut t = [[0.0f64; 4]; 3];
        for (ky, tk) in t.iter_mut().enumerate() {
            for (b, tb) in tk.iter_mut().enumerate() {
                *tb = (0..4).map(|a| G[a][ky] * u[4 * a + b] as f64).sum();
            }
        }
        for (ky, tk) in t.iter().enumerate() {
            for kx in 0..3 {
                let v: f64 = (0..4).map(|b| tk[b] * G[b][kx]).sum();
                g[ky * 3 + kx] += v as f32;
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::ConvShape;
    use crate::kernels::simd::avx512::{lanes, EVEN_LANES, INTERLEAVE_HIGH, INTERLEAVE_LOW, ODD_LANES};
    use core::arch::x86_64::*;

    /// Lane 4 a + k of the row stage `B^T d` reads rows i1(a) and i2(a) (i1 + s i2), and lane
    /// 4 a + b of the column stage columns i1(b) and i2(b): B^T's rows are d0 - d2, d1 + d2,
    /// d2 - d1, d1 - d3.
    const ROW_1: [i32; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 4, 5, 6, 7];
    const ROW_2: [i32; 16] = [8, 9, 10, 11, 8, 9, 10, 11, 4, 5, 6, 7, 12, 13, 14, 15];
    const ROW_SIGN: [f32; 16] = [-1., -1., -1., -1., 1., 1., 1., 1., -1., -1., -1., -1., -1., -1., -1., -1.];
    const COL_1: [i32; 16] = [0, 1, 2, 1, 4, 5, 6, 5, 8, 9, 10, 9, 12, 13, 14, 13];
    const COL_2: [i32; 16] = [2, 2, 1, 3, 6, 6, 5, 7, 10, 10, 9, 11, 14, 14, 13, 15];
    const COL_SIGN: [f32; 16] = [-1., 1., -1., -1., -1., 1., -1., -1., -1., 1., -1., -1., -1., 1., -1., -1.];

    /// `A e A^T` of a 2 x 2 patch e (lanes 2 i + j): lane 4 a + b is the sum over (i, j) of
    /// A\[a\]\[i\] A\[b\]\[j\] e_ij, A's rows (1, 0), (1, 1), (1, -1), (0, -1): coefficient vector
    /// `OUT_COEF[2 i + j]`.
    const fn out_coef() -> [[f32; 16]; 4] {
        const A: [[f32; 2]; 4] = [[1., 0.], [1., 1.], [1., -1.], [0., -1.]];
        let mut k = [[0.0f32; 16]; 4];
        let mut e = 0;
        while e < 4 {
            let (i, j) = (e / 2, e % 2);
            let mut l = 0;
            while l < 16 {
                k[e][l] = A[l / 4][i] * A[l % 4][j];
                l += 1;
            }
            e += 1;
        }
        k
    }
    const OUT_COEF: [[f32; 16]; 4] = out_coef();

    #[inline]
    #[target_feature(enable = "avx512f")]
    fn vec(v: &[f32; 16]) -> __m512 {
        // SAFETY: 16 f32 are 64 readable bytes.
        unsafe { _mm512_loadu_ps(v.as_ptr()) }
    }

    /// The column mask (bits 0..4 = columns 2 tx - 1 .. 2 tx + 2) of tile column tx.
    #[inline]
    fn columns(tx: usize, tiles_x: usize) -> u16 {
        let mut m = 0b1111u16;
        if tx == 0 {
            m &= !0b0001;
        }
        if tx + 1 == tiles_x {
            m &= !0b1000;
        }
        m
    }

    /// Writes `B^T d B` of tiles `t0..t0 + nt`, 16 positions per vector, into `v`: channel c,
    /// block tile j at `(c * tb + j) * 16`.
    ///
    /// # Safety
    /// AVX-512F present; `x` holds C x H x W floats, W even; `v` holds C * tb * 16 floats, nt <= tb.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn input_patches(s: &ConvShape, x: &[f32], t0: usize, nt: usize, tb: usize, v: &mut [f32]) {
        let (w, h, tiles_x) = (s.w, s.h, s.w / 2);
        let (r1, r2, rs) = (lanes(&ROW_1), lanes(&ROW_2), vec(&ROW_SIGN));
        let (c1, c2, cs) = (lanes(&COL_1), lanes(&COL_2), vec(&COL_SIGN));
        let rows = input_rows(s, t0, nt);
        // SAFETY (whole body): the masked loads read only columns 0..w of rows 0..h; stores stay
        // inside v (the caller's sizes).
        unsafe {
            for ch in 0..s.c {
                let plane = x.as_ptr().add(ch * h * w);
                if ch + 1 < s.c {
                    prefetch_rows::<_MM_HINT_T0>(plane.wrapping_add(h * w), w, rows);
                }
                let out = v.as_mut_ptr().add(ch * tb * 16);
                let (mut ty, mut tx) = (t0 / tiles_x, t0 % tiles_x);
                // Per tile row: where lane 4 i + k of a patch reads (row 2 ty - 1 + i, minus the
                // lane), and which lanes' rows exist.
                let row_at = |ty: usize| {
                    let mut at = [plane; 4];
                    let mut live = 0u16;
                    for (i, a) in at.iter_mut().enumerate() {
                        let iy = (2 * ty + i) as isize - 1;
                        *a = plane.wrapping_offset(iy * w as isize).wrapping_sub(1 + 4 * i);
                        if iy >= 0 && iy < h as isize {
                            live |= 0xF << (4 * i);
                        }
                    }
                    (at, live)
                };
                let (mut at, mut live) = row_at(ty);
                for j in 0..nt {
                    // Lane 4 i + k: row 2 ty - 1 + i, column 2 tx - 1 + k; four independent
                    // masked loads, merged.
                    let cols = columns(tx, tiles_x);
                    let lanes = (cols | cols << 4 | cols << 8 | cols << 12) & live;
                    let ld = |i: usize| _mm512_maskz_loadu_ps(lanes & (0xF << (4 * i)), at[i].wrapping_add(2 * tx));
                    let d01 = _mm512_mask_blend_ps(0x00F0, ld(0), ld(1));
                    let d23 = _mm512_mask_blend_ps(0xF000, ld(2), ld(3));
                    let d = _mm512_mask_blend_ps(0xFF00, d01, d23);
                    let t = _mm512_fmadd_ps(rs, _mm512_permutexvar_ps(r2, d), _mm512_permutexvar_ps(r1, d));
                    let u = _mm512_fmadd_ps(cs, _mm512_permutexvar_ps(c2, t), _mm512_permutexvar_ps(c1, t));
                    _mm512_storeu_ps(out.add(j * 16), u);
                    tx += 1;
                    if tx == tiles_x {
                        (tx, ty) = (0, ty + 1);
                        (at, live) = row_at(ty);
                    }
                }
            }
        }
    }

    /// Writes `A e A^T` of the output gradient's 2 x 2 patches of tiles `t0..t0 + nt` into `dm`:
    /// output channel m, block tile j at `(m * tb + j) * 16`; a tile's second row past the
    /// image's end is zero.
    ///
    /// # Safety
    /// AVX-512F present; `dy` holds M x H x W floats, W even; `dm` holds M * tb * 16 floats, nt <= tb.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn output_grad_patches(s: &ConvShape, dy: &[f32], t0: usize, nt: usize, tb: usize, dm: &mut [f32]) {
        let (w, h, tiles_x) = (s.w, s.h, s.w / 2);
        let k = [vec(&OUT_COEF[0]), vec(&OUT_COEF[1]), vec(&OUT_COEF[2]), vec(&OUT_COEF[3])];
        let lane = [_mm512_set1_epi32(0), _mm512_set1_epi32(1), _mm512_set1_epi32(2), _mm512_set1_epi32(3)];
        let rows = (2 * (t0 / tiles_x), (2 * ((t0 + nt - 1) / tiles_x) + 2).min(h));
        // SAFETY (whole body): the masked loads read columns 0..w of rows 0..h; stores stay
        // inside dm.
        unsafe {
            for m in 0..s.m {
                let plane = dy.as_ptr().add(m * h * w);
                if m + 1 < s.m {
                    prefetch_rows::<_MM_HINT_T0>(plane.wrapping_add(h * w), w, rows);
                }
                let out = dm.as_mut_ptr().add(m * tb * 16);
                let (mut ty, mut tx) = (t0 / tiles_x, t0 % tiles_x);
                for j in 0..nt {
                    // Lanes 0, 1: row 2 ty; lanes 2, 3: row 2 ty + 1, if inside the image.
                    let p = plane.add(2 * ty * w + 2 * tx);
                    let second: __mmask16 = if 2 * ty + 1 < h { 0b1100 } else { 0 };
                    let e = _mm512_mask_blend_ps(
                        0b1100,
                        _mm512_maskz_loadu_ps(0b0011, p),
                        _mm512_maskz_loadu_ps(second, p.wrapping_add(w - 2)),
                    );
                    let mut acc = _mm512_mul_ps(k[0], _mm512_permutexvar_ps(lane[0], e));
                    for l in 1..4 {
                        acc = _mm512_fmadd_ps(k[l], _mm512_permutexvar_ps(lane[l], e), acc);
                    }
                    _mm512_storeu_ps(out.add(j * 16), acc);
                    tx += 1;
                    if tx == tiles_x {
                        (tx, ty) = (0, ty + 1);
                    }
                }
            }
        }
    }

    /// dU\[m\]\[c\] += sum over the block's tiles j of dM\[m\]\[j\] * V\[c\]\[j\] (16 positions per
    /// vector), in register tiles of 4 output x `S` input channels.
    ///
    /// # Safety
    /// AVX-512F present; `v`, `dm` hold the block as written above; `du` holds M x C x 16 floats;
    /// M a multiple of 4.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn accumulate_products(s: &ConvShape, v: &[f32], dm: &[f32], nt: usize, tb: usize, du: &mut [f32]) {
        let c = s.c;
        // Input channels outermost: their 6 rows of V (24 KB at 64 tiles) stay in L1 while
        // the output channels' rows of dM stream from L2.
        let mut c0 = 0;
        while c0 < c {
            let n = (c - c0).min(6);
            for m0 in (0..s.m).step_by(4) {
                // SAFETY: rows m0..m0 + 4 of dm and c0..c0 + n of v hold nt vectors; du's
                // entries (m0.., c0..) exist.
                unsafe {
                    let (vp, dp) = (v.as_ptr().add(c0 * tb * 16), dm.as_ptr().add(m0 * tb * 16));
                    let up = du.as_mut_ptr().add((m0 * c + c0) * 16);
                    match n {
                        6 => products::<6>(vp, dp, tb, nt, up, c),
                        5 => products::<5>(vp, dp, tb, nt, up, c),
                        4 => products::<4>(vp, dp, tb, nt, up, c),
                        3 => products::<3>(vp, dp, tb, nt, up, c),
                        2 => products::<2>(vp, dp, tb, nt, up, c),
                        _ => products::<1>(vp, dp, tb, nt, up, c),
                    }
                }
            }
            c0 += n;
        }
    }

    /// One register tile: 4 output channels (dM rows at `dp`, `tb * 16` apart) x S input
    /// channels (V rows at `vp`), over nt tiles, added to dU at `up` (rows `c * 16` apart).
    ///
    /// # Safety
    /// AVX-512F present; the rows hold nt vectors; dU holds the 4 x S entries.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn products<const S: usize>(vp: *const f32, dp: *const f32, tb: usize, nt: usize, up: *mut f32, c: usize) {
        let z = _mm512_setzero_ps();
        let mut acc = [[z; S]; 4];
        let row = tb * 16;
        // SAFETY: as the caller guarantees.
        unsafe {
            for j in 0..nt {
                let d = [
                    _mm512_loadu_ps(dp.add(j * 16)),
                    _mm512_loadu_ps(dp.add(row + j * 16)),
                    _mm512_loadu_ps(dp.add(2 * row + j * 16)),
                    _mm512_loadu_ps(dp.add(3 * row + j * 16)),
                ];
                #[allow(clippy::needless_range_loop)]
                for q in 0..S {
                    let x = _mm512_loadu_ps(vp.add(q * row + j * 16));
                    for r in 0..4 {
                        acc[r][q] = _mm512_fmadd_ps(d[r], x, acc[r][q]);
                    }
                }
            }
            for (r, ar) in acc.iter().enumerate() {
                for (q, a) in ar.iter().enumerate() {
                    let p = up.add((r * c + q) * 16);
                    _mm512_storeu_ps(p, _mm512_add_ps(_mm512_loadu_ps(p), *a));
                }
            }
        }
    }

    /// The input rows `[first, end)` that tiles `t0..t0 + nt` read (one row above and below).
    fn input_rows(s: &ConvShape, t0: usize, nt: usize) -> (usize, usize) {
        let tx = s.w / 2;
        ((2 * (t0 / tx)).saturating_sub(1), (2 * ((t0 + nt - 1) / tx) + 3).min(s.h))
    }

    /// Prefetches rows `[first, end)` of the plane at `plane` (`w` floats each), 64 bytes apart,
    /// into L1 (for reading) or for writing.
    ///
    /// # Safety
    /// The rows lie inside one allocation (prefetching never faults, but the address must be
    /// computable).
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn prefetch_rows<const HINT: i32>(plane: *const f32, w: usize, (first, end): (usize, usize)) {
        for line in (first * w..end * w).step_by(16) {
            _mm_prefetch::<HINT>(plane.wrapping_add(line).cast());
        }
    }

    /// Writes `V_xi = B^T d B` of tiles `t0..t0 + nt` (tile t at tile row t / (W / 2), column
    /// t % (W / 2); t0 and nt multiples of 16) into `v`: block tile j of channel c, position xi at
    /// `((xi * panels + j / 48) * C + c) * 48 + j % 48`, the GEMM's B panels.
    ///
    /// # Safety
    /// AVX-512F present; `x` holds C x H x W floats, W a multiple of 32; `v` holds
    /// 16 * panels * C * 48 floats with panels * 48 >= nt.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn input_transform(s: &ConvShape, x: &[f32], t0: usize, nt: usize, panels: usize, v: &mut [f32]) {
        let (w, h, c) = (s.w, s.h, s.c);
        let tx = w / 2;
        // At 16 px a vector's second 8 tiles are the next tile row: 2 image rows down.
        let narrow = w == 16;
        let (second, down) = if narrow { (2 * w, 2) } else { (16, 0) };
        let (evens, odds) = (lanes(&EVEN_LANES), lanes(&ODD_LANES));
        let xi_stride = panels * c * 48;
        let rows = input_rows(s, t0, nt);
        let z = _mm512_setzero_ps();
        // SAFETY (whole body): loads stay inside x's rows (columns -1 and w masked off), stores
        // inside v (the caller's sizes).
        unsafe {
            for ch in 0..c {
                let plane = x.as_ptr().add(ch * h * w);
                // The next channel's rows (4 KB for 128-wide rows) one channel ahead: each plane
                // is a new stream for the hardware prefetcher, which starts too late.
                if ch + 1 < c {
                    prefetch_rows::<_MM_HINT_T0>(plane.wrapping_add(h * w), w, rows);
                }
                for j in (0..nt).step_by(16) {
                    let (ty, tx0) = ((t0 + j) / tx, (t0 + j) % tx);
                    // Masks of the four loads (columns -1 and w off): l0 and l1 read the even
                    // and odd columns of the vector's first and second 8 tiles from column
                    // 2 t - 1, l2 and l3 from 2 t + 1.
                    let masks: [__mmask16; 4] = if narrow {
                        [0xFFFE, 0xFFFE, 0x7FFF, 0x7FFF]
                    } else {
                        [
                            if tx0 == 0 { 0xFFFE } else { 0xFFFF },
                            0xFFFF,
                            0xFFFF,
                            if tx0 + 16 == tx { 0x7FFF } else { 0xFFFF },
                        ]
                    };
                    // d[i][k]: input row 2 ty - 1 + i, column 2 t - 1 + k of the 16 tiles.
                    let mut d = [[z; 4]; 4];
                    for (i, di) in d.iter_mut().enumerate() {
                        let iy = (2 * ty + i) as isize - 1;
                        let inside = |r: isize| r >= 0 && r < h as isize;
                        let (first, later) = (inside(iy), inside(iy + down));
                        if !first && !later {
                            continue;
                        }
                        let (f, l): (__mmask16, __mmask16) =
                            (if first { 0xFFFF } else { 0 }, if later { 0xFFFF } else { 0 });
                        let p = plane.wrapping_offset(iy * w as isize).wrapping_add(2 * tx0).wrapping_sub(1);
                        let l0 = _mm512_maskz_loadu_ps(masks[0] & f, p);
                        let l1 = _mm512_maskz_loadu_ps(masks[1] & l, p.wrapping_add(second));
                        let l2 = _mm512_maskz_loadu_ps(masks[2] & f, p.wrapping_add(2));
                        let l3 = _mm512_maskz_loadu_ps(masks[3] & l, p.wrapping_add(second + 2));
                        di[0] = _mm512_permutex2var_ps(l0, evens, l1);
                        di[1] = _mm512_permutex2var_ps(l0, odds, l1);
                        di[2] = _mm512_permutex2var_ps(l2, evens, l3);
                        di[3] = _mm512_permutex2var_ps(l2, odds, l3);
                    }
                    // B^T d: rows combined, then (B^T d) B: columns.
                    let mut t = [[z; 4]; 4];
                    for k in 0..4 {
                        t[0][k] = _mm512_sub_ps(d[0][k], d[2][k]);
                        t[1][k] = _mm512_add_ps(d[1][k], d[2][k]);
                        t[2][k] = _mm512_sub_ps(d[2][k], d[1][k]);
                        t[3][k] = _mm512_sub_ps(d[1][k], d[3][k]);
                    }
                    let dst = v.as_mut_ptr().add(((j / 48) * c + ch) * 48 + j % 48);
                    for (a, ta) in t.iter().enumerate() {
                        let out = [
                            _mm512_sub_ps(ta[0], ta[2]),
                            _mm512_add_ps(ta[1], ta[2]),
                            _mm512_sub_ps(ta[2], ta[1]),
                            _mm512_sub_ps(ta[1], ta[3]),
                        ];
                        for (b, o) in out.into_iter().enumerate() {
                            _mm512_storeu_ps(dst.add((4 * a + b) * xi_stride), o);
                        }
                    }
                }
            }
        }
    }

    /// Turns the products of tiles `t0..t0 + nt` (block tile j's `M_xi[m]` at
    /// `mb[(xi * M + m) * tb + j]`) into output pixels `Y = A^T M A`, stored into (or, with
    /// `accumulate`, added to) y [M, H, W]; a tile's second row past the image's end is dropped.
    ///
    /// # Safety
    /// AVX-512F present; `y` holds M x H x W floats, W a multiple of 32; `mb` holds the block.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn output_transform(
        s: &ConvShape,
        mb: &[f32],
        tb: usize,
        t0: usize,
        nt: usize,
        y: &mut [f32],
        accumulate: bool,
    ) {
        let (w, h) = (s.w, s.h);
        let tx = w / 2;
        // At 16 px a vector's second 8 tiles are the next tile row: the high half of each
        // interleaved row goes 2 image rows down instead of 16 columns right.
        let (second, down) = if w == 16 { (2 * w, 2) } else { (16, 0) };
        let (low, high) = (lanes(&INTERLEAVE_LOW), lanes(&INTERLEAVE_HIGH));
        let xi_stride = s.m * tb;
        let rows = (2 * (t0 / tx), (2 * ((t0 + nt - 1) / tx) + 2).min(h));
        // SAFETY (whole body): loads inside mb's block, stores inside y's rows 0..h.
        unsafe {
            for m in 0..s.m {
                let plane = y.as_mut_ptr().add(m * h * w);
                // The next channel's output rows, fetched for writing one channel ahead.
                if m + 1 < s.m {
                    prefetch_rows::<_MM_HINT_ET0>(plane.wrapping_add(h * w), w, rows);
                }
                for j in (0..nt).step_by(16) {
                    let (ty, tx0) = ((t0 + j) / tx, (t0 + j) % tx);
                    let src = mb.as_ptr().add(m * tb + j);
                    let ld = |xi: usize| _mm512_loadu_ps(src.add(xi * xi_stride));
                    // A^T M: rows combined, then (A^T M) A: columns.
                    let mut sr = [[_mm512_setzero_ps(); 4]; 2];
                    #[allow(clippy::needless_range_loop)]
                    for k in 0..4 {
                        let (m0, m1, m2, m3) = (ld(k), ld(4 + k), ld(8 + k), ld(12 + k));
                        sr[0][k] = _mm512_add_ps(_mm512_add_ps(m0, m1), m2);
                        sr[1][k] = _mm512_sub_ps(_mm512_sub_ps(m1, m2), m3);
                    }
                    for (i, si) in sr.iter().enumerate() {
                        let oy = 2 * ty + i;
                        if oy >= h {
                            continue;
                        }
                        let later = oy + down < h;
                        let y0 = _mm512_add_ps(_mm512_add_ps(si[0], si[1]), si[2]);
                        let y1 = _mm512_sub_ps(_mm512_sub_ps(si[1], si[2]), si[3]);
                        let mut lo = _mm512_permutex2var_ps(y0, low, y1);
                        let mut hi = _mm512_permutex2var_ps(y0, high, y1);
                        let p = plane.add(oy * w + 2 * tx0);
                        if accumulate {
                            lo = _mm512_add_ps(_mm512_loadu_ps(p), lo);
                        }
                        _mm512_storeu_ps(p, lo);
                        if later {
                            if accumulate {
                                hi = _mm512_add_ps(_mm512_loadu_ps(p.add(second)), hi);
                            }
                            _mm512_storeu_ps(p.add(second), hi);
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::reference;
    use crate::rng::Rng;

    fn shape(c: usize, h: usize, w: usize, m: usize) -> ConvShape {
        ConvShape::new(1, c, h, w, m, 3, 3, 1, 1).unwrap()
    }

    fn random(n: usize, rng: &mut Rng) -> Vec<f32> {
        (0..n).map(|_| rng.range(-1.0, 1.0)).collect()
    }

    /// Against the plain loops, on shapes with one and several blocks, odd heights (a last tile
    /// row with one output row), more channels than a K block, and accumulation.
    #[test]
    fn matches_reference() {
        if crate::kernels::skipped("matches_reference", available(), "AVX-512F") {
            return;
        }
        let mut rng = Rng::new(5);
        let mut scratch = Scratch::new(0);
        for &(c, h, w, m) in &[
            (16, 8, 32, 8),
            (64, 13, 64, 24),
            (20, 7, 32, 16),
            (300, 4, 32, 9),
            (32, 30, 128, 16),
            (16, 16, 16, 8),
            (24, 5, 16, 12),
            (16, 1, 16, 4),
        ] {
            let s = shape(c, h, w, m);
            let (x, wt) = (random(c * h * w, &mut rng), random(m * c * 9, &mut rng));
            let mut want = vec![0.0f32; m * h * w];
            reference::conv2d_forward(&s, &x, &wt, None, &mut want);
            let u = Weights::new(&s, &wt);
            let scale = want.iter().fold(0.0f32, |a, v| a.max(v.abs()));
            for accumulate in [false, true] {
                let start = random(m * h * w, &mut rng);
                let mut got = if accumulate { start.clone() } else { vec![f32::NAN; m * h * w] };
                conv(&s, &u, &x, &mut got, accumulate, &mut scratch);
                for (i, (g, r)) in got.iter().zip(&want).enumerate() {
                    let r = if accumulate { r + start[i] } else { *r };
                    assert!((g - r).abs() <= 2e-6 * scale * (c as f32).sqrt(), "{s:?} {accumulate} {i}: {g} vs {r}");
                }
            }
        }
    }

    /// The weight gradient against the plain loops: one and several blocks, odd heights, input
    /// channels in whole and partial tiles of 6, accumulation.
    #[test]
    fn weight_grad_matches_reference() {
        if crate::kernels::skipped("weight_grad_matches_reference", available(), "AVX-512F") {
            return;
        }
        let mut rng = Rng::new(9);
        let mut scratch = Scratch::new(0);
        for &(c, h, w, m) in &[(16, 8, 32, 8), (64, 13, 64, 24), (20, 7, 32, 16), (17, 30, 128, 4), (16, 5, 16, 8)] {
            let s = shape(c, h, w, m);
            let (x, dy) = (random(c * h * w, &mut rng), random(m * h * w, &mut rng));
            let mut want = vec![0.0f32; m * c * 9];
            let wt = vec![0.0f32; m * c * 9];
            reference::conv2d_backward(&s, &x, &wt, &dy, None, &mut want, None);
            let scale = want.iter().fold(0.0f32, |a, v| a.max(v.abs()));
            for accumulate in [false, true] {
                let start = random(m * c * 9, &mut rng);
                let mut got = if accumulate { start.clone() } else { vec![f32::NAN; m * c * 9] };
                // Two samples' worth through the accumulating form: the sum of the first, then
                // the second added, halves of dY (dU is linear in dY).
                let half: Vec<f32> = dy.iter().map(|v| v * 0.5).collect();
                let mut du = vec![f32::NAN; m * c * 16];
                transformed_weight_grad(&s, &x, &half, &mut du, false, &mut scratch);
                transformed_weight_grad(&s, &x, &half, &mut du, true, &mut scratch);
                if !accumulate {
                    got.fill(0.0);
                }
                fold_weight_grad(&s, &du, &mut got);
                for (i, (g, r)) in got.iter().zip(&want).enumerate() {
                    let r = if accumulate { r + start[i] } else { *r };
                    let tol = 4e-6 * scale * ((h * w) as f32).sqrt();
                    assert!((g - r).abs() <= tol, "{s:?} {accumulate} {i}: {g} vs {r}");
                }
            }
        }
    }

    #[test]
    fn eligibility() {
        let ok = shape(16, 8, 32, 8);
        assert_eq!(eligible(&ok), available());
        assert!(!eligible(&shape(15, 8, 32, 8)));
        assert!(!eligible(&shape(16, 8, 48, 8)));
        assert!(!eligible(&shape(16, 8, 8, 8)));
        assert_eq!(eligible(&shape(16, 8, 16, 8)), available());
        assert!(!eligible(&ConvShape::new(1, 16, 8, 32, 8, 3, 3, 2, 1).unwrap()));
        assert!(!eligible(&ConvShape::new(1, 16, 8, 32, 8, 5, 5, 1, 2).unwrap()));
    }
}
