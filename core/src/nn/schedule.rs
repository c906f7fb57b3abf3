//! Learning-rate schedules.
//!
//! - [`StepLr`], the paper's: lr(iter) = base * gamma^floor(iter / step), base 0.005, gamma 0.1,
//!   step 30,000 (iterations counted from 0).
//! - [`CosineLr`] (beyond the paper): a linear warm-up, then half a cosine from the base rate
//!   down to `floor * base` over a fixed number of iterations, then constant at the floor. Its
//!   length is part of the schedule, not the run's iteration count, so a resumed run that trains
//!   longer keeps the curve it started with.
//! - [`Schedule`]: either, as a trainer holds it.

/// A step schedule: `base * gamma^(iteration / step)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepLr {
    /// The learning rate at iteration 0.
    pub base: f32,
    /// Factor applied every `step` iterations.
    pub gamma: f32,
    /// Iterations between factors (0: constant).
    pub step: u64,
}

impl StepLr {
    /// The paper's: 0.005, divided by 10 every 30,000 iterations.
    pub fn paper() -> StepLr {
        StepLr { base: 0.005, gamma: 0.1, step: 30_000 }
    }

    /// The learning rate at iteration `iter`.
    pub fn lr(&self, iter: u64) -> f32 {
        let k = iter.checked_div(self.step).unwrap_or(0);
        (self.base as f64 * libm::pow(self.gamma as f64, k as f64)) as f32
    }
}

/// Warm-up then cosine decay: iterations `0 .. warmup` rise linearly to `base` (iteration i gets
/// `base * (i + 1) / warmup`); the next `length` iterations follow
/// `base * (floor + (1 - floor) * (1 + cos(pi * t / length)) / 2)`, t counted from the end of
/// the warm-up; after them the rate stays at `floor * base`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CosineLr {
    /// The peak learning rate (reached at the end of the warm-up).
    pub base: f32,
    /// Warm-up iterations (0: none).
    pub warmup: u64,
    /// Iterations of the cosine after the warm-up (at least 1).
    pub length: u64,
    /// The final rate as a fraction of `base`, in [0, 1].
    pub floor: f32,
}

impl CosineLr {
    /// The learning rate at iteration `iter`.
    pub fn lr(&self, iter: u64) -> f32 {
        let base = self.base as f64;
        if iter < self.warmup {
            return (base * (iter + 1) as f64 / self.warmup as f64) as f32;
        }
        let t = (iter - self.warmup).min(self.length.max(1)) as f64 / self.length.max(1) as f64;
        let floor = self.floor as f64;
        let c = 0.5 * (1.0 + libm::cos(core::f64::consts::PI * t));
        (base * (floor + (1.0 - floor) * c)) as f32
    }
}

/// The schedule a trainer follows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Schedule {
    /// The paper's step schedule.
    Step(StepLr),
    /// Warm-up then cosine decay.
    Cosine(CosineLr),
}

impl Schedule {
    /// The learning rate at iteration `iter`.
    pub fn lr(&self, iter: u64) -> f32 {
        match self {
            Schedule::Step(s) => s.lr(iter),
            Schedule::Cosine(c) => c.lr(iter),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_schedule_divides_by_ten_every_30k() {
        let s = StepLr::paper();
        assert_eq!(s.lr(0), 0.005);
        assert_eq!(s.lr(29_999), 0.005);
        assert!((s.lr(30_000) - 0.0005).abs() < 1e-9);
        assert!((s.lr(89_999) - 0.00005).abs() < 1e-10);
    }

    #[test]
    fn cosine_warms_up_linearly_then_falls_to_its_floor_and_stays() {
        let c = CosineLr { base: 1e-3, warmup: 10, length: 100, floor: 0.1 };
        assert!((c.lr(0) - 1e-4).abs() < 1e-10);
        assert!((c.lr(4) - 5e-4).abs() < 1e-10);
        assert_eq!(c.lr(10), 1e-3);
        // Half-way through the cosine: the mean of the peak and the floor.
        assert!((c.lr(60) - 0.55e-3).abs() < 1e-9, "{}", c.lr(60));
        assert!((c.lr(110) - 1e-4).abs() < 1e-10);
        assert_eq!(c.lr(110), c.lr(1_000_000));
        let mut last = c.lr(10);
        for i in 11..=110 {
            let v = c.lr(i);
            assert!(v < last, "not decreasing at {i}: {v} after {last}");
            last = v;
        }
        let none = CosineLr { base: 2.0, warmup: 0, length: 4, floor: 0.0 };
        assert_eq!(none.lr(0), 2.0);
        assert!(none.lr(4).abs() < 1e-12);
        assert_eq!(Schedule::Cosine(c).lr(60), c.lr(60));
        assert_eq!(Schedule::Step(StepLr::paper()).lr(30_000), StepLr::paper().lr(30_000));
    }
}
