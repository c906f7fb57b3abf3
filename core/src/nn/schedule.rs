//! The paper's step schedule: lr(iter) = base * gamma^floor(iter / step), base 0.005, gamma 0.1,
//! step 30,000 (iterations counted from 0).

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepLr {
    pub base: f32,
    pub gamma: f32,
    pub step: u64,
}

impl StepLr {
    pub fn paper() -> StepLr {
        StepLr { base: 0.005, gamma: 0.1, step: 30_000 }
    }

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
