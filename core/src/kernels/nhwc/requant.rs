//! Requantisation: an int32 accumulator times a real multiplier M (> 0), as integers only.
//!
//! M is written once as m * 2^-s with m a Q31 mantissa in [2^30, 2^31) and s a right shift in
//! 1..=62 (M in [2^-32, 2^30)). Applying it is one 32x32 -> 64-bit product and one rounding
//! right shift:
//!
//! ```text
//! y = round_half_away(acc * m / 2^s)
//! ```
//!
//! **Rounding mode: round half away from zero** (…, -2.5 -> -3, -1.5 -> -2, 1.5 -> 2, 2.5 -> 3),
//! the same on every target; [`round_half_away_shift`] is its definition. Multipliers below
//! 2^-32 give m = 0 (every output 0), which no calibrated layer is near.

/// A fixed-point multiplier: real value `multiplier * 2^-shift`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(C)]
pub struct Requant {
    /// Fixed-point multiplier (Q31).
    pub multiplier: i32,
    /// Right shift after the multiply (1..=62).
    pub shift: u32,
}

/// x / 2^s rounded half away from zero (s in 1..=62).
#[inline]
pub fn round_half_away_shift(x: i64, s: u32) -> i64 {
    let half = 1i64 << (s - 1);
    if x >= 0 {
        (x + half) >> s
    } else {
        -((-x + half) >> s)
    }
}

impl Requant {
    /// The multiplier closest to `m` (> 0, finite, below 2^30). None outside that range.
    pub fn from_real(m: f64) -> Option<Requant> {
        if !(m > 0.0 && m < (1u64 << 30) as f64) {
            return None;
        }
        // m = f * 2^e with f in [0.5, 1).
        let mut e = 0i32;
        let mut f = m;
        while f >= 1.0 {
            f /= 2.0;
            e += 1;
        }
        while f < 0.5 {
            f *= 2.0;
            e -= 1;
        }
        let mut q = libm::round(f * (1u64 << 31) as f64) as i64;
        if q == 1i64 << 31 {
            q /= 2;
            e += 1;
        }
        let shift = 31 - e;
        if shift > 62 {
            return Some(Requant { multiplier: 0, shift: 62 });
        }
        if shift < 1 {
            return None;
        }
        Some(Requant { multiplier: q as i32, shift: shift as u32 })
    }

    /// The real multiplier this stands for.
    pub fn real(&self) -> f64 {
        self.multiplier as f64 / libm::pow(2.0, self.shift as f64)
    }

    /// acc * M, rounded half away from zero, saturated to i32.
    #[inline]
    pub fn apply(&self, acc: i32) -> i32 {
        let y = round_half_away_shift(acc as i64 * self.multiplier as i64, self.shift);
        y.clamp(i32::MIN as i64, i32::MAX as i64) as i32
    }
}

/// Rounds a real value half away from zero to the nearest integer and clamps to [lo, hi]
/// (NaN gives 0, infinities the bounds).
///
/// Exact for every f32: values at or beyond a bound give the bound (rounding is monotone and the
/// bounds are integers); inside, |q| < 2^31, so the truncation `q as i32` is exact, and so is the
/// fraction `q - t` (same sign, |t| <= |q| < |t| + 1; from 2^23 on q is an integer and t = q).
/// `floor(q + 0.5)` is not: 0.49999997 + 0.5 rounds up to 1.0 in f32. (One f32 -> i32
/// conversion: a single instruction on FPU boards, unlike a 64-bit one.)
#[inline]
pub fn quantize_value(v: f32, scale: f32, lo: i32, hi: i32) -> i32 {
    let q = v / scale;
    if q.is_nan() {
        return 0;
    }
    if q >= hi as f32 {
        return hi;
    }
    if q <= lo as f32 {
        return lo;
    }
    // Here lo < q < hi, so the truncation t and the rounded t +- 1 lie in [lo, hi]: 32-bit
    // integers throughout (the clamp of the 64-bit version changed nothing).
    let t = q as i32;
    let frac = q - t as f32;
    t + i32::from(frac >= 0.5) - i32::from(frac <= -0.5)
}

/// The int8 engine's input: `out[2 i] = q(a[i])`, `out[2 i + 1] = q(b[i])` with
/// `q = quantize_value(., scale, -127, 127)` (patches A and B interleaved per pixel, NHWC).
/// With AVX-512F, 16 pixels per step with the same arithmetic in f32 lanes (the division,
/// truncation, the fraction test, the clamp; NaN gives 0), so the same bits (a test compares
/// them on the special values).
pub fn quantize_pair_interleaved(a: &[f32], b: &[f32], scale: f32, out: &mut [i8]) {
    let n = a.len();
    assert!(b.len() == n && out.len() >= 2 * n);
    #[cfg(target_arch = "x86_64")]
    let done = if crate::kernels::simd::available(crate::kernels::simd::Isa::Avx512) {
        // SAFETY: AVX-512F is available; lengths asserted above.
        unsafe { avx512::quantize_pair_interleaved(a, b, scale, out) }
    } else {
        0
    };
    #[cfg(not(target_arch = "x86_64"))]
    let done = 0;
    for i in done..n {
        out[2 * i] = quantize_value(a[i], scale, -127, 127) as i8;
        out[2 * i + 1] = quantize_value(b[i], scale, -127, 127) as i8;
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use core::arch::x86_64::*;

    /// 16 values of [`super::quantize_value`] with bounds -127, 127.
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn lanes(v: __m512, scale: __m512) -> __m512i {
        let q = _mm512_div_ps(v, scale);
        // Truncation toward zero, as `q as i32` inside the range (exact: an f32 integer).
        let t = _mm512_roundscale_ps::<{ _MM_FROUND_TO_ZERO | _MM_FROUND_NO_EXC }>(q);
        let frac = _mm512_sub_ps(q, t);
        let one = _mm512_set1_ps(1.0);
        let up = _mm512_cmp_ps_mask::<_CMP_GE_OQ>(frac, _mm512_set1_ps(0.5));
        let down = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(frac, _mm512_set1_ps(-0.5));
        let r = _mm512_mask_add_ps(t, up, t, one);
        let r = _mm512_mask_sub_ps(r, down, r, one);
        // Beyond the bounds (and at the infinities, whose fraction is NaN) the clamp gives the
        // bound; NaN gives 0.
        let r = _mm512_min_ps(_mm512_max_ps(r, _mm512_set1_ps(-127.0)), _mm512_set1_ps(127.0));
        let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(q, q);
        let r = _mm512_mask_mov_ps(r, nan, _mm512_setzero_ps());
        _mm512_cvttps_epi32(r)
    }

    /// The pixels it did (a multiple of 16); the caller does the rest.
    ///
    /// # Safety
    /// AVX-512F present; `b.len() == a.len()`, `out.len() >= 2 * a.len()`.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn quantize_pair_interleaved(a: &[f32], b: &[f32], scale: f32, out: &mut [i8]) -> usize {
        let n = a.len() / 16 * 16;
        let s = _mm512_set1_ps(scale);
        let mut i = 0;
        while i < n {
            // SAFETY: i + 16 <= a.len() = b.len(); 2 i + 32 <= out.len().
            unsafe {
                let qa = _mm512_cvtsepi32_epi8(lanes(_mm512_loadu_ps(a.as_ptr().add(i)), s));
                let qb = _mm512_cvtsepi32_epi8(lanes(_mm512_loadu_ps(b.as_ptr().add(i)), s));
                let o = out.as_mut_ptr().add(2 * i) as *mut __m128i;
                _mm_storeu_si128(o, _mm_unpacklo_epi8(qa, qb));
                _mm_storeu_si128(o.add(1), _mm_unpackhi_epi8(qa, qb));
            }
            i += 16;
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::prelude::v1::*;

    #[test]
    fn the_interleaved_input_equals_quantize_value() {
        let special = [
            0.0,
            -0.0,
            0.5,
            -0.5,
            0.49999997,
            -0.49999997,
            1.5,
            -1.5,
            2.5,
            126.5,
            127.0,
            127.49,
            127.5,
            128.0,
            -126.5,
            -127.5,
            -128.0,
            1e9,
            -1e9,
            3e38,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::MIN_POSITIVE,
            1e-40,
            8388607.5,
            -8388607.5,
            2147483648.0,
            -2147483904.0,
        ];
        let mut rng = crate::rng::Rng::new(5);
        for scale in [1.0f32, 0.0123, 1.0 / 127.0, 3.7] {
            let n = 16 * 7 + 5;
            let a: Vec<f32> = (0..n)
                .map(|i| if i % 3 == 0 { special[i % special.len()] * scale } else { rng.range(-200.0, 200.0) * scale })
                .collect();
            let b: Vec<f32> = (0..n).map(|i| special[(i * 7) % special.len()] * scale).collect();
            let mut got = vec![0x55i8; 2 * n];
            quantize_pair_interleaved(&a, &b, scale, &mut got);
            for i in 0..n {
                assert_eq!(got[2 * i] as i32, quantize_value(a[i], scale, -127, 127), "a[{i}] = {}", a[i]);
                assert_eq!(got[2 * i + 1] as i32, quantize_value(b[i], scale, -127, 127), "b[{i}] = {}", b[i]);
            }
        }
    }

    #[test]
    fn rounding_is_half_away_from_zero() {
        // x / 2 for x = -5..=5: -2.5 -> -3, -1.5 -> -2, -0.5 -> -1, 0.5 -> 1, 1.5 -> 2, 2.5 -> 3.
        let got: Vec<i64> = (-5..=5).map(|x| round_half_away_shift(x, 1)).collect();
        assert_eq!(got, [-3, -2, -2, -1, -1, 0, 1, 1, 2, 2, 3]);
        // Not half to even: 2.5 -> 3 (half-to-even would give 2), 0.5 -> 1 (would give 0).
        assert_eq!(round_half_away_shift(5, 1), 3);
        assert_eq!(round_half_away_shift(1, 1), 1);
        assert_eq!(round_half_away_shift(-1, 1), -1);
        // Just below a half rounds towards zero.
        assert_eq!(round_half_away_shift(3, 3), 0); // 0.375
        assert_eq!(round_half_away_shift(-4, 3), -1); // -0.5
        assert_eq!(quantize_value(2.5, 1.0, -127, 127), 3);
        assert_eq!(quantize_value(-2.5, 1.0, -127, 127), -3);
        assert_eq!(quantize_value(1000.0, 1.0, -127, 127), 127);
        assert_eq!(quantize_value(f32::NAN, 1.0, -127, 127), 0);
        assert_eq!(quantize_value(f32::INFINITY, 1.0, -127, 127), 127);
        assert_eq!(quantize_value(f32::NEG_INFINITY, 1.0, -127, 127), -127);
        // Where floor(q + 0.5) goes wrong in f32: just below a half, and odd integers past 2^23.
        let below_half = f32::from_bits(0.5f32.to_bits() - 1);
        assert_eq!(quantize_value(below_half, 1.0, -127, 127), 0);
        assert_eq!(quantize_value(-below_half, 1.0, -127, 127), 0);
        assert_eq!(quantize_value(8_388_609.0, 1.0, i32::MIN, i32::MAX), 8_388_609);
        assert_eq!(quantize_value(-8_388_609.0, 1.0, i32::MIN, i32::MAX), -8_388_609);
        assert_eq!(quantize_value(126.5, 1.0, -127, 127), 127);
        assert_eq!(quantize_value(-0.5, 1.0, -127, 127), -1);
        assert_eq!(quantize_value(3e20, 1.0, i32::MIN, i32::MAX), i32::MAX);
        // Against an f64 reference on a sweep (exact there: f64 holds every f32 and its + 0.5).
        let mut v = -300.0f32;
        while v < 300.0 {
            let d = v as f64;
            let want = if d >= 0.0 { libm::floor(d + 0.5) } else { -libm::floor(-d + 0.5) };
            assert_eq!(quantize_value(v, 1.0, -1000, 1000), want as i32, "{v}");
            v += 0.0625 + f32::EPSILON * v.abs();
        }
    }

    #[test]
    fn multipliers_are_represented_closely_and_applied_exactly() {
        for &m in &[1e-9, 3.1e-5, 0.00123, 0.25, 0.5, 0.7073, 0.999999999, 1.0, 1.5, 37.25, 1e6] {
            let r = Requant::from_real(m).unwrap();
            assert!((r.real() - m).abs() <= m * 1e-9, "{m}: {r:?} = {}", r.real());
            assert!(r.multiplier >= 1 << 30, "{m}: mantissa {r:?} not normalised");
            for acc in [-100_000, -3, -1, 0, 1, 7, 12345, 1 << 20] {
                let exact = acc as f64 * r.multiplier as f64 / libm::pow(2.0, r.shift as f64);
                let want = if exact >= 0.0 { libm::floor(exact + 0.5) } else { -libm::floor(-exact + 0.5) };
                let want = want.clamp(i32::MIN as f64, i32::MAX as f64) as i32;
                assert_eq!(r.apply(acc), want, "{m} x {acc}");
            }
        }
        assert!(Requant::from_real(0.0).is_none());
        assert!(Requant::from_real(f64::NAN).is_none());
        assert!(Requant::from_real(2e9).is_none());
        assert_eq!(Requant::from_real(1e-30).unwrap().multiplier, 0);
        // Saturation instead of wrapping.
        assert_eq!(Requant::from_real(1000.0).unwrap().apply(i32::MAX), i32::MAX);
    }
}
