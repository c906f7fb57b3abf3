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
    let t = q as i32;
    let frac = q - t as f32;
    let r = t as i64 + (frac >= 0.5) as i64 - (frac <= -0.5) as i64;
    r.clamp(lo as i64, hi as i64) as i32
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::prelude::v1::*;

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
        for &m in &[1e-9, 3.1e-5, 0.00123, 0.25, 0.5, 0.7071, 0.999999999, 1.0, 1.5, 37.25, 1e6] {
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
