//! Blob keypoints and gradient-histogram descriptors for real pairs: the detector and descriptor
//! Lowe described for SIFT (2004), written here from the paper's description.
//!
//! ORB's FAST corners and binary tests are cheap but brittle under blur, a change of zoom and
//! wide viewpoint changes; a blob found as an extremum of the difference of Gaussians across
//! scale, described by histograms of gradient orientation around it, holds under all three.
//!
//! - **Scale space**: octaves halving the image until its smaller side is below 16 px; in each,
//!   `intervals + 3` Gaussian images with sigma growing by `2^(1/intervals)` from `sigma`
//!   (1.6, the input assumed blurred by 0.5 px), and their differences.
//! - **Keypoints**: extrema among the 26 neighbours in position and scale, placed to sub-pixel
//!   and sub-scale by a quadratic fit (up to five steps), dropped when the fitted contrast is below
//!   `contrast / intervals` (grey levels in [0, 1]) or when the principal curvatures' ratio exceeds
//!   `edge_ratio` (an edge, not a blob). The `max_features` strongest by contrast are kept.
//! - **Orientation**: a 36-bin histogram of gradient directions within 3 x 1.5 sigma, weighted by
//!   magnitude and a Gaussian of 1.5 sigma, smoothed; every peak at 80% of the highest or more
//!   gives a keypoint, its angle interpolated by a parabola.
//! - **Descriptor**: a 4 x 4 grid of 8-bin orientation histograms over a window of 12 sigma
//!   turned to the keypoint's angle, each sample spread trilinearly; normalised, clipped at 0.2,
//!   normalised again, then square-rooted after an L1 normalisation (RootSIFT: Euclidean distance
//!   between the results is the Hellinger distance between the histograms) so each descriptor
//!   has unit length.
//!
//! Matching ([`match_ratio`]) finds each of A's descriptors' two nearest in B by one matrix
//! product (unit vectors: squared distance is 2 - 2 x dot product) and keeps it when the nearest
//! is closer than `ratio` times the second.

use crate::image_io::GrayImage;
use crate::orb::Gray8;
use rayon::prelude::*;

/// Length of a descriptor.
pub const DESCRIPTOR_LEN: usize = 128;
/// A descriptor: unit length (see the module docs).
pub type DogDescriptor = [f32; DESCRIPTOR_LEN];

/// The detector's settings (the module docs give what each does).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DogParams {
    /// Scales sampled per octave.
    pub intervals: usize,
    /// Blur of each octave's first image, in that octave's pixels.
    pub sigma: f32,
    /// Least contrast of a keypoint (grey levels in [0, 1]), divided by `intervals`.
    pub contrast: f32,
    /// Largest ratio of principal curvatures.
    pub edge_ratio: f32,
    /// Most keypoints kept per image (the strongest).
    pub max_features: usize,
    /// The image is doubled in size first when its larger side is below this (finer blobs for
    /// small images; 0: never).
    pub double_below: usize,
}

impl Default for DogParams {
    fn default() -> DogParams {
        DogParams { intervals: 3, sigma: 1.6, contrast: 0.04, edge_ratio: 10.0, max_features: 4000, double_below: 800 }
    }
}

/// A keypoint in the input image's pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DogKeypoint {
    /// Column (pixel centres at integers).
    pub x: f32,
    /// Row.
    pub y: f32,
    /// Blur at which it was found, in input pixels.
    pub scale: f32,
    /// Dominant gradient direction, radians.
    pub angle: f32,
    /// Contrast of the fitted extremum (absolute).
    pub response: f32,
}

/// The scale space's images: grey levels in [0, 1] (differences of them in [-1, 1]).
type Plane = GrayImage;

/// A pixel by column and row.
trait At {
    fn at(&self, x: usize, y: usize) -> f32;
}

impl At for Plane {
    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }
}

fn blur(src: &Plane, sigma: f32) -> Plane {
    src.blurred(sigma)
}

/// Every other pixel of every other row.
fn halve(src: &Plane) -> Plane {
    let (w, h) = (src.width / 2, src.height / 2);
    let v = (0..w * h).map(|i| src.at(2 * (i % w), 2 * (i / w))).collect();
    Plane { width: w, height: h, data: v }
}

/// Twice the size, bilinear (pixel centres at integers: output (x, y) samples input (x/2, y/2)).
fn double(src: &Plane) -> Plane {
    let (w, h) = (src.width * 2, src.height * 2);
    let v = (0..w * h)
        .map(|i| {
            let (fx, fy) = ((i % w) as f32 / 2.0, (i / w) as f32 / 2.0);
            let (x0, y0) = (fx as usize, fy as usize);
            let (x1, y1) = ((x0 + 1).min(src.width - 1), (y0 + 1).min(src.height - 1));
            let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
            let top = src.at(x0, y0) * (1.0 - tx) + src.at(x1, y0) * tx;
            let bot = src.at(x0, y1) * (1.0 - tx) + src.at(x1, y1) * tx;
            top * (1.0 - ty) + bot * ty
        })
        .collect();
    Plane { width: w, height: h, data: v }
}

/// One octave: its Gaussian images and their differences.
struct Octave {
    gauss: Vec<Plane>,
    dog: Vec<Plane>,
}

fn octaves(img: &Gray8, p: &DogParams) -> (Vec<Octave>, f32) {
    let mut base =
        Plane { width: img.width, height: img.height, data: img.data.iter().map(|&v| v as f32 / 255.0).collect() };
    let mut assumed = 0.5f32;
    let mut unit = 1.0f32; // input pixels per octave-0 pixel
    if p.double_below > 0 && img.width.max(img.height) < p.double_below {
        base = double(&base);
        assumed *= 2.0;
        unit = 0.5;
    }
    let s = p.intervals;
    let k = 2f32.powf(1.0 / s as f32);
    // Incremental blurs from image i-1 to i within an octave.
    let steps: Vec<f32> = (1..s + 3)
        .map(|i| {
            let prev = p.sigma * k.powi(i as i32 - 1);
            let tot = prev * k;
            (tot * tot - prev * prev).sqrt()
        })
        .collect();
    let first = (p.sigma * p.sigma - assumed * assumed).max(0.01).sqrt();
    let mut cur = blur(&base, first);
    let mut out = Vec::new();
    while cur.width.min(cur.height) >= 16 {
        let mut gauss = vec![cur.clone()];
        for &st in &steps {
            let next = blur(gauss.last().unwrap(), st);
            gauss.push(next);
        }
        let dog = gauss
            .windows(2)
            .map(|g| Plane {
                width: g[0].width,
                height: g[0].height,
                data: g[1].data.iter().zip(&g[0].data).map(|(a, b)| a - b).collect(),
            })
            .collect();
        cur = halve(&gauss[s]);
        out.push(Octave { gauss, dog });
    }
    (out, unit)
}

/// A keypoint in its octave's pixels, before orientation.
struct Found {
    octave: usize,
    layer: usize,
    x: f32,
    y: f32,
    /// Blur in the octave's pixels.
    sigma: f32,
    response: f32,
}

/// Extrema of one octave, refined (module docs).
fn extrema(o: &Octave, oi: usize, p: &DogParams) -> Vec<Found> {
    let s = p.intervals;
    let (w, h) = (o.dog[0].width, o.dog[0].height);
    let pre = 0.5 * p.contrast / s as f32;
    const BORDER: usize = 5;
    if w <= 2 * BORDER || h <= 2 * BORDER {
        return Vec::new();
    }
    (1..=s)
        .flat_map(|l| (BORDER..h - BORDER).map(move |y| (l, y)))
        .collect::<Vec<_>>()
        .par_iter()
        .flat_map_iter(|&(l, y)| {
            let mut found = Vec::new();
            for x in BORDER..w - BORDER {
                let v = o.dog[l].at(x, y);
                if v.abs() <= pre {
                    continue;
                }
                let mut is_max = true;
                let mut is_min = true;
                'n: for d in &o.dog[l - 1..=l + 1] {
                    for yy in y - 1..=y + 1 {
                        for xx in x - 1..=x + 1 {
                            let u = d.at(xx, yy);
                            is_max &= v >= u;
                            is_min &= v <= u;
                            if !is_max && !is_min {
                                break 'n;
                            }
                        }
                    }
                }
                if is_max || is_min {
                    found.extend(refine(o, oi, l, x, y, p));
                }
            }
            found
        })
        .collect()
}

/// The quadratic fit around a discrete extremum; None when it wanders off, is weak or is an edge.
fn refine(o: &Octave, oi: usize, l0: usize, x0: usize, y0: usize, p: &DogParams) -> Option<Found> {
    let s = p.intervals;
    let (w, h) = (o.dog[0].width, o.dog[0].height);
    let (mut l, mut x, mut y) = (l0, x0, y0);
    for _ in 0..5 {
        let d = |dl: isize, dx: isize, dy: isize| {
            o.dog[(l as isize + dl) as usize].at((x as isize + dx) as usize, (y as isize + dy) as usize)
        };
        let c = d(0, 0, 0);
        let g = [(d(0, 1, 0) - d(0, -1, 0)) / 2.0, (d(0, 0, 1) - d(0, 0, -1)) / 2.0, (d(1, 0, 0) - d(-1, 0, 0)) / 2.0];
        let dxx = d(0, 1, 0) + d(0, -1, 0) - 2.0 * c;
        let dyy = d(0, 0, 1) + d(0, 0, -1) - 2.0 * c;
        let dss = d(1, 0, 0) + d(-1, 0, 0) - 2.0 * c;
        let dxy = (d(0, 1, 1) - d(0, -1, 1) - d(0, 1, -1) + d(0, -1, -1)) / 4.0;
        let dxs = (d(1, 1, 0) - d(1, -1, 0) - d(-1, 1, 0) + d(-1, -1, 0)) / 4.0;
        let dys = (d(1, 0, 1) - d(1, 0, -1) - d(-1, 0, 1) + d(-1, 0, -1)) / 4.0;
        let hm = [[dxx, dxy, dxs], [dxy, dyy, dys], [dxs, dys, dss]];
        let off = solve3(&hm, &g)?;
        let off = [-off[0], -off[1], -off[2]];
        if off.iter().all(|v| v.abs() < 0.5) {
            let contrast = c + 0.5 * (g[0] * off[0] + g[1] * off[1] + g[2] * off[2]);
            if contrast.abs() < p.contrast / s as f32 {
                return None;
            }
            let (tr, det) = (dxx + dyy, dxx * dyy - dxy * dxy);
            let r = p.edge_ratio;
            if det <= 0.0 || tr * tr * r >= (r + 1.0) * (r + 1.0) * det {
                return None;
            }
            let layer = l as f32 + off[2];
            return Some(Found {
                octave: oi,
                layer: l,
                x: x as f32 + off[0],
                y: y as f32 + off[1],
                sigma: p.sigma * 2f32.powf(layer / s as f32),
                response: contrast.abs(),
            });
        }
        if off.iter().any(|v| !v.is_finite() || v.abs() > 1e3) {
            return None;
        }
        let step = |v: usize, o: f32| (v as isize + o.round() as isize).max(0) as usize;
        (x, y, l) = (step(x, off[0]), step(y, off[1]), step(l, off[2]));
        if l < 1 || l > s || x < 5 || y < 5 || x >= w - 5 || y >= h - 5 {
            return None;
        }
    }
    None
}

/// `m x = b` for a 3x3 `m` by Cramer's rule; None when singular.
fn solve3(m: &[[f32; 3]; 3], b: &[f32; 3]) -> Option<[f32; 3]> {
    let det3 = |m: &[[f32; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det3(m);
    if d.abs() < 1e-12 || !d.is_finite() {
        return None;
    }
    let mut x = [0f32; 3];
    for (c, xc) in x.iter_mut().enumerate() {
        let mut mc = *m;
        for r in 0..3 {
            mc[r][c] = b[r];
        }
        *xc = det3(&mc) / d;
    }
    Some(x)
}

/// Gradient (dx, dy) of a Gaussian image by central differences, inside its border.
#[inline]
fn gradient(g: &Plane, x: usize, y: usize) -> (f32, f32) {
    (g.at(x + 1, y) - g.at(x - 1, y), g.at(x, y + 1) - g.at(x, y - 1))
}

/// The keypoint's dominant directions (module docs).
fn orientations(g: &Plane, f: &Found) -> Vec<f32> {
    const BINS: usize = 36;
    let sw = 1.5 * f.sigma;
    let r = (3.0 * sw).round() as isize;
    let (cx, cy) = (f.x.round() as isize, f.y.round() as isize);
    let mut hist = [0f32; BINS];
    for dy in -r..=r {
        for dx in -r..=r {
            let (x, y) = (cx + dx, cy + dy);
            if x < 1 || y < 1 || x >= g.width as isize - 1 || y >= g.height as isize - 1 {
                continue;
            }
            let (gx, gy) = gradient(g, x as usize, y as usize);
            let wgt = (-((dx * dx + dy * dy) as f32) / (2.0 * sw * sw)).exp();
            let a = gy.atan2(gx).rem_euclid(core::f32::consts::TAU);
            let b = ((a / core::f32::consts::TAU * BINS as f32) as usize).min(BINS - 1);
            hist[b] += wgt * (gx * gx + gy * gy).sqrt();
        }
    }
    for _ in 0..2 {
        let h0 = hist;
        for i in 0..BINS {
            hist[i] = (h0[(i + BINS - 1) % BINS] + h0[i] + h0[(i + 1) % BINS]) / 3.0;
        }
    }
    let top = hist.iter().cloned().fold(0.0, f32::max);
    if top <= 0.0 {
        return Vec::new();
    }
    (0..BINS)
        .filter_map(|i| {
            let (l, c, rr) = (hist[(i + BINS - 1) % BINS], hist[i], hist[(i + 1) % BINS]);
            if c < 0.8 * top || c <= l || c <= rr {
                return None;
            }
            let shift = 0.5 * (l - rr) / (l - 2.0 * c + rr);
            Some(((i as f32 + 0.5 + shift) / BINS as f32 * core::f32::consts::TAU).rem_euclid(core::f32::consts::TAU))
        })
        .collect()
}

/// The 4 x 4 x 8 descriptor at `angle` (module docs).
fn describe(g: &Plane, f: &Found, angle: f32) -> DogDescriptor {
    const D: usize = 4;
    const N: usize = 8;
    let cell = 3.0 * f.sigma;
    let radius = (cell * core::f32::consts::SQRT_2 * (D as f32 + 1.0) * 0.5).round() as isize;
    let (sn, cs) = angle.sin_cos();
    let mut hist = [0f32; (D + 2) * (D + 2) * (N + 2)];
    let (cx, cy) = (f.x.round() as isize, f.y.round() as isize);
    let (fx, fy) = (f.x - cx as f32, f.y - cy as f32);
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            let (x, y) = (cx + dx, cy + dy);
            if x < 1 || y < 1 || x >= g.width as isize - 1 || y >= g.height as isize - 1 {
                continue;
            }
            let (ox, oy) = (dx as f32 - fx, dy as f32 - fy);
            let u = (cs * ox + sn * oy) / cell;
            let v = (-sn * ox + cs * oy) / cell;
            let (cb, rb) = (u + D as f32 / 2.0 - 0.5, v + D as f32 / 2.0 - 0.5);
            if cb <= -1.0 || rb <= -1.0 || cb >= D as f32 || rb >= D as f32 {
                continue;
            }
            let (gx, gy) = gradient(g, x as usize, y as usize);
            let mag = (gx * gx + gy * gy).sqrt();
            let wgt = (-(u * u + v * v) / (2.0 * (0.5 * D as f32).powi(2))).exp();
            let ob = ((gy.atan2(gx) - angle).rem_euclid(core::f32::consts::TAU)) / core::f32::consts::TAU * N as f32;
            let (r0, c0, o0) = (rb.floor(), cb.floor(), ob.floor());
            let (tr, tc, to) = (rb - r0, cb - c0, ob - o0);
            let m = mag * wgt;
            for (ri, wr) in [(0, 1.0 - tr), (1, tr)] {
                for (ci, wc) in [(0, 1.0 - tc), (1, tc)] {
                    for (oi, wo) in [(0, 1.0 - to), (1, to)] {
                        // Rows and columns shifted by one so -1 lands in the margin.
                        let r = (r0 as isize + ri + 1) as usize;
                        let c = (c0 as isize + ci + 1) as usize;
                        let o = (o0 as usize + oi) % N;
                        hist[(r * (D + 2) + c) * (N + 2) + o] += m * wr * wc * wo;
                    }
                }
            }
        }
    }
    let mut d = [0f32; DESCRIPTOR_LEN];
    for r in 0..D {
        for c in 0..D {
            for o in 0..N {
                d[(r * D + c) * N + o] = hist[((r + 1) * (D + 2) + c + 1) * (N + 2) + o];
            }
        }
    }
    let norm = d.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    d.iter_mut().for_each(|v| *v = (*v / norm).min(0.2));
    let l1 = d.iter().sum::<f32>().max(1e-12);
    d.iter_mut().for_each(|v| *v = (*v / l1).sqrt());
    d
}

/// Keypoints and descriptors of an image (module docs), strongest first.
pub fn detect_and_describe(img: &Gray8, p: &DogParams) -> (Vec<DogKeypoint>, Vec<DogDescriptor>) {
    if img.width < 16 || img.height < 16 || p.intervals == 0 {
        return (Vec::new(), Vec::new());
    }
    let (octs, unit) = octaves(img, p);
    let mut found: Vec<Found> = octs.iter().enumerate().flat_map(|(i, o)| extrema(o, i, p)).collect();
    found.sort_by(|a, b| b.response.total_cmp(&a.response));
    found.truncate(p.max_features);
    let described: Vec<(DogKeypoint, DogDescriptor)> = found
        .par_iter()
        .flat_map_iter(|f| {
            let g = &octs[f.octave].gauss[f.layer];
            let to_input = unit * (1u32 << f.octave) as f32;
            orientations(g, f).into_iter().map(move |a| {
                let kp = DogKeypoint {
                    x: f.x * to_input,
                    y: f.y * to_input,
                    scale: f.sigma * to_input,
                    angle: a,
                    response: f.response,
                };
                (kp, describe(g, f, a))
            })
        })
        .collect();
    described.into_iter().unzip()
}

/// Matches of `a`'s descriptors in `b` that pass Lowe's ratio test on Euclidean distance:
/// (index in a, index in b).
pub fn match_ratio(a: &[DogDescriptor], b: &[DogDescriptor], ratio: f32) -> Vec<(usize, usize)> {
    use homnet_core::kernels::nchw::gemm::sgemm;
    if b.len() < 2 {
        return Vec::new();
    }
    let flat_b: Vec<f32> = b.iter().flatten().copied().collect();
    const ROWS: usize = 256;
    a.par_chunks(ROWS)
        .enumerate()
        .flat_map_iter(|(chunk, rows)| {
            let flat_a: Vec<f32> = rows.iter().flatten().copied().collect();
            let mut dots = vec![0f32; rows.len() * b.len()];
            // dots = A (rows x 128) * B^T (128 x |b|).
            sgemm(
                rows.len(),
                b.len(),
                DESCRIPTOR_LEN,
                &flat_a,
                DESCRIPTOR_LEN,
                1,
                &flat_b,
                1,
                DESCRIPTOR_LEN,
                &mut dots,
                b.len(),
                false,
            );
            let n = b.len();
            (0..rows.len())
                .filter_map(move |i| {
                    let row = &dots[i * n..(i + 1) * n];
                    let (mut best, mut second, mut at) = (f32::MIN, f32::MIN, 0usize);
                    for (j, &d) in row.iter().enumerate() {
                        if d > best {
                            (second, best, at) = (best, d, j);
                        } else if d > second {
                            second = d;
                        }
                    }
                    let dist = |dot: f32| (2.0 - 2.0 * dot).max(0.0).sqrt();
                    (dist(best) < ratio * dist(second)).then_some((chunk * ROWS + i, at))
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Smooth random blobs of many sizes on a grey ground.
    fn blobs(w: usize, h: usize, seed: u64) -> Gray8 {
        let mut rng = homnet_core::Rng::new(seed);
        let spots: Vec<(f32, f32, f32, f32)> = (0..120)
            .map(|_| {
                (rng.uniform() * w as f32, rng.uniform() * h as f32, 2.0 + rng.uniform() * 10.0, rng.uniform() - 0.5)
            })
            .collect();
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let v: f32 = spots
                    .iter()
                    .map(|&(bx, by, r, a)| a * (-((x - bx).powi(2) + (y - by).powi(2)) / (2.0 * r * r)).exp())
                    .sum();
                (128.0 + 160.0 * v).round().clamp(0.0, 255.0) as u8
            })
            .collect();
        Gray8::new(w, h, data).unwrap()
    }

    #[test]
    fn a_single_blob_is_found_at_its_centre_and_scale() {
        let (w, h, cx, cy, r) = (96usize, 96usize, 47.3f32, 50.6f32, 5.0f32);
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                (60.0 + 150.0 * (-((x - cx).powi(2) + (y - cy).powi(2)) / (2.0 * r * r)).exp()).round() as u8
            })
            .collect();
        let (k, d) = detect_and_describe(&Gray8::new(w, h, data).unwrap(), &DogParams::default());
        assert_eq!(k.len(), d.len());
        let best = k.iter().max_by(|a, b| a.response.total_cmp(&b.response)).expect("a keypoint");
        assert!((best.x - cx).abs() < 0.5 && (best.y - cy).abs() < 0.5, "{best:?}");
        // A Gaussian blob of radius r is a DoG extremum at blur r (up to the DoG's own bias).
        assert!((best.scale / r - 1.0).abs() < 0.25, "{best:?}");
    }

    #[test]
    fn a_flat_image_has_no_keypoints() {
        let (k, _) = detect_and_describe(&Gray8::new(100, 80, vec![77; 8000]).unwrap(), &DogParams::default());
        assert!(k.is_empty());
    }

    #[test]
    fn descriptors_are_unit_length() {
        let (_, d) = detect_and_describe(&blobs(160, 120, 1), &DogParams::default());
        assert!(d.len() > 20, "{}", d.len());
        for v in &d {
            let n: f32 = v.iter().map(|x| x * x).sum();
            assert!((n - 1.0).abs() < 1e-4, "{n}");
        }
    }

    /// B is A turned by 90 degrees (exact, no resampling): keypoints and descriptors must follow.
    #[test]
    fn matches_follow_a_rotation_by_a_right_angle() {
        let a = blobs(200, 160, 4);
        let (w, h) = (a.width, a.height);
        // b(x', y') = a(x, y) with x' = h - 1 - y, y' = x.
        let mut data = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                data[x * h + (h - 1 - y)] = a.data[y * w + x];
            }
        }
        let b = Gray8::new(h, w, data).unwrap();
        let p = DogParams::default();
        let ((ka, da), (kb, db)) = (detect_and_describe(&a, &p), detect_and_describe(&b, &p));
        let m = match_ratio(&da, &db, 0.8);
        assert!(m.len() >= 20, "{} matches", m.len());
        let good = m
            .iter()
            .filter(|&&(i, j)| {
                let (p, q) = (ka[i], kb[j]);
                ((h as f32 - 1.0 - p.y) - q.x).abs() < 1.5 && (p.x - q.y).abs() < 1.5
            })
            .count();
        assert!(good * 10 >= m.len() * 9, "{good} of {} matches follow the rotation", m.len());
    }

    /// B is A at half the size (2x2 means): the scale of the matched keypoints halves.
    #[test]
    fn matches_follow_a_zoom() {
        let a = blobs(320, 240, 9);
        let (w, h) = (a.width / 2, a.height / 2);
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let s: u32 = [(0, 0), (1, 0), (0, 1), (1, 1)]
                    .iter()
                    .map(|&(dx, dy)| a.data[(2 * y + dy) * a.width + 2 * x + dx] as u32)
                    .sum();
                ((s + 2) / 4) as u8
            })
            .collect();
        let b = Gray8::new(w, h, data).unwrap();
        let p = DogParams::default();
        let ((ka, da), (kb, db)) = (detect_and_describe(&a, &p), detect_and_describe(&b, &p));
        let m = match_ratio(&da, &db, 0.8);
        // Pixel centres: b's (x, y) covers a's 2x + 0.5, 2y + 0.5.
        let good = m
            .iter()
            .filter(|&&(i, j)| {
                let (p, q) = (ka[i], kb[j]);
                (p.x - (2.0 * q.x + 0.5)).abs() < 2.0 && (p.y - (2.0 * q.y + 0.5)).abs() < 2.0
            })
            .count();
        assert!(good >= 15 && good * 10 >= m.len() * 8, "{good} of {} matches follow the zoom", m.len());
    }

    #[test]
    fn the_ratio_test_needs_two_candidates_and_keeps_distinct_nearest() {
        let unit = |i: usize| {
            let mut d = [0f32; DESCRIPTOR_LEN];
            d[i] = 1.0;
            d
        };
        assert!(match_ratio(&[unit(0)], &[unit(0)], 0.8).is_empty());
        let m = match_ratio(&[unit(0), unit(1)], &[unit(1), unit(2), unit(0)], 0.8);
        assert_eq!(m, vec![(0, 2), (1, 0)]);
    }
}
