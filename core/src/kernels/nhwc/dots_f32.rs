//! Dot products of f32 rows for the planned forward engine (`infer::f32`), with the bias added.
//!
//! Layout as in [`super::dots_int8`]: weights \[rows\]\[k_pad\], activations \[cols\]\[k_pad\], the
//! same `k_pad` (a multiple of [`LANES`], zero-padded); out[c * rows + r].
//!
//! The order of every floating-point operation is part of the specification, so the result is
//! the same bits on every CPU and with any number of threads: lane i (0..8) accumulates
//! s\[i\] += w\[k\] * x\[k\] for k = i, i + 8, ... (product rounded, then sum rounded: no fused
//! multiply-add), then out = ((s0 + s4) + (s1 + s5)) + ((s2 + s6) + (s3 + s7)) + bias.
//! [`dots_reference`] writes that order as plain loops; the AVX2 kernel performs the same
//! operations on 4 x 2 tiles of (row, column) pairs with the eight lanes in one register, which
//! only changes which outputs are in flight at once. On Zen-class cores a separate multiply and
//! add run on different pipes, so leaving out FMA costs no throughput there.
//!
//! The AVX-512 kernel keeps that order too: a zmm register holds the eight lanes of two
//! columns (one per 256-bit half) against one row's eight weights broadcast to both halves, so
//! each instruction does two columns' work of the AVX2 kernel's; every half is reduced as the
//! AVX2 kernel reduces its register. Which of the two runs a layer shape is chosen by timing
//! both on the first calls of that shape in the process ([`DotsKernel`], std builds;
//! `HOMNET_KERNEL_CHOICE=static` keeps AVX2, as builds without std always do): the bits are the
//! same, so the choice moves only the time.

/// Lanes of partial sums per dot product; `k_pad` must be a multiple of it.
pub const LANES: usize = 8;

/// The specification: out[c * rows + r] = dot(w\[r\], x\[c\]) + bias\[r\] in the order above.
pub fn dots_reference(w: &[f32], rows: usize, x: &[f32], cols: usize, k_pad: usize, bias: &[f32], out: &mut [f32]) {
    for c in 0..cols {
        let xc = &x[c * k_pad..][..k_pad];
        for r in 0..rows {
            let wr = &w[r * k_pad..][..k_pad];
            let mut s = [0.0f32; LANES];
            for (a, b) in wr.chunks_exact(LANES).zip(xc.chunks_exact(LANES)) {
                for i in 0..LANES {
                    s[i] += a[i] * b[i];
                }
            }
            out[c * rows + r] = ((s[0] + s[4]) + (s[1] + s[5])) + ((s[2] + s[6]) + (s[3] + s[7])) + bias[r];
        }
    }
}

/// A kernel that computes [`dots`] (all give [`dots_reference`]'s bits).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DotsKernel {
    /// [`dots_reference`] itself.
    Portable,
    /// 4 x 2 tiles of 256-bit registers.
    Avx2,
    /// 4 x 8 tiles, two columns per 512-bit register.
    Avx512,
}

impl DotsKernel {
    /// The name in `homnet bench` output.
    pub fn name(self) -> &'static str {
        match self {
            DotsKernel::Portable => "portable",
            DotsKernel::Avx2 => "avx2",
            DotsKernel::Avx512 => "avx512",
        }
    }

    /// True if this machine runs the kernel (and the engine's switches allow it).
    pub fn available(self) -> bool {
        use crate::kernels::simd::{available, Isa};
        match self {
            DotsKernel::Portable => true,
            DotsKernel::Avx2 => cfg!(target_arch = "x86_64") && available(Isa::Avx2),
            DotsKernel::Avx512 => cfg!(target_arch = "x86_64") && available(Isa::Avx512),
        }
    }
}

/// The same bits as [`dots_reference`], on the fastest kernel this CPU runs for the shape
/// (rows, k_pad): AVX2, or AVX-512 where it measured faster ([`chosen`]).
pub fn dots(w: &[f32], rows: usize, x: &[f32], cols: usize, k_pad: usize, bias: &[f32], out: &mut [f32]) {
    assert!(k_pad.is_multiple_of(LANES));
    assert!(w.len() >= rows * k_pad && x.len() >= cols * k_pad && out.len() >= rows * cols && bias.len() >= rows);
    if !DotsKernel::Avx2.available() {
        return dots_reference(w, rows, x, cols, k_pad, bias, out);
    }
    if !DotsKernel::Avx512.available() {
        dots_with(DotsKernel::Avx2, w, rows, x, cols, k_pad, bias, out);
        return;
    }
    #[cfg(feature = "std")]
    let timed = MEASURED.run((rows, k_pad), cols, |k| {
        dots_with(TIMED[k], w, rows, x, cols, k_pad, bias, out);
    });
    #[cfg(feature = "std")]
    if timed.is_some() {
        return;
    }
    dots_with(DotsKernel::Avx2, w, rows, x, cols, k_pad, bias, out);
}

/// [`dots`] on `kernel`; false (and `out` untouched) if this machine cannot run it.
///
/// # Panics
/// As [`dots`], on short slices or a `k_pad` that is not a multiple of [`LANES`].
#[allow(clippy::too_many_arguments)]
pub fn dots_with(
    kernel: DotsKernel,
    w: &[f32],
    rows: usize,
    x: &[f32],
    cols: usize,
    k_pad: usize,
    bias: &[f32],
    out: &mut [f32],
) -> bool {
    assert!(k_pad.is_multiple_of(LANES));
    assert!(w.len() >= rows * k_pad && x.len() >= cols * k_pad && out.len() >= rows * cols && bias.len() >= rows);
    if !kernel.available() {
        return false;
    }
    match kernel {
        DotsKernel::Portable => dots_reference(w, rows, x, cols, k_pad, bias, out),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: AVX2 is available (checked above); sizes asserted above.
        DotsKernel::Avx2 => unsafe { avx2::dots(w, rows, x, cols, k_pad, bias, out) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: AVX-512F is available (checked above); sizes asserted above.
        DotsKernel::Avx512 => unsafe { avx512::dots(w, rows, x, cols, k_pad, bias, out) },
        #[allow(unreachable_patterns)]
        _ => return false,
    }
    true
}

/// The kernel [`dots`] runs for shape (rows, k_pad) from now on in this process: the measured
/// one once that shape has been timed, else (not yet seen, being timed, or
/// `HOMNET_KERNEL_CHOICE=static`) the static choice, AVX2 where the CPU has it.
pub fn chosen(rows: usize, k_pad: usize) -> DotsKernel {
    #[cfg(feature = "std")]
    if let Some(k) = MEASURED.chosen(rows, k_pad).filter(|_| DotsKernel::Avx2.available()) {
        return TIMED[k];
    }
    let _ = (rows, k_pad);
    static_kernel()
}

/// The kernel [`dots`] runs where nothing is measured: AVX2 where the CPU has it.
pub fn static_kernel() -> DotsKernel {
    if DotsKernel::Avx2.available() {
        DotsKernel::Avx2
    } else {
        DotsKernel::Portable
    }
}

/// The per-shape choice between the AVX2 (0) and AVX-512 (1) kernels
/// ([`crate::kernels::measured`]).
#[cfg(feature = "std")]
static MEASURED: crate::kernels::measured::Table = crate::kernels::measured::Table::new();

/// [`dots`]'s two timed kernels, in the table's order.
#[cfg(feature = "std")]
const TIMED: [DotsKernel; 2] = [DotsKernel::Avx2, DotsKernel::Avx512];

/// Every (rows, k_pad) shape whose kernel was timed in this process, with the kernel kept
/// (std builds; empty without std).
pub fn measured_choices() -> impl Iterator<Item = (usize, usize, DotsKernel)> {
    #[cfg(feature = "std")]
    return MEASURED.entries().map(|(rows, k_pad, k)| (rows, k_pad, TIMED[k]));
    #[cfg(not(feature = "std"))]
    core::iter::empty()
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use core::arch::x86_64::*;

    /// ((s0 + s4) + (s1 + s5)) + ((s2 + s6) + (s3 + s7)) of the eight lanes.
    #[inline]
    #[target_feature(enable = "avx2")]
    pub(super) fn reduce(v: __m256) -> f32 {
        let u = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        // [u0 + u1, u1 + u0, u2 + u3, u3 + u2]: addition is commutative, so lanes 0 and 2 hold
        // exactly (s0 + s4) + (s1 + s5) and (s2 + s6) + (s3 + s7).
        let p = _mm_add_ps(u, _mm_shuffle_ps(u, u, 0b10_11_00_01));
        _mm_cvtss_f32(_mm_add_ss(p, _mm_movehl_ps(p, p)))
    }

    /// An R x C tile: rows r..r+R of w against columns c..c+C of x, accumulators in registers.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn tile<const R: usize, const C: usize>(
        w: &[f32],
        x: &[f32],
        (rows, k_pad): (usize, usize),
        (r, c): (usize, usize),
        bias: &[f32],
        out: &mut [f32],
    ) {
        let (wp, xp) = (w[r * k_pad..(r + R) * k_pad].as_ptr(), x[c * k_pad..(c + C) * k_pad].as_ptr());
        let mut acc = [[_mm256_setzero_ps(); C]; R];
        let mut k = 0;
        while k < k_pad {
            let mut xv = [_mm256_setzero_ps(); C];
            for (j, v) in xv.iter_mut().enumerate() {
                // SAFETY: j < C and k + 8 <= k_pad: inside the C columns sliced above.
                *v = unsafe { _mm256_loadu_ps(xp.add(j * k_pad + k)) };
            }
            for (i, a) in acc.iter_mut().enumerate() {
                // SAFETY: i < R and k + 8 <= k_pad: inside the R rows sliced above.
                let wv = unsafe { _mm256_loadu_ps(wp.add(i * k_pad + k)) };
                for (aj, &xj) in a.iter_mut().zip(&xv) {
                    *aj = _mm256_add_ps(*aj, _mm256_mul_ps(wv, xj));
                }
            }
            k += 8;
        }
        for (i, a) in acc.iter().enumerate() {
            for (j, &v) in a.iter().enumerate() {
                out[(c + j) * rows + r + i] = reduce(v) + bias[r + i];
            }
        }
    }

    /// 4 x 2 tiles, then the edges with smaller tiles of the same kind.
    #[target_feature(enable = "avx2")]
    pub unsafe fn dots(w: &[f32], rows: usize, x: &[f32], cols: usize, k_pad: usize, bias: &[f32], out: &mut [f32]) {
        let dims = (rows, k_pad);
        // SAFETY (every tile): AVX2 is enabled in this function; the tile's rows and
        // columns lie inside the slices (r + rn <= rows, c + cn <= cols).
        unsafe { tiles_4x2!(rows, cols, (r, c) => tile[](w, x, dims, (r, c), bias, out)) }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use core::arch::x86_64::*;

    /// Eight floats at `p`, in both 256-bit halves.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn both_halves(p: *const f32) -> __m512 {
        // SAFETY: the caller's promise: 8 floats at p.
        _mm512_castpd_ps(_mm512_broadcast_f64x4(_mm256_castps_pd(unsafe { _mm256_loadu_ps(p) })))
    }

    /// Eight floats at `lo` in the low half, eight at `hi` in the high half.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn halves(lo: *const f32, hi: *const f32) -> __m512 {
        // SAFETY: the caller's promise: 8 floats at each.
        let (l, h) = unsafe { (_mm256_loadu_ps(lo), _mm256_loadu_ps(hi)) };
        _mm512_castpd_ps(_mm512_insertf64x4(_mm512_castpd256_pd512(_mm256_castps_pd(l)), _mm256_castps_pd(h), 1))
    }

    /// An R-row x P-column-pair tile over columns c .. c + cn (cn is 2P or 2P - 1: an odd last
    /// column is computed twice, in both halves, and stored once).
    #[inline]
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize, const P: usize>(
        w: &[f32],
        x: &[f32],
        (rows, k_pad): (usize, usize),
        (r, c, cn): (usize, usize, usize),
        bias: &[f32],
        out: &mut [f32],
    ) {
        let (wp, xp) = (w[r * k_pad..(r + R) * k_pad].as_ptr(), x[c * k_pad..(c + cn) * k_pad].as_ptr());
        let second = |p: usize| if 2 * p + 1 < cn { 2 * p + 1 } else { 2 * p };
        let mut acc = [[_mm512_setzero_ps(); P]; R];
        let mut k = 0;
        while k < k_pad {
            let mut xv = [_mm512_setzero_ps(); P];
            for (p, v) in xv.iter_mut().enumerate() {
                // SAFETY: columns 2p and second(p) < cn, k + 8 <= k_pad: inside the sliced columns.
                *v = unsafe { halves(xp.add(2 * p * k_pad + k), xp.add(second(p) * k_pad + k)) };
            }
            for (i, a) in acc.iter_mut().enumerate() {
                // SAFETY: i < R and k + 8 <= k_pad: inside the R rows sliced above.
                let wv = unsafe { both_halves(wp.add(i * k_pad + k)) };
                for (aj, &xj) in a.iter_mut().zip(&xv) {
                    *aj = _mm512_add_ps(*aj, _mm512_mul_ps(wv, xj));
                }
            }
            k += 8;
        }
        for (i, a) in acc.iter().enumerate() {
            for (p, &v) in a.iter().enumerate() {
                let lo = _mm512_castps512_ps256(v);
                let hi = _mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(v), 1));
                out[(c + 2 * p) * rows + r + i] = super::avx2::reduce(lo) + bias[r + i];
                if 2 * p + 1 < cn {
                    out[(c + 2 * p + 1) * rows + r + i] = super::avx2::reduce(hi) + bias[r + i];
                }
            }
        }
    }

    /// 4 x 8 tiles (4 column pairs), then the edges with smaller tiles of the same kind.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn dots(w: &[f32], rows: usize, x: &[f32], cols: usize, k_pad: usize, bias: &[f32], out: &mut [f32]) {
        let dims = (rows, k_pad);
        let mut c = 0;
        while c < cols {
            let cn = (cols - c).min(8);
            let mut r = 0;
            while r < rows {
                let rn = (rows - r).min(4);
                let at = (r, c, cn);
                // SAFETY (every tile): AVX-512F is enabled here; rows r..r + rn <= rows and
                // columns c..c + cn <= cols lie inside the slices.
                unsafe {
                    match (rn, cn.div_ceil(2)) {
                        (4, 4) => tile::<4, 4>(w, x, dims, at, bias, out),
                        (4, 3) => tile::<4, 3>(w, x, dims, at, bias, out),
                        (4, 2) => tile::<4, 2>(w, x, dims, at, bias, out),
                        (4, _) => tile::<4, 1>(w, x, dims, at, bias, out),
                        (3, 4) => tile::<3, 4>(w, x, dims, at, bias, out),
                        (3, 3) => tile::<3, 3>(w, x, dims, at, bias, out),
                        (3, 2) => tile::<3, 2>(w, x, dims, at, bias, out),
                        (3, _) => tile::<3, 1>(w, x, dims, at, bias, out),
                        (2, 4) => tile::<2, 4>(w, x, dims, at, bias, out),
                        (2, 3) => tile::<2, 3>(w, x, dims, at, bias, out),
                        (2, 2) => tile::<2, 2>(w, x, dims, at, bias, out),
                        (2, _) => tile::<2, 1>(w, x, dims, at, bias, out),
                        (_, 4) => tile::<1, 4>(w, x, dims, at, bias, out),
                        (_, 3) => tile::<1, 3>(w, x, dims, at, bias, out),
                        (_, 2) => tile::<1, 2>(w, x, dims, at, bias, out),
                        _ => tile::<1, 1>(w, x, dims, at, bias, out),
                    }
                }
                r += rn;
            }
            c += cn;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use std::prelude::v1::*;

    #[test]
    fn fast_dots_equal_the_reference_bit_for_bit() {
        let mut rng = Rng::new(11);
        for &(rows, cols, k_pad) in
            &[(1, 1, 8), (3, 5, 32), (4, 2, 64), (7, 3, 288), (64, 9, 576), (5, 1, 1152), (8, 1, 128)]
        {
            let w: Vec<f32> = (0..rows * k_pad).map(|_| rng.range(-1.0, 1.0)).collect();
            // Wide dynamic range, so any change of summation order would show in the low bits.
            let x: Vec<f32> = (0..cols * k_pad).map(|i| rng.range(-1.0, 1.0) * [1.0, 1e3, 1e-3][i % 3]).collect();
            let bias: Vec<f32> = (0..rows).map(|_| rng.range(-2.0, 2.0)).collect();
            let (mut a, mut b) = (vec![f32::NAN; rows * cols], vec![0.0; rows * cols]);
            dots_reference(&w, rows, &x, cols, k_pad, &bias, &mut a);
            dots(&w, rows, &x, cols, k_pad, &bias, &mut b);
            let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
            assert_eq!(bits(&a), bits(&b), "{rows}x{cols}x{k_pad}");
            for kernel in [DotsKernel::Portable, DotsKernel::Avx2, DotsKernel::Avx512] {
                let mut c = vec![f32::NAN; rows * cols];
                if dots_with(kernel, &w, rows, &x, cols, k_pad, &bias, &mut c) {
                    assert_eq!(bits(&a), bits(&c), "{} {rows}x{cols}x{k_pad}", kernel.name());
                }
            }
        }
    }

    /// The AVX-512 kernel on every tile shape of its edges (1-4 rows, 1-8 columns, odd and
    /// even), against the reference bit for bit.
    #[test]
    fn the_avx512_kernel_equals_the_reference_on_every_edge_tile() {
        if crate::kernels::skipped("the AVX-512 f32 dots", DotsKernel::Avx512.available(), "AVX-512F") {
            return;
        }
        let mut rng = Rng::new(12);
        for rows in 1..=9 {
            for cols in 1..=17 {
                let k_pad = 8 * (1 + (rows + cols) % 5);
                let w: Vec<f32> = (0..rows * k_pad).map(|_| rng.range(-1.0, 1.0)).collect();
                let x: Vec<f32> = (0..cols * k_pad).map(|i| rng.range(-1.0, 1.0) * [1.0, 1e4, 1e-4][i % 3]).collect();
                let bias: Vec<f32> = (0..rows).map(|_| rng.range(-2.0, 2.0)).collect();
                let (mut a, mut b) = (vec![0.0; rows * cols], vec![f32::NAN; rows * cols]);
                dots_reference(&w, rows, &x, cols, k_pad, &bias, &mut a);
                assert!(dots_with(DotsKernel::Avx512, &w, rows, &x, cols, k_pad, &bias, &mut b));
                let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
                assert_eq!(bits(&a), bits(&b), "{rows}x{cols}x{k_pad}");
            }
        }
    }

    /// The measured choice times a shape on its first calls and then keeps its kernel, and
    /// `dots` keeps the reference's bits throughout.
    #[cfg(feature = "std")]
    #[test]
    fn a_shape_is_timed_once_and_its_kernel_kept() {
        let (rows, cols, k_pad) = (12, 40, 200);
        let mut rng = Rng::new(13);
        let w: Vec<f32> = (0..rows * k_pad).map(|_| rng.range(-1.0, 1.0)).collect();
        let x: Vec<f32> = (0..cols * k_pad).map(|_| rng.range(-1.0, 1.0)).collect();
        let bias = vec![0.25; rows];
        let mut a = vec![0.0; rows * cols];
        dots_reference(&w, rows, &x, cols, k_pad, &bias, &mut a);
        // The calls that time the two kernels, and more after the choice: all the same bits.
        for call in 0..2 * crate::kernels::measured::TIMED_CALLS + 3 {
            if call < 2 * crate::kernels::measured::TIMED_CALLS {
                assert!(measured_choices().all(|(r, k, _)| (r, k) != (rows, k_pad)), "chosen before call {call}");
            }
            let mut b = vec![f32::NAN; rows * cols];
            dots(&w, rows, &x, cols, k_pad, &bias, &mut b);
            let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
            assert_eq!(bits(&a), bits(&b), "call {call}");
        }
        let timed = measured_choices().find(|&(r, k, _)| (r, k) == (rows, k_pad));
        let both = DotsKernel::Avx512.available() && DotsKernel::Avx2.available();
        let stat = std::env::var("HOMNET_KERNEL_CHOICE").is_ok_and(|v| v == "static");
        if both && !stat {
            let (_, _, kind) = timed.expect("the shape was timed");
            assert!(matches!(kind, DotsKernel::Avx2 | DotsKernel::Avx512));
            assert_eq!(chosen(rows, k_pad), kind);
        } else {
            assert!(timed.is_none());
        }
    }

    #[test]
    fn reference_follows_the_stated_order() {
        // k = 16: lane i sums w[i] x[i] + w[i + 8] x[i + 8]; check against the formula by hand.
        let w: Vec<f32> = (0..16).map(|i| 1.0 + i as f32 * 0.1).collect();
        let x: Vec<f32> = (0..16).map(|i| if i % 2 == 0 { 1e7 } else { 1e-3 }).collect();
        let mut s = [0.0f32; 8];
        for i in 0..8 {
            s[i] = w[i] * x[i];
            s[i] += w[i + 8] * x[i + 8];
        }
        let want = ((s[0] + s[4]) + (s[1] + s[5])) + ((s[2] + s[6]) + (s[3] + s[7])) + 0.5;
        let mut got = [0.0f32];
        dots_reference(&w, 1, &x, 1, 16, &[0.5], &mut got);
        assert_eq!(got[0].to_bits(), want.to_bits());
    }
}
