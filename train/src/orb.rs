//! ORB features (Rublee et al., ICCV 2011) from scratch, with OpenCV's default parameters, as the
//! paper's baseline used them:
//!
//! 1. an 8-level pyramid, scale factor 1.2 (bilinear resize of the previous level), and the 500
//!    features shared between levels as a geometric series (level i gets 500 * 1.2^-i / sum);
//! 2. FAST-9 on a 16-pixel Bresenham circle of radius 3, threshold 20, 3x3 non-maximum
//!    suppression on the FAST score; keypoints within `edge_threshold` (31) px of a level's border
//!    dropped; the best 2n by FAST score kept, then the best n by the Harris response (7x7 block
//!    of 3x3 Sobel gradients, k = 0.04);
//! 3. orientation by the intensity centroid over the disc of radius 15 (patch size 31);
//! 4. a steered 256-bit BRIEF descriptor on the level image smoothed by a 7x7 Gaussian (sigma 2):
//!    256 point pairs drawn once from an isotropic Gaussian (sigma = patch/5) by a fixed seed
//!    ([`PATTERN_SEED`]; our own pattern, not OpenCV's learned one), rotated by the keypoint's
//!    angle; bit k = I(p_k) < I(q_k).
//!
//! Keypoint coordinates are reported in the level-0 image's pixels (x right, y down, pixel
//! centres at integers, as OpenCV). Only `alloc`-style code and float maths: nothing here needs
//! an operating system.

use homnet_core::geometry::{find_homography_ransac, RansacFit, RansacParams};
use homnet_core::Rng;

/// The sampling pattern's seed: changing it changes every descriptor.
pub const PATTERN_SEED: u64 = 0x002B_2011;

/// OpenCV's `ORB_create()` defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbParams {
    /// Keypoints kept per image (best Harris response first).
    pub features: usize,
    /// Scale between pyramid levels.
    pub scale_factor: f32,
    /// Pyramid levels.
    pub levels: usize,
    /// FAST threshold (grey levels).
    pub fast_threshold: u8,
    /// Border without keypoints, pixels.
    pub edge_threshold: usize,
    /// Side of the descriptor's patch.
    pub patch_size: usize,
    /// Harris detector's k.
    pub harris_k: f32,
}

impl Default for OrbParams {
    fn default() -> OrbParams {
        OrbParams {
            features: 500,
            scale_factor: 1.2,
            levels: 8,
            fast_threshold: 20,
            edge_threshold: 31,
            patch_size: 31,
            harris_k: 0.04,
        }
    }
}

/// An 8-bit grayscale image, row-major.
#[derive(Clone, PartialEq)]
pub struct Gray8 {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major grey values.
    pub data: Vec<u8>,
}

impl core::fmt::Debug for Gray8 {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Gray8({}x{})", self.width, self.height)
    }
}

impl Gray8 {
    /// None if `data` does not hold `width * height` pixels.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Option<Gray8> {
        (width.checked_mul(height) == Some(data.len())).then_some(Gray8 { width, height, data })
    }

    fn at(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }
}

/// A detected keypoint, in level-0 pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    /// Level-0 pixel coordinates.
    pub x: f32,
    /// Vertical position.
    pub y: f32,
    /// Pyramid level it was found on.
    pub level: usize,
    /// Harris response (ranking only).
    pub response: f32,
    /// Radians, atan2 of the intensity centroid.
    pub angle: f32,
}

/// A 256-bit binary descriptor.
pub type Descriptor = [u64; 4];

/// Hamming distance between two descriptors.
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    a.iter().zip(b).map(|(x, y)| (x ^ y).count_ones()).sum()
}

/// The 16 circle offsets of FAST (radius 3), clockwise from the top.
const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// FAST-9 score at (x, y) (3 <= x < w-3, 3 <= y < h-3): the largest t such that 9 contiguous
/// circle pixels are all brighter than p + t or all darker than p - t, minus 1 (so a pixel is a
/// corner at threshold `thr` iff its score >= thr); 0 if not even a corner at threshold 0.
fn fast_score(img: &Gray8, x: usize, y: usize) -> i32 {
    let p = img.at(x, y) as i32;
    let mut d = [0i32; 16];
    for (k, &(dx, dy)) in CIRCLE.iter().enumerate() {
        d[k] = img.at((x as i32 + dx) as usize, (y as i32 + dy) as usize) as i32 - p;
    }
    let mut best = 0;
    for start in 0..16 {
        let (mut bright, mut dark) = (i32::MAX, i32::MAX);
        for k in 0..9 {
            let v = d[(start + k) % 16];
            bright = bright.min(v);
            dark = dark.min(-v);
        }
        best = best.max(bright - 1).max(dark - 1);
    }
    best
}

/// True if 9 contiguous circle pixels are all brighter than p + thr or all darker than p - thr
/// (bit masks of the 16 pixels, doubled so runs may wrap, ANDed with 8 shifts of themselves).
fn is_fast_corner(img: &Gray8, x: usize, y: usize, thr: i32) -> bool {
    let p = img.at(x, y) as i32;
    let (mut bright, mut dark) = (0u32, 0u32);
    for (k, &(dx, dy)) in CIRCLE.iter().enumerate() {
        let v = img.at((x as i32 + dx) as usize, (y as i32 + dy) as usize) as i32;
        bright |= ((v > p + thr) as u32) << k;
        dark |= ((v < p - thr) as u32) << k;
    }
    let run9 = |m: u32| {
        let m = m | (m << 16);
        let mut r = m;
        for s in 1..9 {
            r &= m >> s;
        }
        r != 0
    };
    run9(bright) || run9(dark)
}

/// FAST-9 corners with 3x3 non-maximum suppression: (x, y, score), row-major order.
fn fast_corners(img: &Gray8, threshold: u8) -> Vec<(usize, usize, i32)> {
    let (w, h) = (img.width, img.height);
    if w < 7 || h < 7 {
        return Vec::new();
    }
    let thr = threshold as i32;
    let mut score = vec![0i32; w * h];
    for y in 3..h - 3 {
        for x in 3..w - 3 {
            // Quick rejection: a 9-arc always contains two of the four compass pixels.
            let p = img.at(x, y) as i32;
            let compass = [img.at(x, y - 3), img.at(x + 3, y), img.at(x, y + 3), img.at(x - 3, y)];
            let bright = compass.iter().filter(|&&v| v as i32 > p + thr).count();
            let dark = compass.iter().filter(|&&v| (v as i32) < p - thr).count();
            if bright < 2 && dark < 2 {
                continue;
            }
            if !is_fast_corner(img, x, y, thr) {
                continue;
            }
            let s = fast_score(img, x, y);
            if s >= thr {
                score[y * w + x] = s;
            }
        }
    }
    let mut out = Vec::new();
    for y in 3..h - 3 {
        for x in 3..w - 3 {
            let s = score[y * w + x];
            if s == 0 {
                continue;
            }
            let mut is_max = true;
            'n: for ny in y - 1..=y + 1 {
                for nx in x - 1..=x + 1 {
                    if (nx, ny) != (x, y) && score[ny * w + nx] >= s {
                        // Ties: keep the first in row-major order, as a strict maximum would
                        // drop both.
                        if score[ny * w + nx] > s || (ny, nx) < (y, x) {
                            is_max = false;
                            break 'n;
                        }
                    }
                }
            }
            if is_max {
                out.push((x, y, s));
            }
        }
    }
    out
}

/// Harris response at integer (x, y) over a 7x7 block of 3x3 Sobel gradients (the caller keeps
/// the block and its Sobel ring inside the image).
fn harris(img: &Gray8, x: usize, y: usize, k: f32) -> f32 {
    let (mut a, mut b, mut c) = (0f64, 0f64, 0f64);
    for v in y - 3..=y + 3 {
        for u in x - 3..=x + 3 {
            let p = |du: i32, dv: i32| img.at((u as i32 + du) as usize, (v as i32 + dv) as usize) as f64;
            let ix = (p(1, -1) + 2.0 * p(1, 0) + p(1, 1)) - (p(-1, -1) + 2.0 * p(-1, 0) + p(-1, 1));
            let iy = (p(-1, 1) + 2.0 * p(0, 1) + p(1, 1)) - (p(-1, -1) + 2.0 * p(0, -1) + p(1, -1));
            a += ix * ix;
            b += iy * iy;
            c += ix * iy;
        }
    }
    // OpenCV's normalisation (1 / (4 * block * 255))^4 keeps the numbers small; ranking is the same.
    let scale = 1.0 / (4.0 * 7.0 * 255.0);
    let (a, b, c) = (a * scale * scale, b * scale * scale, c * scale * scale);
    ((a * b - c * c) - k as f64 * (a + b) * (a + b)) as f32
}

/// Bilinear resize with pixel centres aligned (OpenCV's INTER_LINEAR convention), rounded to u8.
fn resize_bilinear(img: &Gray8, w: usize, h: usize) -> Gray8 {
    let (sx, sy) = (img.width as f32 / w as f32, img.height as f32 / h as f32);
    let mut data = Vec::with_capacity(w * h);
    for y in 0..h {
        let fy = ((y as f32 + 0.5) * sy - 0.5).max(0.0);
        let y0 = (fy as usize).min(img.height - 1);
        let y1 = (y0 + 1).min(img.height - 1);
        let ty = fy - y0 as f32;
        for x in 0..w {
            let fx = ((x as f32 + 0.5) * sx - 0.5).max(0.0);
            let x0 = (fx as usize).min(img.width - 1);
            let x1 = (x0 + 1).min(img.width - 1);
            let tx = fx - x0 as f32;
            let top = img.at(x0, y0) as f32 * (1.0 - tx) + img.at(x1, y0) as f32 * tx;
            let bot = img.at(x0, y1) as f32 * (1.0 - tx) + img.at(x1, y1) as f32 * tx;
            data.push((top * (1.0 - ty) + bot * ty + 0.5) as u8);
        }
    }
    Gray8 { width: w, height: h, data }
}

/// Reflect-101 index (…, 2, 1, 0, 1, 2, …) into 0..n.
fn reflect101(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let mut i = i.rem_euclid(period);
    if i >= n as isize {
        i = period - i;
    }
    i as usize
}

/// 7x7 Gaussian blur, sigma 2, separable, reflect-101 borders, rounded to u8.
fn gaussian_blur7(img: &Gray8) -> Gray8 {
    let mut kernel = [0f32; 7];
    for (i, k) in kernel.iter_mut().enumerate() {
        let d = i as f32 - 3.0;
        *k = (-(d * d) / (2.0 * 4.0)).exp();
    }
    let sum: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|k| *k /= sum);
    let (w, h) = (img.width, img.height);
    let mut tmp = vec![0f32; w * h];
    for y in 0..h {
        let row = &img.data[y * w..(y + 1) * w];
        for x in 0..w {
            let mut acc = 0.0;
            if x >= 3 && x + 3 < w {
                for (i, k) in kernel.iter().enumerate() {
                    acc += k * row[x + i - 3] as f32;
                }
            } else {
                for (i, k) in kernel.iter().enumerate() {
                    acc += k * row[reflect101(x as isize + i as isize - 3, w)] as f32;
                }
            }
            tmp[y * w + x] = acc;
        }
    }
    let mut data = vec![0u8; w * h];
    for y in 0..h {
        let rows: [usize; 7] = core::array::from_fn(|i| reflect101(y as isize + i as isize - 3, h) * w);
        for x in 0..w {
            let mut acc = 0.0;
            for (k, r) in kernel.iter().zip(&rows) {
                acc += k * tmp[r + x];
            }
            data[y * w + x] = (acc + 0.5).clamp(0.0, 255.0) as u8;
        }
    }
    Gray8 { width: w, height: h, data }
}

/// Intensity-centroid angle over the disc of radius `r` around integer (x, y).
fn centroid_angle(img: &Gray8, x: usize, y: usize, r: i32) -> f32 {
    let (mut m10, mut m01) = (0i64, 0i64);
    for dv in -r..=r {
        for du in -r..=r {
            if du * du + dv * dv <= r * r {
                let v = img.at((x as i32 + du) as usize, (y as i32 + dv) as usize) as i64;
                m10 += du as i64 * v;
                m01 += dv as i64 * v;
            }
        }
    }
    (m01 as f32).atan2(m10 as f32)
}

/// The 256 point pairs of the descriptor, inside the disc of radius `patch/2 - 2` so that any
/// rotation stays within the patch.
pub fn sampling_pattern(patch_size: usize) -> Vec<[(f32, f32); 2]> {
    let mut rng = Rng::new(PATTERN_SEED);
    let sigma = patch_size as f32 / 5.0;
    let radius = (patch_size / 2) as f32 - 2.0;
    let mut point = || loop {
        let (x, y) = (rng.normal() * sigma, rng.normal() * sigma);
        if x * x + y * y <= radius * radius {
            return (x, y);
        }
    };
    (0..256).map(|_| [point(), point()]).collect()
}

/// Features per level: `total` split as a geometric series over the levels (ratio 1/scale).
fn features_per_level(p: &OrbParams) -> Vec<usize> {
    let factor = 1.0 / p.scale_factor as f64;
    let mut per = p.features as f64 * (1.0 - factor) / (1.0 - factor.powi(p.levels as i32));
    let mut out = Vec::with_capacity(p.levels);
    let mut sum = 0;
    for _ in 0..p.levels.saturating_sub(1) {
        let n = (per.round() as usize).min(p.features - sum);
        out.push(n);
        sum += n;
        per *= factor;
    }
    out.push(p.features.saturating_sub(sum));
    out
}

/// Detects up to `params.features` keypoints and computes their descriptors.
pub fn detect_and_describe(img: &Gray8, params: &OrbParams) -> (Vec<Keypoint>, Vec<Descriptor>) {
    let pattern = sampling_pattern(params.patch_size);
    let half = (params.patch_size / 2) as i32;
    let border = params.edge_threshold.max(params.patch_size / 2 + 2);
    let mut keypoints = Vec::new();
    let mut descriptors = Vec::new();
    let mut level_img = img.clone();
    for (level, &wanted) in features_per_level(params).iter().enumerate() {
        let scale = params.scale_factor.powi(level as i32);
        if level > 0 {
            let w = (img.width as f32 / scale).round() as usize;
            let h = (img.height as f32 / scale).round() as usize;
            if w < 1 || h < 1 {
                break;
            }
            level_img = resize_bilinear(&level_img, w, h);
        }
        let (w, h) = (level_img.width, level_img.height);
        if wanted == 0 || w <= 2 * border || h <= 2 * border {
            continue;
        }
        let mut corners: Vec<(usize, usize, i32)> = fast_corners(&level_img, params.fast_threshold)
            .into_iter()
            .filter(|&(x, y, _)| x >= border && y >= border && x < w - border && y < h - border)
            .collect();
        // The best 2n by FAST score (stable: ties keep raster order), then the best n by Harris.
        corners.sort_by_key(|c| std::cmp::Reverse(c.2));
        corners.truncate(2 * wanted);
        let mut scored: Vec<(usize, usize, f32)> =
            corners.iter().map(|&(x, y, _)| (x, y, harris(&level_img, x, y, params.harris_k))).collect();
        scored.sort_by(|a, b| b.2.total_cmp(&a.2));
        scored.truncate(wanted);
        let blurred = gaussian_blur7(&level_img);
        for &(x, y, response) in &scored {
            let angle = centroid_angle(&level_img, x, y, half);
            let (s, c) = angle.sin_cos();
            let mut d = [0u64; 4];
            for (k, [p, q]) in pattern.iter().enumerate() {
                let sample = |(px, py): (f32, f32)| {
                    let u = (px * c - py * s).round() as i32;
                    let v = (px * s + py * c).round() as i32;
                    blurred.at((x as i32 + u) as usize, (y as i32 + v) as usize)
                };
                if sample(*p) < sample(*q) {
                    d[k / 64] |= 1 << (k % 64);
                }
            }
            keypoints.push(Keypoint { x: x as f32 * scale, y: y as f32 * scale, level, response, angle });
            descriptors.push(d);
        }
    }
    (keypoints, descriptors)
}

/// A match from descriptor `a` (first image) to `b` (second image).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Index of the keypoint in A.
    pub a: usize,
    /// Index in B.
    pub b: usize,
    /// Hamming distance.
    pub distance: u32,
}

fn nearest(d: &Descriptor, set: &[Descriptor]) -> Option<(usize, u32)> {
    let mut best: Option<(usize, u32)> = None;
    for (j, e) in set.iter().enumerate() {
        let h = hamming(d, e);
        if best.is_none_or(|(_, bh)| h < bh) {
            best = Some((j, h));
        }
    }
    best
}

/// Brute-force Hamming matching with a cross check (a's nearest is b and b's nearest is a; the
/// first on ties), sorted by distance (stable: ties keep a's order).
pub fn match_cross_checked(a: &[Descriptor], b: &[Descriptor]) -> Vec<Match> {
    let back: Vec<Option<(usize, u32)>> = b.iter().map(|d| nearest(d, a)).collect();
    let mut out: Vec<Match> = a
        .iter()
        .enumerate()
        .filter_map(|(i, d)| {
            let (j, dist) = nearest(d, b)?;
            (back[j].map(|(k, _)| k) == Some(i)).then_some(Match { a: i, b: j, distance: dist })
        })
        .collect();
    out.sort_by_key(|m| m.distance);
    out
}

/// Why ORB + RANSAC gave no homography.
#[derive(Debug, Clone, PartialEq)]
pub enum OrbFailure {
    /// Fewer than 4 cross-checked matches (too little texture, or images too small for the
    /// 31 px border).
    TooFewMatches {
        /// Keypoints found in A.
        keypoints_a: usize,
        /// Keypoints found in B.
        keypoints_b: usize,
        /// Cross-checked matches.
        matches: usize,
    },
    /// RANSAC found no usable model.
    Ransac(String),
}

impl core::fmt::Display for OrbFailure {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            OrbFailure::TooFewMatches { keypoints_a, keypoints_b, matches } => write!(
                f,
                "too few ORB matches: {keypoints_a} and {keypoints_b} keypoints, {matches} cross-checked matches (need 4)"
            ),
            OrbFailure::Ransac(e) => write!(f, "RANSAC found no homography: {e}"),
        }
    }
}

/// The paper's baseline: ORB on both images, cross-checked brute-force Hamming matches, the
/// `best` (25) closest fed to RANSAC (3 px). Returns the homography mapping A's pixels to B's.
pub fn estimate_a_to_b(
    a: &Gray8,
    b: &Gray8,
    orb: &OrbParams,
    best: usize,
    ransac: &RansacParams,
) -> Result<RansacFit, OrbFailure> {
    let (ka, da) = detect_and_describe(a, orb);
    let (kb, db) = detect_and_describe(b, orb);
    let mut m = match_cross_checked(&da, &db);
    m.truncate(best);
    if m.len() < 4 {
        return Err(OrbFailure::TooFewMatches { keypoints_a: ka.len(), keypoints_b: kb.len(), matches: m.len() });
    }
    let src: Vec<[f64; 2]> = m.iter().map(|m| [ka[m.a].x as f64, ka[m.a].y as f64]).collect();
    let dst: Vec<[f64; 2]> = m.iter().map(|m| [kb[m.b].x as f64, kb[m.b].y as f64]).collect();
    find_homography_ransac(&src, &dst, ransac).map_err(|e| OrbFailure::Ransac(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn textured(w: usize, h: usize, seed: u64) -> Gray8 {
        // Smooth random blobs: corners at many scales.
        let mut rng = Rng::new(seed);
        let blobs: Vec<(f32, f32, f32, f32)> = (0..60)
            .map(|_| (rng.uniform() * w as f32, rng.uniform() * h as f32, 3.0 + rng.uniform() * 12.0, rng.uniform()))
            .collect();
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let mut v = 0.2f32;
                for &(bx, by, r, a) in &blobs {
                    if (x - bx).abs() < r && (y - by).abs() < r * 0.7 {
                        v += a * 0.5;
                    }
                }
                (v.fract() * 255.0) as u8
            })
            .collect();
        Gray8::new(w, h, data).unwrap()
    }

    #[test]
    fn fast_finds_a_bright_square_corner_and_nothing_on_flat_images() {
        let mut data = vec![50u8; 40 * 40];
        for y in 20..40 {
            for x in 20..40 {
                data[y * 40 + x] = 200;
            }
        }
        let img = Gray8::new(40, 40, data).unwrap();
        let c = fast_corners(&img, 20);
        assert!(c.iter().any(|&(x, y, _)| (19..=21).contains(&x) && (19..=21).contains(&y)), "{c:?}");
        assert!(c.iter().all(|&(x, y, _)| x >= 17 && y >= 17), "corners only near the square's corner: {c:?}");
        assert!(fast_corners(&Gray8::new(40, 40, vec![90; 1600]).unwrap(), 20).is_empty());
    }

    #[test]
    fn fast_score_is_the_largest_passing_threshold() {
        // Centre 100, an arc of exactly 9 pixels at 100 + 37, the rest at 100.
        let mut data = vec![100u8; 7 * 7];
        for &(dx, dy) in &CIRCLE[..9] {
            data[((3 + dy) * 7 + 3 + dx) as usize] = 137;
        }
        let img = Gray8::new(7, 7, data).unwrap();
        assert_eq!(fast_score(&img, 3, 3), 36);
    }

    #[test]
    fn the_corner_test_agrees_with_the_score() {
        let img = textured(64, 64, 3);
        for y in 3..61 {
            for x in 3..61 {
                for thr in [5, 20, 60] {
                    assert_eq!(is_fast_corner(&img, x, y, thr), fast_score(&img, x, y) >= thr, "({x}, {y}) at {thr}");
                }
            }
        }
    }

    #[test]
    fn levels_share_500_features_like_opencv() {
        let n = features_per_level(&OrbParams::default());
        assert_eq!(n.len(), 8);
        assert_eq!(n.iter().sum::<usize>(), 500);
        assert_eq!(n[0], 109);
        assert!(n.windows(2).all(|w| w[0] >= w[1]));
    }

    #[test]
    fn descriptors_match_under_translation() {
        let big = textured(300, 300, 7);
        let crop = |ox: usize, oy: usize| {
            let data = (0..256 * 256).map(|i| big.at(ox + i % 256, oy + i / 256)).collect();
            Gray8::new(256, 256, data).unwrap()
        };
        let (a, b) = (crop(10, 20), crop(17, 15));
        let (ka, da) = detect_and_describe(&a, &OrbParams::default());
        let (kb, db) = detect_and_describe(&b, &OrbParams::default());
        assert!(ka.len() > 100 && kb.len() > 100, "{} {}", ka.len(), kb.len());
        let m = match_cross_checked(&da, &db);
        let good = m
            .iter()
            .take(50)
            .filter(|m| {
                let (p, q) = (ka[m.a], kb[m.b]);
                ((p.x - 7.0 - q.x).abs() < 1.5) && ((p.y + 5.0 - q.y).abs() < 1.5)
            })
            .count();
        assert!(good >= 40, "{good} of the 50 best matches agree with the shift (-7, +5)");
    }

    #[test]
    fn hamming_counts_bits() {
        assert_eq!(hamming(&[0, 0, 0, 0], &[u64::MAX, 1, 0, 3]), 64 + 1 + 2);
    }
}
