//! Integer kernels of the int8 forward engine: dot products of int8 rows accumulated in int32,
//! and the fused epilogue (bias, fixed-point requantisation, ReLU, clamp to int8).
//!
//! Layout: a weight matrix is \[rows\]\[k_pad\] and an activation matrix \[cols\]\[k_pad\], both int8
//! row-major with the same `k_pad` (a multiple of [`K_ALIGN`], zero-padded), so every dot
//! product runs over contiguous memory. Sums are exact in int32 for k <= 2^17 (|w|, |x| <= 127),
//! so every kernel gives the same bits as the plain loop whatever its order of summation.
//!
//! [`dots_reference`] is the specification; [`dots`] picks the AVX2 kernel where the CPU has it,
//! on AArch64 the NEON kernel (`smull` 8 x 8 -> 16-bit products, `sadalp` pairwise into 32-bit
//! lanes), and on 32-bit Arm with the `arm-dsp` feature (Armv7E-M such as the Cortex-M4/M7, Armv8-M
//! Mainline with the DSP extension) the `SMLAD` kernel: two 16 x 16-bit products and their sum
//! per instruction.

use super::requant::Requant;
use super::{K_ALIGN, MAX_K};
use std::prelude::v1::*;

/// out[c * rows + r] = sum_k w\[r\]\[k\] x\[c\]\[k\] for r < rows, c < cols (plain loops).
pub fn dots_reference(w: &[i8], rows: usize, x: &[i8], cols: usize, k_pad: usize, out: &mut [i32]) {
    for c in 0..cols {
        let xc = &x[c * k_pad..(c + 1) * k_pad];
        for r in 0..rows {
            let wr = &w[r * k_pad..(r + 1) * k_pad];
            out[c * rows + r] = wr.iter().zip(xc).map(|(&a, &b)| a as i32 * b as i32).sum();
        }
    }
}

/// The kernel [`dots`] runs on this CPU for inputs that are all non-negative (`nonneg`: after a
/// ReLU) or not: "vnni", "avx2", "neon", "smlad" or "portable".
pub fn kernel_name(nonneg: bool) -> &'static str {
    let _ = nonneg; // read on x86_64 only
    #[cfg(all(target_arch = "arm", feature = "arm-dsp"))]
    return "smlad";
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    return "neon";
    #[cfg(target_arch = "x86_64")]
    {
        use crate::kernels::simd::{available, vnni_available, Isa};
        if nonneg && vnni_available() {
            #[cfg(feature = "std")]
            if available(Isa::Avx2) && !crate::kernels::measured::static_choice() {
                return "vnni or avx2 (timed per shape)";
            }
            return "vnni";
        }
        if available(Isa::Avx2) {
            return "avx2";
        }
    }
    #[allow(unreachable_code)]
    "portable"
}

/// For inputs >= 0 on a CPU with both AVX-512 VNNI (0) and AVX2 (1), std builds: which of the
/// two runs each (rows, k_pad) shape, chosen by timing them on its first calls
/// ([`crate::kernels::measured`]; the sums are exact integers, the same bits either way).
#[cfg(all(target_arch = "x86_64", feature = "std"))]
static MEASURED: crate::kernels::measured::Table = crate::kernels::measured::Table::new();

/// Every (rows, k_pad) shape whose non-negative-input kernel was timed in this process, with
/// the kernel kept ("vnni" or "avx2"; std builds on x86_64, else empty).
pub fn measured_choices() -> Vec<(usize, usize, &'static str)> {
    #[cfg(all(target_arch = "x86_64", feature = "std"))]
    return MEASURED.entries().map(|(rows, k_pad, k)| (rows, k_pad, ["vnni", "avx2"][k])).collect();
    #[allow(unreachable_code)]
    Vec::new()
}

/// The same as [`dots_reference`], with the fastest kernel this CPU has. When every x is
/// non-negative (activations after ReLU) and the CPU has AVX-512 VNNI, `vpdpbusd` (64 unsigned x
/// signed byte products summed into 16 int32 lanes per instruction); otherwise the AVX2 kernel multiplies unsigned x by signed w
/// directly (`vpmaddubsw`; pairs of products stay below 2 * 127 * 127 < 2^15, so nothing
/// saturates); otherwise it widens both to int16 first.
pub fn dots(w: &[i8], rows: usize, x: &[i8], cols: usize, k_pad: usize, out: &mut [i32]) {
    assert!(k_pad.is_multiple_of(K_ALIGN) && k_pad <= MAX_K);
    assert!(w.len() >= rows * k_pad && x.len() >= cols * k_pad && out.len() >= rows * cols);
    #[cfg(all(target_arch = "arm", feature = "arm-dsp"))]
    return dsp::dots(w, rows, x, cols, k_pad, out);
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    return neon::dots(w, rows, x, cols, k_pad, out);
    #[cfg(target_arch = "x86_64")]
    {
        use crate::kernels::simd::{available, vnni_available, Isa};
        // A branch-free OR over the bytes (vectorised), not an early-exit scan.
        let nonneg = x[..cols * k_pad].iter().fold(0u8, |a, &v| a | v as u8) < 0x80;
        if nonneg && vnni_available() {
            // SAFETY (both kernels): their features are available (checked here); sizes
            // asserted above; x >= 0.
            #[cfg(feature = "std")]
            if available(Isa::Avx2)
                && MEASURED
                    .run((rows, k_pad), cols, |k| unsafe {
                        match k {
                            0 => vnni::dots(w, rows, x, cols, k_pad, out),
                            _ => avx2::dots(w, rows, x, cols, k_pad, out, true),
                        }
                    })
                    .is_some()
            {
                return;
            }
            // SAFETY: AVX-512 F/BW/VL/VNNI are available (checked); sizes asserted above; x >= 0.
            unsafe { vnni::dots(w, rows, x, cols, k_pad, out) };
            return;
        }
        if available(Isa::Avx2) {
            // SAFETY: AVX2 is available (checked above); sizes asserted above; `nonneg` checked.
            unsafe { avx2::dots(w, rows, x, cols, k_pad, out, nonneg) };
            return;
        }
    }
    #[allow(unreachable_code)]
    dots_reference(w, rows, x, cols, k_pad, out)
}

/// The epilogue for one output vector: y\[r\] = clamp(requant\[r\](acc\[r\] + bias\[r\]), lo, 127),
/// lo = 0 with ReLU, -127 without. Symmetric int8: -128 is never produced.
///
/// Written without data-dependent branches (half the pre-activations are negative, and a
/// mispredicted sign test per element cost more than the arithmetic); the result is
/// [`Requant::apply`]'s, which stays the specification (a test compares them).
pub fn requantize(acc: &[i32], bias: &[i32], requant: &[Requant], relu: bool, out: &mut [i8]) {
    if relu {
        for (((o, &a), &b), rq) in out.iter_mut().zip(acc).zip(bias).zip(requant) {
            // ReLU first: for x <= 0 the product is <= 0 and rounds to <= 0, which clamps to 0;
            // for x = 0 the rounding term alone (half < 2^shift) also gives 0.
            let x = a.saturating_add(b).max(0) as i64;
            let y = (x * rq.multiplier as i64 + (1i64 << (rq.shift - 1))) >> rq.shift;
            *o = y.min(127) as i8;
        }
    } else {
        for (((o, &a), &b), rq) in out.iter_mut().zip(acc).zip(bias).zip(requant) {
            let x = a.saturating_add(b) as i64;
            // |x| * m rounded half up, then the sign put back: half away from zero.
            let sign = x >> 63;
            let mag = ((x ^ sign) - sign) * rq.multiplier as i64;
            let y = ((mag + (1i64 << (rq.shift - 1))) >> rq.shift ^ sign) - sign;
            *o = y.clamp(-127, 127) as i8;
        }
    }
}

/// [`requantize`] for `acc.len() / c` pixels of `c` channels each, the same per-channel bias and
/// requantisation for every pixel. With ReLU on x86_64 it runs 16 channels per step with
/// AVX-512F (for 16 channels or more), else 8 with AVX2 (64-bit products by `vpmuldq`, per-lane
/// shifts by `vpsrlvq`); the bits are [`requantize`]'s
/// (a test compares them), which it falls back to for parameters outside the engine's checked
/// range (multiplier < 0, shift outside 1..=62).
pub fn requantize_pixels(acc: &[i32], c: usize, bias: &[i32], requant: &[Requant], relu: bool, out: &mut [i8]) {
    assert!(c > 0 && acc.len().is_multiple_of(c) && out.len() >= acc.len() && bias.len() >= c && requant.len() >= c);
    let (bias, requant) = (&bias[..c], &requant[..c]);
    #[cfg(any(target_arch = "x86_64", target_arch = "arm"))]
    let in_range = requant.iter().all(|r| r.multiplier >= 0 && (1..=62).contains(&r.shift));
    #[cfg(target_arch = "x86_64")]
    {
        use crate::kernels::simd::{available, Isa};
        if relu && in_range && c >= 16 && available(Isa::Avx512) {
            // SAFETY: AVX-512F is available; lengths asserted above; parameters checked in range.
            unsafe { avx512::requantize_relu(acc, c, bias, requant, out) };
            return;
        }
        if relu && in_range && available(Isa::Avx2) {
            // SAFETY: AVX2 is available; lengths asserted above; parameters checked in range.
            unsafe { avx2::requantize_relu(acc, c, bias, requant, out) };
            return;
        }
    }
    #[cfg(target_arch = "arm")]
    if relu && in_range {
        return requantize_relu_narrow(acc, c, bias, requant, out);
    }
    for (a, o) in acc.chunks_exact(c).zip(out.chunks_exact_mut(c)) {
        requantize(a, bias, requant, relu, o);
    }
}

/// [`requantize`] with ReLU for `acc.len() / c` pixels, for parameters in the engine's range
/// (multiplier >= 0, shift 1..=62), in 32-bit steps where it can (the Arm cores' path in
/// [`requantize_pixels`]; the bits of [`requantize`], which a test checks for every shift).
///
/// With x = max(acc + bias, 0) < 2^31 and m < 2^31, the product is below 2^62. For a shift s
/// of 33 or more the rounding term 2^(s-1) only adds 2^(s-33) to the product's high word h, and
/// the low word cannot carry across a multiple of 2^s: `(x m + 2^(s-1)) >> s` equals
/// `(h + 2^(s-33)) >> (s - 32)`, one 32 x 32 -> 64 multiply, an add and a shift, against a
/// 64-bit add and a variable 64-bit shift (about 10 instructions on a 32-bit core). Smaller
/// shifts take the 64-bit path.
///
/// The loop runs channel by channel, each channel's bias, multiplier and shift held in
/// registers across the pixels and its branch taken once per channel (measured on the
/// Cortex-M7 profile against a branch per value: about 3.7 instructions less per value, dw2's
/// 65,536 values 5.47 M -> 5.23 M instructions): for a shift of 33 or more (the usual case: a
/// Q31 multiplier and a scale below 1/2) a load, the saturating add, one multiply, an add, a
/// shift, the clamp to [0, 127] (which is also the ReLU) and a store per value.
pub fn requantize_relu_narrow(acc: &[i32], c: usize, bias: &[i32], requant: &[Requant], out: &mut [i8]) {
    assert!(c > 0 && acc.len().is_multiple_of(c) && out.len() >= acc.len() && bias.len() >= c && requant.len() >= c);
    let out = &mut out[..acc.len()];
    let pixels = acc.len() / c;
    for (j, (&b, rq)) in bias[..c].iter().zip(&requant[..c]).enumerate() {
        // Channel j of every pixel, `c` values apart: walked by two pointers (the iterators'
        // strides kept two counters and spilled four values on the Cortex-M7).
        let (mut pa, mut po) = (acc[j..].as_ptr(), out[j..].as_mut_ptr());
        if rq.shift >= 33 {
            let s = rq.shift - 32;
            let round = 1i32 << (s - 1);
            let m = rq.multiplier as i64;
            for _ in 0..pixels {
                // SAFETY: pixel p's channel j < c is at p c + j < pixels c = acc.len() <=
                // out.len(); the pointers move on by c after each read and write.
                unsafe {
                    // The ReLU after the product, as one clamp to [0, 127] (`USAT` on Arm): a
                    // negative sum x gives a high word h <= -1 (or 0 when m = 0), and
                    // (h + round) >> s <= 0 as round < 2^s, so the clamp gives max(x, 0)'s 0;
                    // for x >= 0 the signed product's high word is the unsigned one.
                    let h = (((*pa).saturating_add(b) as i64 * m) >> 32) as i32;
                    *po = ((h + round) >> s).clamp(0, 127) as i8;
                    (pa, po) = (pa.wrapping_add(c), po.wrapping_add(c));
                }
            }
        } else {
            let (round, m) = (1u64 << (rq.shift - 1), rq.multiplier as u32 as u64);
            for _ in 0..pixels {
                // SAFETY: as above.
                unsafe {
                    let p = (*pa).saturating_add(b).max(0) as u32 as u64 * m;
                    *po = ((p + round) >> rq.shift).min(127) as i8;
                    (pa, po) = (pa.wrapping_add(c), po.wrapping_add(c));
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use core::arch::x86_64::*;

    /// 32 int8 products of two rows summed into 8 int32 lanes (sign-extended to int16 first,
    /// so `madd` is exact).
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn madd32(acc: __m256i, a: *const i8, b: *const i8) -> __m256i {
        // SAFETY: the caller keeps a..a+32 and b..b+32 inside their slices.
        let (va, vb) = unsafe { (_mm256_loadu_si256(a as *const __m256i), _mm256_loadu_si256(b as *const __m256i)) };
        let a_lo = _mm256_cvtepi8_epi16(_mm256_castsi256_si128(va));
        let a_hi = _mm256_cvtepi8_epi16(_mm256_extracti128_si256(va, 1));
        let b_lo = _mm256_cvtepi8_epi16(_mm256_castsi256_si128(vb));
        let b_hi = _mm256_cvtepi8_epi16(_mm256_extracti128_si256(vb, 1));
        let s = _mm256_add_epi32(_mm256_madd_epi16(a_lo, b_lo), _mm256_madd_epi16(a_hi, b_hi));
        _mm256_add_epi32(acc, s)
    }

    /// The same for x known to be in 0..=127: unsigned x times signed w, pairs summed to int16
    /// (no saturation possible), then to int32.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn maddubs32(acc: __m256i, w: *const i8, x: *const i8) -> __m256i {
        // SAFETY: the caller keeps w..w+32 and x..x+32 inside their slices.
        let (vw, vx) = unsafe { (_mm256_loadu_si256(w as *const __m256i), _mm256_loadu_si256(x as *const __m256i)) };
        let p16 = _mm256_maddubs_epi16(vx, vw);
        _mm256_add_epi32(acc, _mm256_madd_epi16(p16, _mm256_set1_epi16(1)))
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn hsum(v: __m256i) -> i32 {
        let s = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256(v, 1));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b01_00_11_10));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b10_11_00_01));
        _mm_cvtsi128_si32(s)
    }

    /// An R x C tile: rows r..r+R of w against columns c..c+C of x, accumulators in registers.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn tile<const R: usize, const C: usize, const NONNEG: bool>(
        w: &[i8],
        x: &[i8],
        (rows, k_pad): (usize, usize),
        (r, c): (usize, usize),
        out: &mut [i32],
    ) {
        let (wp, xp) = (w[r * k_pad..(r + R) * k_pad].as_ptr(), x[c * k_pad..(c + C) * k_pad].as_ptr());
        let mut acc = [[_mm256_setzero_si256(); C]; R];
        let mut k = 0;
        while k < k_pad {
            for (i, a) in acc.iter_mut().enumerate() {
                for (j, aj) in a.iter_mut().enumerate() {
                    // SAFETY: i < R, j < C and k + 32 <= k_pad: inside the rows and columns
                    // sliced above.
                    let (pw, px) = (wp.wrapping_add(i * k_pad + k), xp.wrapping_add(j * k_pad + k));
                    *aj = unsafe {
                        if NONNEG {
                            maddubs32(*aj, pw, px)
                        } else {
                            madd32(*aj, pw, px)
                        }
                    };
                }
            }
            k += 32;
        }
        for (i, a) in acc.iter().enumerate() {
            for (j, &v) in a.iter().enumerate() {
                out[(c + j) * rows + r + i] = hsum(v);
            }
        }
    }

    /// 4 weight rows x 2 activation columns per tile, then the edges with smaller tiles.
    #[target_feature(enable = "avx2")]
    unsafe fn dots_with<const NONNEG: bool>(
        w: &[i8],
        rows: usize,
        x: &[i8],
        cols: usize,
        k_pad: usize,
        out: &mut [i32],
    ) {
        let dims = (rows, k_pad);
        // SAFETY (every tile): AVX2 is enabled in this function; the tile's rows and
        // columns lie inside the slices (r + rn <= rows, c + cn <= cols).
        unsafe { tiles_4x2!(rows, cols, (r, c) => tile[, NONNEG](w, x, dims, (r, c), out)) }
    }

    /// [`super::requantize`] with ReLU over pixels of `c` channels; multipliers >= 0 and shifts
    /// in 1..=62 (checked by the caller). Channel blocks of 8 outermost, so each block's
    /// multipliers, shifts, halves and biases stay in registers across the pixels; the products
    /// run in 64-bit lanes, even channels and odd channels apart.
    #[target_feature(enable = "avx2")]
    pub unsafe fn requantize_relu(acc: &[i32], c: usize, bias: &[i32], rq: &[super::Requant], out: &mut [i8]) {
        let body = c / 8 * 8;
        let pixels = acc.len() / c;
        let (one, cap) = (_mm256_set1_epi64x(1), _mm256_set1_epi64x(127));
        let mut i = 0;
        while i < body {
            let lane = |k: usize, f: fn(&super::Requant) -> i64| {
                _mm256_setr_epi64x(f(&rq[i + k]), f(&rq[i + k + 2]), f(&rq[i + k + 4]), f(&rq[i + k + 6]))
            };
            let (m_even, m_odd) = (lane(0, |r| r.multiplier as i64), lane(1, |r| r.multiplier as i64));
            let (s_even, s_odd) = (lane(0, |r| r.shift as i64), lane(1, |r| r.shift as i64));
            let h_even = _mm256_sllv_epi64(one, _mm256_sub_epi64(s_even, one));
            let h_odd = _mm256_sllv_epi64(one, _mm256_sub_epi64(s_odd, one));
            // SAFETY: i + 8 <= body <= c = bias.len().
            let vb = unsafe { _mm256_loadu_si256(bias.as_ptr().add(i) as *const __m256i) };
            for p in 0..pixels {
                // SAFETY: p * c + i + 8 <= pixels * c = acc.len() <= out.len().
                unsafe {
                    let va = _mm256_loadu_si256(acc.as_ptr().add(p * c + i) as *const __m256i);
                    let sum = _mm256_add_epi32(va, vb);
                    // Saturating add: on overflow the sign of a tells which end (ReLU zeroes the low one).
                    let overflow =
                        _mm256_srai_epi32(_mm256_and_si256(_mm256_xor_si256(va, sum), _mm256_xor_si256(vb, sum)), 31);
                    let high = _mm256_andnot_si256(_mm256_srai_epi32(va, 31), _mm256_set1_epi32(i32::MAX));
                    let x = _mm256_blendv_epi8(_mm256_max_epi32(sum, _mm256_setzero_si256()), high, overflow);
                    // x >= 0 and the multipliers >= 0: the signed products and logical shifts are exact.
                    let ye = _mm256_srlv_epi64(_mm256_add_epi64(_mm256_mul_epi32(x, m_even), h_even), s_even);
                    let xo = _mm256_srli_epi64(x, 32);
                    let yo = _mm256_srlv_epi64(_mm256_add_epi64(_mm256_mul_epi32(xo, m_odd), h_odd), s_odd);
                    let ye = _mm256_blendv_epi8(ye, cap, _mm256_cmpgt_epi64(ye, cap));
                    let yo = _mm256_blendv_epi8(yo, cap, _mm256_cmpgt_epi64(yo, cap));
                    // Both are <= 127: odd channels into the high halves gives the 8 in order.
                    let y = _mm256_or_si256(ye, _mm256_slli_epi64(yo, 32));
                    let w = _mm256_packs_epi32(y, y);
                    let b = _mm256_packs_epi16(w, w);
                    let lo = _mm_cvtsi128_si32(_mm256_castsi256_si128(b)) as u32 as u64;
                    let hi = _mm_cvtsi128_si32(_mm256_extracti128_si256(b, 1)) as u32 as u64;
                    (out.as_mut_ptr().add(p * c + i) as *mut u64).write_unaligned(lo | hi << 32);
                }
            }
            i += 8;
        }
        if body < c {
            for (a, o) in acc.chunks_exact(c).zip(out.chunks_exact_mut(c)) {
                super::requantize(&a[body..], &bias[body..], &rq[body..], true, &mut o[body..]);
            }
        }
    }

    /// [`super::dots_reference`] on AVX2; `nonneg`: every x is in 0..=127.
    #[target_feature(enable = "avx2")]
    pub unsafe fn dots(w: &[i8], rows: usize, x: &[i8], cols: usize, k_pad: usize, out: &mut [i32], nonneg: bool) {
        // SAFETY: AVX2 is enabled in this function; the caller asserted the sizes.
        unsafe {
            if nonneg {
                dots_with::<true>(w, rows, x, cols, k_pad, out)
            } else {
                dots_with::<false>(w, rows, x, cols, k_pad, out)
            }
        }
    }
}

/// The ReLU epilogue 16 channels at a time (AVX-512F): the AVX2 one's arithmetic on 8 even and
/// 8 odd channels per 512-bit step, the saturating narrowing `vpmovusdb` storing 16 bytes.
#[cfg(target_arch = "x86_64")]
mod avx512 {
    use core::arch::x86_64::*;

    /// # Safety
    /// AVX-512F present; `acc.len()` a multiple of `c` and at most `out.len()`; `bias` and
    /// `rq` hold `c` entries, every multiplier >= 0 and shift in 1..=62.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn requantize_relu(acc: &[i32], c: usize, bias: &[i32], rq: &[super::Requant], out: &mut [i8]) {
        let body = c / 16 * 16;
        let pixels = acc.len() / c;
        let (one, cap, zero) = (_mm512_set1_epi64(1), _mm512_set1_epi64(127), _mm512_setzero_si512());
        let mut i = 0;
        while i < body {
            let lanes = |k: usize, f: fn(&super::Requant) -> i64| {
                let v: [i64; 8] = core::array::from_fn(|j| f(&rq[i + 2 * j + k]));
                // SAFETY: v is 8 i64, 64 bytes.
                unsafe { _mm512_loadu_si512(v.as_ptr() as *const _) }
            };
            let (m_even, m_odd) = (lanes(0, |r| r.multiplier as i64), lanes(1, |r| r.multiplier as i64));
            let (s_even, s_odd) = (lanes(0, |r| r.shift as i64), lanes(1, |r| r.shift as i64));
            let h_even = _mm512_sllv_epi64(one, _mm512_sub_epi64(s_even, one));
            let h_odd = _mm512_sllv_epi64(one, _mm512_sub_epi64(s_odd, one));
            // SAFETY: i + 16 <= body <= c = bias.len().
            let vb = unsafe { _mm512_loadu_si512(bias.as_ptr().add(i) as *const _) };
            for p in 0..pixels {
                // SAFETY: p * c + i + 16 <= pixels * c = acc.len() <= out.len().
                unsafe {
                    let va = _mm512_loadu_si512(acc.as_ptr().add(p * c + i) as *const _);
                    let sum = _mm512_add_epi32(va, vb);
                    // Saturating add: on overflow the sign of a tells which end (ReLU zeroes the low one).
                    let overflow = _mm512_cmplt_epi32_mask(
                        _mm512_and_si512(_mm512_xor_si512(va, sum), _mm512_xor_si512(vb, sum)),
                        zero,
                    );
                    let high = _mm512_andnot_si512(_mm512_srai_epi32(va, 31), _mm512_set1_epi32(i32::MAX));
                    let x = _mm512_mask_blend_epi32(overflow, _mm512_max_epi32(sum, zero), high);
                    // x >= 0 and the multipliers >= 0: the signed products and logical shifts are exact.
                    let ye = _mm512_srlv_epi64(_mm512_add_epi64(_mm512_mul_epi32(x, m_even), h_even), s_even);
                    let xo = _mm512_srli_epi64(x, 32);
                    let yo = _mm512_srlv_epi64(_mm512_add_epi64(_mm512_mul_epi32(xo, m_odd), h_odd), s_odd);
                    let (ye, yo) = (_mm512_min_epu64(ye, cap), _mm512_min_epu64(yo, cap));
                    // Both are <= 127: odd channels into the high halves gives the 16 in order.
                    let y = _mm512_or_si512(ye, _mm512_slli_epi64(yo, 32));
                    _mm_storeu_si128(out.as_mut_ptr().add(p * c + i) as *mut __m128i, _mm512_cvtusepi32_epi8(y));
                }
            }
            i += 16;
        }
        if body < c {
            for (a, o) in acc.chunks_exact(c).zip(out.chunks_exact_mut(c)) {
                super::requantize(&a[body..], &bias[body..], &rq[body..], true, &mut o[body..]);
            }
        }
    }
}

/// AVX-512 VNNI: `vpdpbusd` multiplies unsigned bytes (x, known to be 0..=127 here, so the same
/// values as signed) by signed bytes (w) and adds each group of four products into an int32
/// lane, without saturation. Exact, as every kernel here (sums stay far inside int32).
#[cfg(target_arch = "x86_64")]
mod vnni {
    use core::arch::x86_64::*;

    /// An R x C tile: 64 bytes of k per step in zmm registers, a 32-byte tail (k_pad is a
    /// multiple of 32) in ymm registers.
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
    unsafe fn tile<const R: usize, const C: usize>(
        w: &[i8],
        x: &[i8],
        (rows, k_pad): (usize, usize),
        (r, c): (usize, usize),
        out: &mut [i32],
    ) {
        let (wp, xp) = (w[r * k_pad..(r + R) * k_pad].as_ptr(), x[c * k_pad..(c + C) * k_pad].as_ptr());
        let mut acc = [[_mm512_setzero_si512(); C]; R];
        let mut k = 0;
        while k + 64 <= k_pad {
            for (i, a) in acc.iter_mut().enumerate() {
                for (j, aj) in a.iter_mut().enumerate() {
                    // SAFETY: i < R, j < C, k + 64 <= k_pad: inside the rows and columns sliced above.
                    *aj = unsafe {
                        let vw = _mm512_loadu_si512(wp.add(i * k_pad + k) as *const _);
                        let vx = _mm512_loadu_si512(xp.add(j * k_pad + k) as *const _);
                        _mm512_dpbusd_epi32(*aj, vx, vw)
                    };
                }
            }
            k += 64;
        }
        let mut tail = [[_mm256_setzero_si256(); C]; R];
        if k < k_pad {
            for (i, a) in tail.iter_mut().enumerate() {
                for (j, aj) in a.iter_mut().enumerate() {
                    // SAFETY: k + 32 == k_pad: the last 32 bytes of each row and column.
                    *aj = unsafe {
                        let vw = _mm256_loadu_si256(wp.add(i * k_pad + k) as *const __m256i);
                        let vx = _mm256_loadu_si256(xp.add(j * k_pad + k) as *const __m256i);
                        _mm256_dpbusd_epi32(*aj, vx, vw)
                    };
                }
            }
        }
        for i in 0..R {
            for j in 0..C {
                let t = tail[i][j];
                let t = _mm_add_epi32(_mm256_castsi256_si128(t), _mm256_extracti128_si256(t, 1));
                let t = _mm_add_epi32(t, _mm_shuffle_epi32(t, 0b01_00_11_10));
                let t = _mm_add_epi32(t, _mm_shuffle_epi32(t, 0b10_11_00_01));
                out[(c + j) * rows + r + i] = _mm512_reduce_add_epi32(acc[i][j]).wrapping_add(_mm_cvtsi128_si32(t));
            }
        }
    }

    /// [`super::dots_reference`] for x in 0..=127: 4 weight rows x 2 columns per tile, then the edges.
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
    pub unsafe fn dots(w: &[i8], rows: usize, x: &[i8], cols: usize, k_pad: usize, out: &mut [i32]) {
        let dims = (rows, k_pad);
        // SAFETY (every tile): the features are enabled in this function; the tile lies
        // inside the slices (r + rn <= rows, c + cn <= cols).
        unsafe { tiles_4x2!(rows, cols, (r, c) => tile[](w, x, dims, (r, c), out)) }
    }
}

#[cfg(all(target_arch = "arm", feature = "arm-dsp"))]
mod dsp {
    use super::super::dsp::{even, odd, smlad};

    /// Four bytes as one little-endian word (`c` is a chunk of exactly 4).
    #[inline(always)]
    fn word(c: &[i8]) -> u32 {
        u32::from_le_bytes([c[0] as u8, c[1] as u8, c[2] as u8, c[3] as u8])
    }

    /// 2 weight rows x 2 columns per tile (4 accumulators), 4 bytes of k per step; edges one
    /// by one. (Measured under QEMU on the compact model: 405 M instructions per inference with
    /// this tile, 443 M with 2 x 1, 605 M with the portable loop.)
    pub fn dots(w: &[i8], rows: usize, x: &[i8], cols: usize, k_pad: usize, out: &mut [i32]) {
        let mut c = 0;
        while c < cols {
            let cn = (cols - c).min(2);
            let mut r = 0;
            while r < rows {
                let rn = (rows - r).min(2);
                if rn == 2 && cn == 2 {
                    let (w0, w1) = (&w[r * k_pad..][..k_pad], &w[(r + 1) * k_pad..][..k_pad]);
                    let (x0, x1) = (&x[c * k_pad..][..k_pad], &x[(c + 1) * k_pad..][..k_pad]);
                    let (mut a00, mut a01, mut a10, mut a11) = (0i32, 0i32, 0i32, 0i32);
                    let quads =
                        w0.chunks_exact(4).zip(w1.chunks_exact(4)).zip(x0.chunks_exact(4).zip(x1.chunks_exact(4)));
                    for ((u, v), (p, q)) in quads {
                        let (p, q) = (word(p), word(q));
                        let (pe, po, qe, qo) = (even(p), odd(p), even(q), odd(q));
                        let u = word(u);
                        let (ue, uo) = (even(u), odd(u));
                        a00 = smlad(ue, pe, smlad(uo, po, a00));
                        a01 = smlad(ue, qe, smlad(uo, qo, a01));
                        let v = word(v);
                        let (ve, vo) = (even(v), odd(v));
                        a10 = smlad(ve, pe, smlad(vo, po, a10));
                        a11 = smlad(ve, qe, smlad(vo, qo, a11));
                    }
                    out[c * rows + r] = a00;
                    out[(c + 1) * rows + r] = a01;
                    out[c * rows + r + 1] = a10;
                    out[(c + 1) * rows + r + 1] = a11;
                } else {
                    for i in 0..rn {
                        for j in 0..cn {
                            let (wr, xc) = (&w[(r + i) * k_pad..][..k_pad], &x[(c + j) * k_pad..][..k_pad]);
                            let mut a = 0i32;
                            for (u, p) in wr.chunks_exact(4).zip(xc.chunks_exact(4)) {
                                let (u, p) = (word(u), word(p));
                                a = smlad(even(u), even(p), smlad(odd(u), odd(p), a));
                            }
                            out[(c + j) * rows + r + i] = a;
                        }
                    }
                }
                r += rn;
            }
            c += cn;
        }
    }
}

#[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
mod neon {
    use core::arch::aarch64::*;
    use core::arch::asm;

    /// 16 bytes with `ld1 {v.16b}`: byte elements, so no alignment is needed even on targets
    /// built for strict alignment (aarch64-unknown-none), where the compiler would otherwise
    /// split an unaligned vector load into sixteen byte loads.
    #[inline(always)]
    unsafe fn load16(p: *const i8) -> int8x16_t {
        let v: int8x16_t;
        // SAFETY: the caller keeps p..p+16 inside one slice.
        unsafe {
            asm!("ld1 {{{v:v}.16b}}, [{p}]", v = out(vreg) v, p = in(reg) p, options(pure, readonly, nostack, preserves_flags))
        };
        v
    }

    /// An R x C tile, 16 bytes of k per step: each product pair of int8 fits int16
    /// (|w x| <= 127 * 127), `sadalp` adds neighbouring int16 into the int32 lanes.
    #[inline(always)]
    fn tile<const R: usize, const C: usize>(
        w: &[i8],
        x: &[i8],
        (rows, k_pad): (usize, usize),
        (r, c): (usize, usize),
        out: &mut [i32],
    ) {
        let (ws, xs) = (&w[r * k_pad..(r + R) * k_pad], &x[c * k_pad..(c + C) * k_pad]);
        // SAFETY: NEON is part of the target (cfg above); every load reads 16 bytes at
        // i * k_pad + k with k + 16 <= k_pad, inside the rows and columns sliced above.
        unsafe {
            let mut acc = [[vdupq_n_s32(0); C]; R];
            let mut k = 0;
            while k < k_pad {
                let mut xv = [vdupq_n_s8(0); C];
                for (j, v) in xv.iter_mut().enumerate() {
                    *v = load16(xs.as_ptr().add(j * k_pad + k));
                }
                for (i, a) in acc.iter_mut().enumerate() {
                    let wv = load16(ws.as_ptr().add(i * k_pad + k));
                    for (aj, &xj) in a.iter_mut().zip(&xv) {
                        *aj = vpadalq_s16(*aj, vmull_s8(vget_low_s8(wv), vget_low_s8(xj)));
                        *aj = vpadalq_s16(*aj, vmull_high_s8(wv, xj));
                    }
                }
                k += 16;
            }
            for (i, a) in acc.iter().enumerate() {
                for (j, &v) in a.iter().enumerate() {
                    out[(c + j) * rows + r + i] = vaddvq_s32(v);
                }
            }
        }
    }

    /// 4 weight rows x 2 columns per tile, then the edges with smaller tiles.
    pub fn dots(w: &[i8], rows: usize, x: &[i8], cols: usize, k_pad: usize, out: &mut [i32]) {
        let dims = (rows, k_pad);
        tiles_4x2!(rows, cols, (r, c) => tile[](w, x, dims, (r, c), out))
    }
}

/// Fills `out` with pseudo-random int8 values in -127..=127, the extremes often (xorshift32 from
/// `state`): the boards' kernel self-checks' data.
pub(crate) fn check_bytes(state: &mut u32, out: &mut [i8]) {
    let mut next = || {
        *state ^= *state << 13;
        *state ^= *state >> 17;
        *state ^= *state << 5;
        *state
    };
    for v in out {
        *v = match next() % 8 {
            0 => 127,
            1 => -127,
            _ => ((next() % 255) as i32 - 127) as i8,
        };
    }
}

/// Compares [`dots`] with [`dots_reference`] on pseudo-random data of several shapes (the
/// boards run this at start, where the host's unit tests cannot run). Returns the first
/// mismatching shape.
pub fn self_check() -> Result<(), (usize, usize, usize)> {
    let mut state = 0x2545_F491u32;
    let mut w = [0i8; 7 * 160];
    let mut x = [0i8; 5 * 160];
    let (mut a, mut b) = ([0i32; 35], [0i32; 35]);
    for &(rows, cols, k_pad) in &[(1, 1, 32), (2, 2, 64), (7, 5, 160), (4, 3, 96), (3, 1, 128)] {
        check_bytes(&mut state, &mut w);
        check_bytes(&mut state, &mut x);
        // Signed x, then the same made non-negative (activations after ReLU: the kernels that
        // multiply unsigned x, AVX2 `vpmaddubsw` and VNNI `vpdpbusd`).
        for pass in 0..2 {
            if pass == 1 {
                for v in x.iter_mut() {
                    *v = v.saturating_abs();
                }
            }
            dots_reference(&w, rows, &x, cols, k_pad, &mut a);
            dots(&w, rows, &x, cols, k_pad, &mut b);
            if a[..rows * cols] != b[..rows * cols] {
                return Err((rows, cols, k_pad));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::nhwc::padded;
    use crate::rng::Rng;

    /// Inputs >= 0 on a CPU with VNNI and AVX2: a shape's first calls time both kernels, then
    /// one is kept; every call gives the reference's sums.
    #[cfg(feature = "std")]
    #[test]
    fn a_non_negative_shape_is_timed_and_keeps_the_reference_sums() {
        let (rows, cols, k_pad) = (24, 30, 96);
        let mut rng = Rng::new(6);
        let w: Vec<i8> = (0..rows * k_pad).map(|_| (rng.below(255) as i32 - 127) as i8).collect();
        let x: Vec<i8> = (0..cols * k_pad).map(|_| rng.below(128) as i8).collect();
        let mut want = vec![0i32; rows * cols];
        dots_reference(&w, rows, &x, cols, k_pad, &mut want);
        for call in 0..2 * crate::kernels::measured::TIMED_CALLS + 3 {
            let mut got = vec![i32::MIN; rows * cols];
            dots(&w, rows, &x, cols, k_pad, &mut got);
            assert_eq!(want, got, "call {call}");
        }
        #[cfg(target_arch = "x86_64")]
        {
            use crate::kernels::simd::{available, vnni_available, Isa};
            let both = vnni_available() && available(Isa::Avx2) && !crate::kernels::measured::static_choice();
            let kept = measured_choices().into_iter().find(|&(r, k, _)| (r, k) == (rows, k_pad));
            assert_eq!(kept.is_some(), both, "{kept:?}");
        }
    }

    #[test]
    fn fast_dots_equal_the_reference_exactly() {
        let mut rng = Rng::new(5);
        for &(rows, cols, k) in &[(1, 1, 1), (3, 5, 18), (4, 2, 32), (7, 3, 288), (64, 9, 576), (5, 1, 1152)] {
            let k_pad = padded(k);
            let mut w = vec![0i8; rows * k_pad];
            let mut x = vec![0i8; cols * k_pad];
            for r in 0..rows {
                for i in 0..k {
                    w[r * k_pad + i] = (rng.below(255) as i32 - 127) as i8;
                }
            }
            for c in 0..cols {
                for i in 0..k {
                    x[c * k_pad + i] = (rng.below(255) as i32 - 127) as i8;
                }
            }
            for nonneg in [false, true] {
                if nonneg {
                    x.iter_mut().for_each(|v| *v = (*v as i32).unsigned_abs().min(127) as i8);
                }
                let (mut a, mut b) = (vec![i32::MIN; rows * cols], vec![i32::MAX; rows * cols]);
                dots_reference(&w, rows, &x, cols, k_pad, &mut a);
                dots(&w, rows, &x, cols, k_pad, &mut b);
                assert_eq!(a, b, "{rows}x{cols}x{k} nonneg {nonneg}");
            }
        }
        // Extremes: every product 127 * -127 at the largest k.
        let k = 4096;
        let (w, x) = (vec![127i8; k], vec![-127i8; k]);
        let mut o = [0i32; 1];
        dots(&w, 1, &x, 1, k, &mut o);
        assert_eq!(o[0], -127 * 127 * k as i32);
        let (w, x) = (vec![-127i8; k], vec![127i8; k]);
        dots(&w, 1, &x, 1, k, &mut o);
        assert_eq!(o[0], -127 * 127 * k as i32, "unsigned path at the extremes");
    }

    #[test]
    fn self_check_passes_on_the_host() {
        assert_eq!(self_check(), Ok(()));
    }

    #[test]
    fn branchless_epilogue_equals_requant_apply() {
        let mut rng = Rng::new(17);
        let n = 4096;
        let rq: Vec<Requant> = (0..n)
            .map(|i| {
                Requant::from_real([1e-6, 3e-4, 0.01, 0.37, 1.0, 5.5][i % 6] * (1.0 + rng.below(1000) as f64 / 999.0))
                    .unwrap()
            })
            .collect();
        let edge = [0, 1, -1, i32::MAX, i32::MIN, i32::MAX - 3, i32::MIN + 5];
        let acc: Vec<i32> = (0..n)
            .map(|i| if i < edge.len() { edge[i] } else { (rng.below(1 << 24) as i32 - (1 << 23)) >> (i % 12) })
            .collect();
        let bias: Vec<i32> =
            (0..n).map(|i| if i % 5 == 0 { i32::MAX } else { rng.below(4001) as i32 - 2000 }).collect();
        for relu in [true, false] {
            let lo = if relu { 0 } else { -127 };
            let want: Vec<i8> =
                (0..n).map(|i| rq[i].apply(acc[i].saturating_add(bias[i])).clamp(lo, 127) as i8).collect();
            let mut got = vec![0i8; n];
            requantize(&acc, &bias, &rq, relu, &mut got);
            assert_eq!(got, want, "relu {relu}");
        }
    }

    #[test]
    fn vector_epilogue_equals_the_scalar_one() {
        let mut rng = Rng::new(23);
        let edge = [0, 1, -1, i32::MAX, i32::MIN, i32::MAX - 3, i32::MIN + 5, 1 << 30, -(1 << 30)];
        for c in [1, 7, 8, 9, 16, 23, 24, 40, 64] {
            let pixels = 37;
            let rq: Vec<Requant> = (0..c)
                .map(|i| match i % 4 {
                    0 => Requant { multiplier: i32::MAX, shift: 1 + rng.below(62) as u32 },
                    1 => Requant { multiplier: 0, shift: 62 },
                    _ => Requant { multiplier: rng.below(1 << 31) as i32, shift: 1 + rng.below(62) as u32 },
                })
                .collect();
            let bias: Vec<i32> = (0..c)
                .map(|i| match i % 3 {
                    0 => edge[rng.below(edge.len() as u64) as usize],
                    _ => rng.below(1 << 20) as i32 - (1 << 19),
                })
                .collect();
            let acc: Vec<i32> = (0..pixels * c)
                .map(|i| match i % 4 {
                    0 => edge[rng.below(edge.len() as u64) as usize],
                    _ => (rng.next_u64() as i32) >> rng.below(31),
                })
                .collect();
            for relu in [true, false] {
                let mut want = vec![0i8; acc.len()];
                for (a, o) in acc.chunks(c).zip(want.chunks_mut(c)) {
                    requantize(a, &bias, &rq, relu, o);
                }
                let mut got = vec![0x55i8; acc.len()];
                requantize_pixels(&acc, c, &bias, &rq, relu, &mut got);
                assert!(got == want, "c {c}, relu {relu}: the vector epilogue differs");
            }
        }
        // Out-of-range parameters take the scalar path (same results by construction).
        let rq = [Requant { multiplier: -5, shift: 3 }; 8];
        let (mut a, mut b) = ([0i8; 8], [0i8; 8]);
        requantize_pixels(&[100; 8], 8, &[0; 8], &rq, true, &mut a);
        requantize(&[100; 8], &[0; 8], &rq, true, &mut b);
        assert_eq!(a, b);
    }

    #[test]
    fn epilogue_adds_bias_requantises_and_clamps() {
        let rq = [Requant::from_real(0.5).unwrap(); 4];
        let mut out = [0i8; 4];
        requantize(&[10, -10, 1000, 3], &[1, 0, 0, 0], &rq, true, &mut out);
        assert_eq!(out, [6, 0, 127, 2]); // 5.5 -> 6, -5 -> 0 (ReLU), 500 -> 127, 1.5 -> 2
        requantize(&[10, -10, -1000, -3], &[1, 0, 0, 0], &rq, false, &mut out);
        assert_eq!(out, [6, -5, -127, -2]);
    }
}
