//! The AVX-512F micro-kernel: an 8 x 48 tile of C in 24 zmm accumulators. Per k step: 3 loads
//! of B, 8 broadcasts of A, 24 FMAs. Same contract as the AVX2 kernel (the driver handles edges).

use core::arch::x86_64::*;

const MR: usize = 8;

/// `_mm512_permutex2var_ps` indices over a pair (a, b) of 16-lane vectors (lanes 16.. are b's):
/// the 16 even lanes of the pair (a0 a2 .. a14 b0 b2 .. b14), i.e. a row's even columns.
pub const EVEN_LANES: [i32; 16] = [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30];
/// The 16 odd lanes of the pair: a row's odd columns.
pub const ODD_LANES: [i32; 16] = [1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31];
/// a0 b0 a1 b1 .. a7 b7: the low halves of two vectors interleaved.
pub const INTERLEAVE_LOW: [i32; 16] = [0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23];
/// a8 b8 .. a15 b15: the high halves interleaved.
pub const INTERLEAVE_HIGH: [i32; 16] = [8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31];

/// An index table as a vector.
#[inline]
#[target_feature(enable = "avx512f")]
pub fn lanes(v: &[i32; 16]) -> __m512i {
    // SAFETY: 16 i32 are 64 readable bytes.
    unsafe { _mm512_loadu_si512(v.as_ptr().cast()) }
}
const NR: usize = 48;

/// C[8 x 48] (+)= A panel (kc x 8) * B panel (kc x 48).
///
/// # Safety
/// AVX-512F present; `ap` holds kc*8 and `bp` kc*48 floats; `c` is valid for an 8 x 48 tile
/// at row stride `rsc`.
#[target_feature(enable = "avx512f")]
pub unsafe fn kernel_8x48(kc: usize, ap: *const f32, bp: *const f32, c: *mut f32, rsc: usize, load_c: bool) {
    let mut acc = [[_mm512_setzero_ps(); 3]; MR];
    // SAFETY (whole body): offsets stay inside the panels and the tile, as documented.
    unsafe {
        let (mut a, mut b) = (ap, bp);
        for _ in 0..kc {
            let b0 = _mm512_loadu_ps(b);
            let b1 = _mm512_loadu_ps(b.add(16));
            let b2 = _mm512_loadu_ps(b.add(32));
            for (r, row) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_ps(*a.add(r));
                row[0] = _mm512_fmadd_ps(av, b0, row[0]);
                row[1] = _mm512_fmadd_ps(av, b1, row[1]);
                row[2] = _mm512_fmadd_ps(av, b2, row[2]);
            }
            a = a.add(MR);
            b = b.add(NR);
        }
        for (r, row) in acc.iter().enumerate() {
            let cr = c.add(r * rsc);
            for (v, &x) in row.iter().enumerate() {
                let p = cr.add(16 * v);
                let y = if load_c { _mm512_add_ps(x, _mm512_loadu_ps(p)) } else { x };
                _mm512_storeu_ps(p, y);
            }
        }
    }
}

/// The 16 x 16 transpose of `v` (row r = v\[r\]): lane q of the result's row p is lane p of
/// v\[q\]. Four rounds of 16 shuffles (pairs of floats, pairs of pairs, then 128-bit lanes twice).
#[inline]
#[target_feature(enable = "avx512f")]
pub fn transpose16(v: &[__m512; 16]) -> [__m512; 16] {
    let z = _mm512_setzero_ps();
    // t[2i], t[2i+1]: rows 2i and 2i+1 interleaved (low and high pairs of each 128-bit lane).
    let mut t = [z; 16];
    for i in 0..8 {
        t[2 * i] = _mm512_unpacklo_ps(v[2 * i], v[2 * i + 1]);
        t[2 * i + 1] = _mm512_unpackhi_ps(v[2 * i], v[2 * i + 1]);
    }
    // u[4i + e], 128-bit lane L: rows 4i..4i+4 at column 4 L + e.
    let mut u = [z; 16];
    for i in 0..4 {
        let pd = |x: __m512| _mm512_castps_pd(x);
        let (a, b, c, d) = (pd(t[4 * i]), pd(t[4 * i + 2]), pd(t[4 * i + 1]), pd(t[4 * i + 3]));
        u[4 * i] = _mm512_castpd_ps(_mm512_unpacklo_pd(a, b));
        u[4 * i + 1] = _mm512_castpd_ps(_mm512_unpackhi_pd(a, b));
        u[4 * i + 2] = _mm512_castpd_ps(_mm512_unpacklo_pd(c, d));
        u[4 * i + 3] = _mm512_castpd_ps(_mm512_unpackhi_pd(c, d));
    }
    // Row 4 L + e gathers lane L of u[e], u[4 + e], u[8 + e], u[12 + e].
    let mut out = [z; 16];
    for e in 0..4 {
        let x0 = _mm512_shuffle_f32x4::<0b10_00_10_00>(u[e], u[4 + e]);
        let x1 = _mm512_shuffle_f32x4::<0b11_01_11_01>(u[e], u[4 + e]);
        let y0 = _mm512_shuffle_f32x4::<0b10_00_10_00>(u[8 + e], u[12 + e]);
        let y1 = _mm512_shuffle_f32x4::<0b11_01_11_01>(u[8 + e], u[12 + e]);
        out[e] = _mm512_shuffle_f32x4::<0b10_00_10_00>(x0, y0);
        out[8 + e] = _mm512_shuffle_f32x4::<0b11_01_11_01>(x0, y0);
        out[4 + e] = _mm512_shuffle_f32x4::<0b10_00_10_00>(x1, y1);
        out[12 + e] = _mm512_shuffle_f32x4::<0b11_01_11_01>(x1, y1);
    }
    out
}

/// Packs a transposed block: `dst[p * nr + jj] = src[jj * cs + p]` for p < kc and jj < cols
/// (whole 16 x 16 blocks only: kc and cols multiples of 16), by 16 x 16 register transposes.
///
/// # Safety
/// AVX-512F present; `src` holds column jj's kc floats at `jj * cs`, `dst` kc rows of nr.
#[target_feature(enable = "avx512f")]
pub unsafe fn pack_transposed(src: &[f32], cs: usize, kc: usize, cols: usize, nr: usize, dst: &mut [f32]) {
    debug_assert!(kc.is_multiple_of(16) && cols.is_multiple_of(16) && cols <= nr);
    assert!(cols == 0 || kc == 0 || ((cols - 1) * cs + kc <= src.len() && kc * nr <= dst.len()));
    for j0 in (0..cols).step_by(16) {
        for p0 in (0..kc).step_by(16) {
            // SAFETY: column j0 + q's floats p0..p0+16 lie inside src, row p0 + p's columns
            // j0..j0+16 inside dst (asserted above).
            unsafe {
                let v: [__m512; 16] = core::array::from_fn(|q| _mm512_loadu_ps(src.as_ptr().add((j0 + q) * cs + p0)));
                for (p, row) in transpose16(&v).into_iter().enumerate() {
                    _mm512_storeu_ps(dst.as_mut_ptr().add((p0 + p) * nr + j0), row);
                }
            }
        }
    }
}
