//! Optional augmentations (all off by default), the paper's "seemingly infinite" data made more
//! robust: motion blur, Gaussian noise, brightness/contrast, occluding rectangles. Each patch of
//! a pair gets its own draw (two photographs of a scene differ independently), from its own
//! stream of the pair's generator, so results stay a pure function of (seed, index).
//!
//! Patches are square, row-major, values in [0, 1]; every augmentation clamps to [0, 1].

use homnet_core::Rng;

/// Augmentations of a pair's patch B (and occlusions of both), drawn per pair from its stream.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Augment {
    /// Motion blur with probability 1/2: a box filter of length 2..=`motion_blur` pixels along
    /// a random one of 4 directions (0, 45, 90, 135 degrees). 0 or 1 = off.
    pub motion_blur: u32,
    /// Additive Gaussian noise with sigma uniform in [0, `noise`] (in [0, 1] units). 0 = off.
    pub noise: f32,
    /// Brightness shift uniform in [-b, b] (in [0, 1] units). 0 = off.
    pub brightness: f32,
    /// Contrast factor uniform in [1 - c, 1 + c] about 0.5. 0 = off.
    pub contrast: f32,
    /// Up to this many occluding rectangles (uniform count 0..=n), each 1/16 to 1/4 of the side
    /// in each direction, filled with one random gray level. 0 = off.
    pub occlusions: u32,
}

impl Augment {
    /// True if every augmentation is off.
    pub fn is_off(&self) -> bool {
        *self == Augment::default()
    }

    /// Validates the ranges.
    pub fn check(&self) -> Result<(), String> {
        let ok = |v: f32, max: f32| v.is_finite() && (0.0..=max).contains(&v);
        if !ok(self.noise, 1.0) || !ok(self.brightness, 1.0) || !ok(self.contrast, 1.0) {
            return Err(format!(
                "augmentation strengths must be in [0, 1]: noise {}, brightness {}, contrast {}",
                self.noise, self.brightness, self.contrast
            ));
        }
        if self.motion_blur > 64 || self.occlusions > 64 {
            return Err(format!(
                "motion blur length and occlusion count must be at most 64, got {} and {}",
                self.motion_blur, self.occlusions
            ));
        }
        Ok(())
    }

    /// Applies the enabled augmentations to one `side` x `side` patch, in a fixed order.
    pub fn apply(&self, patch: &mut [f32], side: usize, rng: &mut Rng) {
        if self.is_off() {
            return;
        }
        if self.motion_blur >= 2 && rng.uniform() < 0.5 {
            let len = 2 + rng.below(self.motion_blur as u64 - 1) as usize;
            let dir = rng.below(4) as usize;
            motion_blur(patch, side, len, dir);
        }
        if self.brightness > 0.0 || self.contrast > 0.0 {
            let b = rng.range(-self.brightness, self.brightness.max(f32::MIN_POSITIVE));
            let c = 1.0 + rng.range(-self.contrast, self.contrast.max(f32::MIN_POSITIVE));
            for v in patch.iter_mut() {
                *v = ((*v - 0.5) * c + 0.5 + b).clamp(0.0, 1.0);
            }
        }
        if self.noise > 0.0 {
            let sigma = rng.range(0.0, self.noise);
            for v in patch.iter_mut() {
                *v = (*v + sigma * rng.normal()).clamp(0.0, 1.0);
            }
        }
        if self.occlusions > 0 {
            let n = rng.below(self.occlusions as u64 + 1);
            for _ in 0..n {
                let rw = side / 16 + rng.below((side / 4 - side / 16).max(1) as u64) as usize;
                let rh = side / 16 + rng.below((side / 4 - side / 16).max(1) as u64) as usize;
                let x0 = rng.below((side - rw.min(side - 1)) as u64) as usize;
                let y0 = rng.below((side - rh.min(side - 1)) as u64) as usize;
                let level = rng.uniform();
                for y in y0..(y0 + rh).min(side) {
                    patch[y * side + x0..y * side + (x0 + rw).min(side)].fill(level);
                }
            }
        }
    }
}

/// Box blur of length `len` along direction `dir` (0: horizontal, 1: diagonal down-right,
/// 2: vertical, 3: diagonal down-left); samples outside the patch are skipped (renormalised).
fn motion_blur(patch: &mut [f32], side: usize, len: usize, dir: usize) {
    let (dx, dy): (isize, isize) = [(1, 0), (1, 1), (0, 1), (-1, 1)][dir];
    let src = patch.to_vec();
    let half = (len / 2) as isize;
    for y in 0..side as isize {
        for x in 0..side as isize {
            let (mut sum, mut n) = (0.0f32, 0u32);
            for t in -half..(len as isize - half) {
                let (sx, sy) = (x + t * dx, y + t * dy);
                if sx >= 0 && sy >= 0 && sx < side as isize && sy < side as isize {
                    sum += src[sy as usize * side + sx as usize];
                    n += 1;
                }
            }
            patch[y as usize * side + x as usize] = sum / n.max(1) as f32;
        }
    }
}
