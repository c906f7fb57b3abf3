//! The paper's step schedule: lr(iter) = base * gamma^floor(iter / step), base 0.005, gamma 0.1,
//! step 30,000 (iterations counted from 0).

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
        let k = if self.step == 0 { 0 } else { iter / self.step };
        (self.base as f64 * libm::pow(self.gamma as f64, k as f64)) as f32
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn paper_schedule_divides_by_ten_every_30k() {
        let s = super::StepLr::paper();
        assert_eq!(s.lr(0), 0.005);
        assert_eq!(s.lr(29_999), 0.005);
        assert!((s.lr(30_000) - 0.0005).abs() < 1e-9);
        assert!((s.lr(89_999) - 0.00005).abs() < 1e-10);
    }
}
