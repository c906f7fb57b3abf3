//! Optional augmentations (all off by default), the paper's "seemingly infinite" data made to look
//! like two photographs of a scene rather than two crops of one: motion and defocus blur, Gaussian
//! noise, brightness/contrast, gamma, a smooth shading gradient, JPEG compression, occluding
//! rectangles. Each patch of a pair gets its own draw (two photographs of a scene differ
//! independently), from its own stream of the pair's generator, so results stay a pure function
//! of (seed, index).
//!
//! Patches are square, row-major, values in [0, 1]; every augmentation clamps to [0, 1]. The
//! order is fixed: motion blur, defocus, brightness/contrast, gamma, shading, noise, JPEG,
//! occlusions (light falls on the scene, the lens blurs it, the sensor adds noise, the camera
//! compresses). A switched-off augmentation draws nothing, so settings that leave the newer ones
//! off give the same pairs as before they existed.

use homnet_core::Rng;

/// Augmentations of a pair's patches, drawn per patch from its own stream.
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
    /// Gamma v -> v^g with ln g uniform in [-ln `gamma`, ln `gamma`] (`gamma` >= 1; 0 or 1 = off).
    pub gamma: f32,
    /// A multiplicative linear shading ramp across the patch: v -> v (1 + s t), t in [-1, 1]
    /// along a random direction, s uniform in [0, `shading`]. 0 = off.
    pub shading: f32,
    /// Defocus blur with probability 1/2: a Gaussian of sigma uniform in [0.3, `defocus`] pixels
    /// (edges clamped). 0 = off.
    pub defocus: f32,
    /// JPEG compression with probability 1/2 at a quality uniform in [`jpeg`, 95]: the patch is
    /// rounded to 8-bit levels, and each 8x8 block's DCT quantised with the IJG luminance table
    /// scaled to that quality (JPEG's lossy step; its entropy coding is lossless). 0 = off.
    pub jpeg: u32,
}

impl Augment {
    /// The strengths `--real-photo` stands for: a change of exposure and tone curve between the
    /// two shots, vignetting-like shading, hand shake and focus, a phone sensor's noise, web
    /// JPEG, something passing in front.
    pub const REAL_PHOTO: Augment = Augment {
        motion_blur: 7,
        noise: 0.04,
        brightness: 0.25,
        contrast: 0.4,
        occlusions: 2,
        gamma: 2.0,
        shading: 0.4,
        defocus: 2.0,
        jpeg: 15,
    };

    /// True if every augmentation is off.
    pub fn is_off(&self) -> bool {
        *self == Augment::default()
    }

    /// Validates the ranges.
    pub fn check(&self) -> Result<(), String> {
        let ok = |v: f32, max: f32| v.is_finite() && (0.0..=max).contains(&v);
        if !ok(self.noise, 1.0) || !ok(self.brightness, 1.0) || !ok(self.contrast, 1.0) || !ok(self.shading, 1.0) {
            return Err(format!(
                "augmentation strengths must be in [0, 1]: noise {}, brightness {}, contrast {}, shading {}",
                self.noise, self.brightness, self.contrast, self.shading
            ));
        }
        if !(self.gamma == 0.0 || ok(self.gamma, 10.0) && self.gamma >= 1.0) {
            return Err(format!("gamma range must be 0 (off) or in [1, 10], got {}", self.gamma));
        }
        if !ok(self.defocus, 16.0) {
            return Err(format!("defocus sigma must be in [0, 16] pixels, got {}", self.defocus));
        }
        if self.jpeg > 95 {
            return Err(format!("the lowest JPEG quality must be in 1..=95 (0: off), got {}", self.jpeg));
        }
        if self.motion_blur > 64 || self.occlusions > 64 {
            return Err(format!(
                "motion blur length and occlusion count must be at most 64, got {} and {}",
                self.motion_blur, self.occlusions
            ));
        }
        Ok(())
    }

    /// Applies the enabled augmentations to one `side` x `side` patch, in the fixed order of the
    /// module docs.
    pub fn apply(&self, patch: &mut [f32], side: usize, rng: &mut Rng) {
        if self.is_off() {
            return;
        }
        if self.motion_blur >= 2 && rng.uniform() < 0.5 {
            let len = 2 + rng.below(self.motion_blur as u64 - 1) as usize;
            let dir = rng.below(4) as usize;
            motion_blur(patch, side, len, dir);
        }
        if self.defocus > 0.0 && rng.uniform() < 0.5 {
            let sigma = rng.range(0.3f32.min(self.defocus), self.defocus);
            gaussian_blur(patch, side, sigma);
        }
        if self.brightness > 0.0 || self.contrast > 0.0 {
            let b = rng.range(-self.brightness, self.brightness.max(f32::MIN_POSITIVE));
            let c = 1.0 + rng.range(-self.contrast, self.contrast.max(f32::MIN_POSITIVE));
            for v in patch.iter_mut() {
                *v = ((*v - 0.5) * c + 0.5 + b).clamp(0.0, 1.0);
            }
        }
        if self.gamma > 1.0 {
            let l = self.gamma.ln();
            let g = rng.range(-l, l).exp();
            for v in patch.iter_mut() {
                *v = v.powf(g).clamp(0.0, 1.0);
            }
        }
        if self.shading > 0.0 {
            let s = rng.range(0.0, self.shading);
            let angle = rng.range(0.0, core::f32::consts::TAU);
            let (dx, dy) = (angle.cos(), angle.sin());
            let half = (side as f32 - 1.0) / 2.0;
            // t = the position along the direction, in [-1, 1] over the patch's corners.
            let reach = half.max(f32::MIN_POSITIVE) * (dx.abs() + dy.abs());
            for y in 0..side {
                for x in 0..side {
                    let t = ((x as f32 - half) * dx + (y as f32 - half) * dy) / reach;
                    let v = &mut patch[y * side + x];
                    *v = (*v * (1.0 + s * t)).clamp(0.0, 1.0);
                }
            }
        }
        if self.noise > 0.0 {
            let sigma = rng.range(0.0, self.noise);
            for v in patch.iter_mut() {
                *v = (*v + sigma * rng.normal()).clamp(0.0, 1.0);
            }
        }
        if self.jpeg > 0 && rng.uniform() < 0.5 {
            let q = self.jpeg + rng.below((95 - self.jpeg + 1) as u64) as u32;
            jpeg_quantise(patch, side, q);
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

/// Separable Gaussian blur of standard deviation `sigma` pixels, radius ceil(3 sigma), the
/// patch's edge pixels repeated outside it.
pub(crate) fn gaussian_blur(patch: &mut [f32], side: usize, sigma: f32) {
    let radius = (3.0 * sigma).ceil().max(1.0) as isize;
    let mut taps: Vec<f32> = (-radius..=radius).map(|t| (-(t * t) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let total: f32 = taps.iter().sum();
    taps.iter_mut().for_each(|t| *t /= total);
    let clamp = |i: isize| i.clamp(0, side as isize - 1) as usize;
    let r = radius as usize;
    // Each output is the taps' products summed in tap order (the first product, then the
    // rest added one by one), whichever loop computes it: the clamped edges one pixel at a
    // time, the rows' interiors and the vertical pass a row at a time (so they vectorise).
    let mut tmp = vec![0.0f32; patch.len()];
    for y in 0..side {
        let row = &patch[y * side..(y + 1) * side];
        let out = &mut tmp[y * side..(y + 1) * side];
        let interior = r..side.saturating_sub(r).max(r);
        for x in (0..side).filter(|x| !interior.contains(x)) {
            let mut acc = taps[0] * row[clamp(x as isize - radius)];
            for (k, w) in taps.iter().enumerate().skip(1) {
                acc += w * row[clamp(x as isize + k as isize - radius)];
            }
            out[x] = acc;
        }
        if !interior.is_empty() {
            let n = interior.len();
            let o = &mut out[interior.clone()];
            for (v, &p) in o.iter_mut().zip(&row[..n]) {
                *v = taps[0] * p;
            }
            for (k, w) in taps.iter().enumerate().skip(1) {
                for (v, &p) in o.iter_mut().zip(&row[k..k + n]) {
                    *v += w * p;
                }
            }
        }
    }
    for y in 0..side {
        let out = &mut patch[y * side..(y + 1) * side];
        let src = |k: usize| &tmp[clamp(y as isize + k as isize - radius) * side..][..side];
        for (v, &p) in out.iter_mut().zip(src(0)) {
            *v = taps[0] * p;
        }
        for (k, w) in taps.iter().enumerate().skip(1) {
            for (v, &p) in out.iter_mut().zip(src(k)) {
                *v += w * p;
            }
        }
    }
}

/// The IJG (libjpeg) luminance quantisation table, row-major over the 8x8 DCT coefficients.
const JPEG_LUMA: [u16; 64] = [
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56, 14, 17, 22, 29, 51,
    87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92, 49, 64, 78, 87, 103, 121, 120, 101,
    72, 92, 95, 98, 112, 100, 103, 99,
];

/// The quantiser step of each coefficient at `quality` (1..=100), libjpeg's scaling rule.
fn jpeg_steps(quality: u32) -> [f32; 64] {
    let q = quality.clamp(1, 100);
    let scale = if q < 50 { 5000 / q } else { 200 - 2 * q };
    JPEG_LUMA.map(|t| ((t as u32 * scale + 50) / 100).clamp(1, 255) as f32)
}

/// The orthonormal 8-point DCT-II basis: `basis[k][n]` = c(k) cos((2n + 1) k pi / 16).
fn dct_basis() -> [[f32; 8]; 8] {
    let mut basis = [[0.0f32; 8]; 8];
    for (k, row) in basis.iter_mut().enumerate() {
        let c = if k == 0 { (1.0f32 / 8.0).sqrt() } else { (2.0f32 / 8.0).sqrt() };
        for (n, b) in row.iter_mut().enumerate() {
            *b = c * ((2 * n + 1) as f32 * k as f32 * core::f32::consts::PI / 16.0).cos();
        }
    }
    basis
}

/// The 8x8 block at (`by`, `bx`) as 8-bit levels shifted by 128, the patch's last row and
/// column repeated past its edge.
fn jpeg_block(patch: &[f32], side: usize, by: usize, bx: usize) -> [[f32; 8]; 8] {
    let at = |v: usize| v.min(side - 1);
    let mut block = [[0.0f32; 8]; 8];
    for (y, row) in block.iter_mut().enumerate() {
        for (x, b) in row.iter_mut().enumerate() {
            *b = (patch[at(by + y) * side + at(bx + x)] * 255.0).round() - 128.0;
        }
    }
    block
}

/// JPEG's lossy step on a grey patch: 8-bit levels, level shift by 128, each 8x8 block (the
/// last partial blocks padded by repeating the edge) through the orthonormal 2-D DCT-II, each
/// coefficient rounded to its quantiser step, back through the inverse DCT, rounded to 8-bit
/// levels and clamped.
pub(crate) fn jpeg_quantise(patch: &mut [f32], side: usize, quality: u32) {
    let steps = jpeg_steps(quality);
    let basis = dct_basis();
    let mut basis_t = [[0.0f32; 8]; 8]; // basis_t[n][k] = basis[k][n]
    for (k, row) in basis.iter().enumerate() {
        for (n, &b) in row.iter().enumerate() {
            basis_t[n][k] = b;
        }
    }
    for by in (0..side).step_by(8) {
        for bx in (0..side).step_by(8) {
            let block = jpeg_block(patch, side, by, bx);
            // Each coefficient's sum runs over (y, x) in order, eight coefficients (v) or
            // outputs (x) side by side in lanes: the same products in the same order as one
            // sum at a time.
            let mut coef = [[0.0f32; 8]; 8];
            for (u, crow) in coef.iter_mut().enumerate() {
                let mut s = [0.0f32; 8];
                for y in 0..8 {
                    for x in 0..8 {
                        let (a, p) = (basis[u][y], block[y][x]);
                        for v in 0..8 {
                            s[v] += a * basis_t[x][v] * p;
                        }
                    }
                }
                for (v, c) in crow.iter_mut().enumerate() {
                    let step = steps[u * 8 + v];
                    *c = (s[v] / step).round() * step;
                }
            }
            for y in 0..8 {
                let mut s = [0.0f32; 8];
                for (u, crow) in coef.iter().enumerate() {
                    for (v, &c) in crow.iter().enumerate() {
                        let a = basis[u][y];
                        for x in 0..8 {
                            s[x] += a * basis[v][x] * c;
                        }
                    }
                }
                if by + y >= side {
                    continue;
                }
                for (x, &v) in s.iter().enumerate().take(side - bx.min(side)) {
                    patch[(by + y) * side + bx + x] = ((v + 128.0).round().clamp(0.0, 255.0)) / 255.0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plain Gaussian blur [`gaussian_blur`] is held to: each output's taps summed in
    /// order by an iterator, the edges clamped per tap.
    fn gaussian_blur_reference(patch: &mut [f32], side: usize, sigma: f32) {
        let radius = (3.0 * sigma).ceil().max(1.0) as isize;
        let mut taps: Vec<f32> = (-radius..=radius).map(|t| (-(t * t) as f32 / (2.0 * sigma * sigma)).exp()).collect();
        let total: f32 = taps.iter().sum();
        taps.iter_mut().for_each(|t| *t /= total);
        let clamp = |i: isize| i.clamp(0, side as isize - 1) as usize;
        let mut tmp = vec![0.0f32; patch.len()];
        for y in 0..side {
            let row = &patch[y * side..(y + 1) * side];
            for x in 0..side {
                tmp[y * side + x] =
                    taps.iter().enumerate().map(|(k, w)| w * row[clamp(x as isize + k as isize - radius)]).sum();
            }
        }
        for y in 0..side {
            for x in 0..side {
                patch[y * side + x] = taps
                    .iter()
                    .enumerate()
                    .map(|(k, w)| w * tmp[clamp(y as isize + k as isize - radius) * side + x])
                    .sum();
            }
        }
    }

    /// The plain JPEG step [`jpeg_quantise`] is held to: every coefficient and output one sum
    /// at a time over the 64 products.
    fn jpeg_quantise_reference(patch: &mut [f32], side: usize, quality: u32) {
        let steps = jpeg_steps(quality);
        let basis = dct_basis();
        for by in (0..side).step_by(8) {
            for bx in (0..side).step_by(8) {
                let block = jpeg_block(patch, side, by, bx);
                let mut coef = [[0.0f32; 8]; 8];
                for (u, crow) in coef.iter_mut().enumerate() {
                    for (v, c) in crow.iter_mut().enumerate() {
                        let mut s = 0.0f32;
                        for y in 0..8 {
                            for x in 0..8 {
                                s += basis[u][y] * basis[v][x] * block[y][x];
                            }
                        }
                        let step = steps[u * 8 + v];
                        *c = (s / step).round() * step;
                    }
                }
                for y in 0..8 {
                    for x in 0..8 {
                        if by + y >= side || bx + x >= side {
                            continue;
                        }
                        let mut s = 0.0f32;
                        for (u, crow) in coef.iter().enumerate() {
                            for (v, c) in crow.iter().enumerate() {
                                s += basis[u][y] * basis[v][x] * c;
                            }
                        }
                        patch[(by + y) * side + bx + x] = ((s + 128.0).round().clamp(0.0, 255.0)) / 255.0;
                    }
                }
            }
        }
    }

    /// The row-at-a-time blur and the lane-wise JPEG give their plain versions' bits, on
    /// sides that are and are not multiples of 8 and blurs wider than the patch.
    #[test]
    fn fast_blur_and_jpeg_equal_their_references_bit_for_bit() {
        let mut rng = Rng::new(11);
        for &side in &[128usize, 37, 8, 5, 1] {
            let src: Vec<f32> = (0..side * side).map(|_| rng.uniform()).collect();
            for &sigma in &[0.3f32, 1.0, 2.0, 5.5] {
                let (mut a, mut b) = (src.clone(), src.clone());
                gaussian_blur(&mut a, side, sigma);
                gaussian_blur_reference(&mut b, side, sigma);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a), bits(&b), "blur side {side} sigma {sigma}");
            }
            for &q in &[5u32, 15, 50, 95] {
                let (mut a, mut b) = (src.clone(), src.clone());
                jpeg_quantise(&mut a, side, q);
                jpeg_quantise_reference(&mut b, side, q);
                assert_eq!(
                    a.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                    b.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                    "jpeg side {side} q {q}"
                );
            }
        }
    }

    fn ramp(side: usize) -> Vec<f32> {
        (0..side * side).map(|i| ((i % side) as f32 * 7.0 + (i / side) as f32 * 3.0) % 256.0 / 255.0).collect()
    }

    #[test]
    fn jpeg_at_top_quality_is_close_and_low_quality_is_blocky() {
        let side = 20; // partial blocks at the right and bottom
        let src = ramp(side);
        let mut hi = src.clone();
        jpeg_quantise(&mut hi, side, 100);
        let err_hi = src.iter().zip(&hi).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(err_hi <= 3.0 / 255.0, "quality 100 moved a pixel by {err_hi}");
        let mut lo = src.clone();
        jpeg_quantise(&mut lo, side, 5);
        let err_lo = src.iter().zip(&lo).map(|(a, b)| (a - b).abs()).sum::<f32>() / src.len() as f32;
        assert!(err_lo > 4.0 / 255.0, "quality 5 barely changed the patch: mean {err_lo}");
        assert!(lo.iter().all(|v| (0.0..=1.0).contains(v) && (v * 255.0 - (v * 255.0).round()).abs() < 1e-3));
    }

    #[test]
    fn jpeg_steps_follow_libjpeg_scaling() {
        assert_eq!(jpeg_steps(50)[0], 16.0);
        assert_eq!(jpeg_steps(100), [1.0; 64]);
        assert_eq!(jpeg_steps(25)[0], 32.0); // scale 200 %
        assert_eq!(jpeg_steps(1)[63], 255.0); // clamped
    }

    #[test]
    fn gaussian_blur_keeps_a_constant_and_the_mean_of_a_symmetric_patch() {
        let side = 16;
        let mut flat = vec![0.4f32; side * side];
        gaussian_blur(&mut flat, side, 1.5);
        assert!(flat.iter().all(|v| (v - 0.4).abs() < 1e-6));
        let mut dot = vec![0.0f32; side * side];
        dot[8 * side + 8] = 1.0;
        gaussian_blur(&mut dot, side, 1.0);
        let total: f32 = dot.iter().sum();
        assert!((total - 1.0).abs() < 1e-5, "mass {total}");
        assert!((dot[8 * side + 7] - dot[8 * side + 9]).abs() < 1e-6 && dot[8 * side + 8] < 0.2);
    }

    #[test]
    fn each_new_augmentation_changes_the_patch_and_stays_in_range() {
        let side = 32;
        let src = ramp(side);
        let cases = [
            Augment { gamma: 3.0, ..Augment::default() },
            Augment { shading: 0.8, ..Augment::default() },
            Augment { defocus: 3.0, ..Augment::default() },
            Augment { jpeg: 5, ..Augment::default() },
        ];
        for aug in cases {
            aug.check().unwrap();
            // Some draws skip (probability 1/2, or a draw near the identity): some seed changes it.
            let changed = (0..16).any(|s| {
                let mut p = src.clone();
                aug.apply(&mut p, side, &mut Rng::new(s));
                assert!(p.iter().all(|v| (0.0..=1.0).contains(v)), "{aug:?} left [0, 1]");
                p.iter().zip(&src).map(|(a, b)| (a - b).abs()).sum::<f32>() > 0.5
            });
            assert!(changed, "{aug:?} never changed the patch");
        }
    }

    #[test]
    fn old_settings_draw_the_same_as_before_the_new_augmentations() {
        // With only the original five on, the new ones draw nothing: the stream is consumed
        // exactly as the original order did, so older runs' pairs are unchanged.
        let side = 16;
        let aug =
            Augment { motion_blur: 5, noise: 0.1, brightness: 0.2, contrast: 0.3, occlusions: 2, ..Default::default() };
        let mut p = ramp(side);
        let mut rng = Rng::new(3);
        aug.apply(&mut p, side, &mut rng);
        let mut q = ramp(side);
        let mut rng2 = Rng::new(3);
        if rng2.uniform() < 0.5 {
            let len = 2 + rng2.below(4) as usize;
            let dir = rng2.below(4) as usize;
            motion_blur(&mut q, side, len, dir);
        }
        let b = rng2.range(-0.2, 0.2);
        let c = 1.0 + rng2.range(-0.3, 0.3);
        q.iter_mut().for_each(|v| *v = ((*v - 0.5) * c + 0.5 + b).clamp(0.0, 1.0));
        let sigma = rng2.range(0.0, 0.1);
        q.iter_mut().for_each(|v| *v = (*v + sigma * rng2.normal()).clamp(0.0, 1.0));
        let n = rng2.below(3);
        for _ in 0..n {
            let rw = 1 + rng2.below(3) as usize;
            let rh = 1 + rng2.below(3) as usize;
            let x0 = rng2.below((side - rw) as u64) as usize;
            let y0 = rng2.below((side - rh) as u64) as usize;
            let level = rng2.uniform();
            for y in y0..(y0 + rh).min(side) {
                q[y * side + x0..y * side + (x0 + rw).min(side)].fill(level);
            }
        }
        assert_eq!(p, q);
    }

    #[test]
    fn ranges_are_checked() {
        assert!(Augment::REAL_PHOTO.check().is_ok());
        assert!(Augment { gamma: 0.5, ..Default::default() }.check().is_err());
        assert!(Augment { jpeg: 96, ..Default::default() }.check().is_err());
        assert!(Augment { defocus: f32::NAN, ..Default::default() }.check().is_err());
        assert!(Augment { shading: 1.5, ..Default::default() }.check().is_err());
    }
}
