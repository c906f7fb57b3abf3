//! Moved pairs: a photograph against copies of itself moved by a known homography and changed
//! the way a second photograph of a scene changes, in the Oxford layout `eval-pairs` reads, with
//! exact ground truth (no hand-clicked correspondences: a 1 px score means 1 px).
//!
//! One scene folder per photograph, `moved-NAME/`: `img1.png` (the photograph, grey, resized to
//! 640x480) and, with `H1toKp` (A's pixels to B's) beside each:
//!
//! | img | change |
//! |---|---|
//! | 2 | viewpoint: one side of the image pulled in by 10-18% of its height (a turn about the vertical axis), corners jittered by up to 2%, gain 0.8-1.2 |
//! | 3 | zoom 1.5-2 about the centre and a rotation of 25-45 degrees either way |
//! | 4 | a small motion, defocus (Gaussian, sigma 2.5-3.5 px) |
//! | 5 | a small motion, motion blur (a line of 9-13 px at any angle) |
//! | 6 | a small motion, light: gain 0.4-0.6, gamma 1.3-1.8, shading falling to 0.6-0.9 across the image |
//! | 7 | a small motion, JPEG at quality 8-15 (the `image` crate's encoder) |
//!
//! A small motion: rotation within 5 degrees, zoom 0.9-1.1, a shift of up to 5% of the side,
//! corners jittered by up to 2%. Every copy also gets sensor noise of sigma 2 levels. Where A has
//! no content, B is black (as a photograph's frame ends). A pure function of (photograph, seed).

use crate::error::{Error, Result};
use crate::image_io::GrayImage;
use homnet_core::geometry::{homography_from_4, Homography};
use homnet_core::Rng;
use std::path::{Path, PathBuf};

/// The changes, img2 onwards (the module docs give each).
pub const CHANGES: [&str; 6] = ["viewpoint", "zoom + rotation", "defocus", "motion blur", "light", "JPEG"];

/// A random similarity about the image centre with corner jitter: the draw's ranges.
#[derive(Debug, Clone, Copy)]
pub struct Motion {
    /// Largest rotation either way, degrees.
    pub rotation: f32,
    /// Zoom range (drawn log-uniformly).
    pub zoom: (f32, f32),
    /// Largest shift, as a fraction of each side.
    pub shift: f32,
    /// Largest corner jitter, as a fraction of each side.
    pub jitter: f32,
}

impl Motion {
    /// A small motion (module docs).
    pub const SMALL: Motion = Motion { rotation: 5.0, zoom: (0.9, 1.1), shift: 0.05, jitter: 0.02 };

    /// The homography (A's pixels to B's) of one draw for a `w` x `h` image.
    pub fn draw(&self, rng: &mut Rng, w: usize, h: usize) -> Result<Homography> {
        let (w, h) = (w as f64, h as f64);
        let (cx, cy) = (w / 2.0, h / 2.0);
        let angle = (rng.range(-self.rotation, self.rotation) as f64).to_radians();
        let zoom = (rng.range(self.zoom.0.ln(), self.zoom.1.ln()) as f64).exp();
        let (tx, ty) = (rng.range(-self.shift, self.shift) as f64 * w, rng.range(-self.shift, self.shift) as f64 * h);
        let src = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]];
        let mut dst = [[0.0; 2]; 4];
        for (k, p) in src.iter().enumerate() {
            let (dx, dy) = (p[0] - cx, p[1] - cy);
            let (c, s) = (angle.cos() * zoom, angle.sin() * zoom);
            let jitter =
                [rng.range(-self.jitter, self.jitter) as f64 * w, rng.range(-self.jitter, self.jitter) as f64 * h];
            dst[k] = [cx + c * dx - s * dy + tx + jitter[0], cy + s * dx + c * dy + ty + jitter[1]];
        }
        Ok(homography_from_4(&src, &dst)?)
    }
}

/// A warped by `a_to_b` into a frame of A's size (black where A has no content).
pub fn warped(a: &GrayImage, a_to_b: &Homography) -> Result<GrayImage> {
    let mut out = vec![0.0f32; a.width * a.height];
    homnet_core::geometry::warp::warp_inverse_f32(
        &a.data,
        a.width,
        a.height,
        &a_to_b.inverse()?,
        &mut out,
        a.width,
        a.height,
    )?;
    GrayImage::new(a.width, a.height, out)
}

/// A photograph moved by a random homography and changed in tone, with the truth: B(x) =
/// g A(H^-1 x)^gamma (0 where A has no content), H A's pixels to B's. The motion: rotation
/// within +-20 degrees, zoom 0.8-1.25 about the centre, a shift of up to 8% of the side, and
/// a perspective tilt moving the corners by up to 3%; the tone: gain 0.5-1.5, gamma 0.6-1.6,
/// noise of sigma 0-4 levels. A pure function of (image, seed).
pub fn moved_copy(a: &GrayImage, seed: u64) -> Result<(GrayImage, Homography)> {
    let mut rng = Rng::new(seed);
    let motion = Motion { rotation: 20.0, zoom: (0.8, 1.25), shift: 0.08, jitter: 0.03 };
    let a_to_b = motion.draw(&mut rng, a.width, a.height)?;
    let mut moved = warped(a, &a_to_b)?;
    let gain = rng.range(0.5, 1.5);
    let gamma = rng.range(0.6f32.ln(), 1.6f32.ln()).exp();
    let sigma = rng.range(0.0, 4.0) / 255.0;
    for v in moved.data.iter_mut() {
        *v = (gain * v.max(0.0).powf(gamma) + sigma * rng.normal()).clamp(0.0, 1.0);
    }
    Ok((moved, a_to_b))
}

/// The viewpoint change (module docs): one side pulled in, corners jittered.
fn viewpoint(rng: &mut Rng, w: usize, h: usize) -> Result<Homography> {
    let (wf, hf) = (w as f64, h as f64);
    let pull = rng.range(0.10, 0.18) as f64 * hf / 2.0;
    let right = rng.uniform() < 0.5;
    let src = [[0.0, 0.0], [wf, 0.0], [wf, hf], [0.0, hf]];
    let mut dst = src;
    let side = if right { [1, 2] } else { [0, 3] };
    dst[side[0]][1] += if side[0] < 2 { pull } else { -pull };
    dst[side[1]][1] += if side[1] < 2 { pull } else { -pull };
    for d in dst.iter_mut() {
        d[0] += rng.range(-0.02, 0.02) as f64 * wf;
        d[1] += rng.range(-0.02, 0.02) as f64 * hf;
    }
    Ok(homography_from_4(&src, &dst)?)
}

/// Zoom and rotation about the centre (module docs).
fn zoom_rotation(rng: &mut Rng, w: usize, h: usize) -> Result<Homography> {
    let zoom = rng.range(1.5, 2.0);
    let turn = rng.range(25.0, 45.0) * if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
    Motion { rotation: 0.0, zoom: (zoom, zoom), shift: 0.0, jitter: 0.0 }
        .draw(rng, w, h)
        .and_then(|h0| rotated(&h0, turn as f64, w, h))
}

/// `h` followed by a rotation of `degrees` about the image centre.
fn rotated(h: &Homography, degrees: f64, w: usize, hh: usize) -> Result<Homography> {
    let (cx, cy) = (w as f64 / 2.0, hh as f64 / 2.0);
    let (s, c) = degrees.to_radians().sin_cos();
    let r = Homography([c, -s, cx - c * cx + s * cy, s, c, cy - s * cx - c * cy, 0.0, 0.0, 1.0]);
    Ok(r.then_after(h))
}

/// Motion blur: the mean of `len` samples along a line at `angle` through each pixel
/// (bilinear, the border clamped).
fn motion_blurred(img: &GrayImage, len: usize, angle: f32) -> GrayImage {
    let (w, h) = (img.width, img.height);
    let (dx, dy) = (angle.cos(), angle.sin());
    let sample = |x: f32, y: f32| {
        let (x, y) = (x.clamp(0.0, (w - 1) as f32), y.clamp(0.0, (h - 1) as f32));
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
        let (tx, ty) = (x - x0 as f32, y - y0 as f32);
        let p = |x: usize, y: usize| img.data[y * w + x];
        (p(x0, y0) * (1.0 - tx) + p(x1, y0) * tx) * (1.0 - ty) + (p(x0, y1) * (1.0 - tx) + p(x1, y1) * tx) * ty
    };
    let data = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            let half = (len as f32 - 1.0) / 2.0;
            (0..len).map(|k| sample(x + (k as f32 - half) * dx, y + (k as f32 - half) * dy)).sum::<f32>() / len as f32
        })
        .collect();
    GrayImage { width: w, height: h, data }
}

/// The copy for change `k` (0-based, [`CHANGES`]) and its truth.
fn changed(a: &GrayImage, k: usize, rng: &mut Rng) -> Result<(Vec<u8>, Homography)> {
    let (w, h) = (a.width, a.height);
    let h_ab = match k {
        0 => viewpoint(rng, w, h)?,
        1 => zoom_rotation(rng, w, h)?,
        _ => Motion::SMALL.draw(rng, w, h)?,
    };
    let mut b = warped(a, &h_ab)?;
    match k {
        0 => {
            let gain = rng.range(0.8, 1.2);
            b.data.iter_mut().for_each(|v| *v *= gain);
        }
        2 => b = b.blurred(rng.range(2.5, 3.5)),
        3 => {
            let len = 9 + 2 * (rng.uniform() * 3.0).floor().min(2.0) as usize;
            b = motion_blurred(&b, len, rng.range(0.0, std::f32::consts::PI));
        }
        4 => {
            let (gain, gamma) = (rng.range(0.4, 0.6), rng.range(1.3, 1.8));
            let floor = rng.range(0.6, 0.9);
            let dir = rng.range(0.0, std::f32::consts::TAU);
            let (c, s) = (dir.cos(), dir.sin());
            let reach = (w as f32 * c.abs() + h as f32 * s.abs()) / 2.0;
            for (i, v) in b.data.iter_mut().enumerate() {
                let (x, y) = ((i % w) as f32 - w as f32 / 2.0, (i / w) as f32 - h as f32 / 2.0);
                let t = ((x * c + y * s) / reach * 0.5 + 0.5).clamp(0.0, 1.0);
                *v = gain * v.max(0.0).powf(gamma) * (1.0 - (1.0 - floor) * t);
            }
        }
        _ => {}
    }
    for v in b.data.iter_mut() {
        *v = (*v + 2.0 / 255.0 * rng.normal()).clamp(0.0, 1.0);
    }
    let mut bytes = b.to_u8();
    if k == 5 {
        bytes = super::tone_pairs::jpeg_round_trip(&bytes, w, h, 8 + (rng.uniform() * 8.0).floor().min(7.0) as u8)?;
    }
    Ok((bytes, h_ab))
}

/// Writes one scene per photograph under `images` (a file or a directory) into `out`; returns
/// the scene folders written.
pub fn write_moved_pairs(images: &Path, out: &Path, seed: u64) -> Result<Vec<PathBuf>> {
    super::tone_pairs::write_scenes(images, out, "moved", |i, dir, img| {
        let mut rng = Rng::new(seed).split(i as u64);
        for k in 0..CHANGES.len() {
            let (bytes, truth) = changed(img, k, &mut rng)?;
            super::tone_pairs::save_png(&dir.join(format!("img{}.png", k + 2)), img.width, img.height, bytes)?;
            let hp = dir.join(format!("H1to{}p", k + 2));
            let t = truth.normalized_h33()?.0;
            let text = format!(
                "{:.10e} {:.10e} {:.10e}\n{:.10e} {:.10e} {:.10e}\n{:.10e} {:.10e} {:.10e}\n",
                t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7], t[8]
            );
            std::fs::write(&hp, text).map_err(|e| Error::io(&hp, e))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn photo() -> GrayImage {
        let (w, h) = (640, 480);
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                0.5 + 0.25 * (x / 17.0).sin() * (y / 23.0).cos() + 0.2 * ((x + y) / 41.0).sin()
            })
            .collect();
        GrayImage::new(w, h, data).unwrap()
    }

    #[test]
    fn every_copy_is_the_photograph_seen_through_its_truth() {
        let a = photo();
        let mut rng = Rng::new(3);
        for (k, change) in CHANGES.iter().enumerate() {
            let (bytes, h) = changed(&a, k, &mut rng).unwrap();
            assert_eq!(bytes.len(), a.width * a.height);
            // Where B has content, the pixel at H(x) is A's at x up to the change: compare the
            // warp of A itself (no change) with B by correlation over a central window.
            let ideal = warped(&a, &h).unwrap();
            let (mut sxy, mut sxx, mut syy, mut sx, mut sy, mut n) = (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0);
            for y in 160..320 {
                for x in 220..420 {
                    let (p, q) = (ideal.data[y * a.width + x] as f64, bytes[y * a.width + x] as f64 / 255.0);
                    (sxy, sxx, syy, sx, sy, n) = (sxy + p * q, sxx + p * p, syy + q * q, sx + p, sy + q, n + 1.0);
                }
            }
            let cov = sxy / n - sx / n * sy / n;
            let corr = cov / ((sxx / n - (sx / n).powi(2)).sqrt() * (syy / n - (sy / n).powi(2)).sqrt());
            assert!(corr > 0.6, "{change}: correlation {corr}");
            // And it is not the identity: every copy moved.
            let c = h.apply([320.0, 240.0]).unwrap();
            let corner = h.apply([0.0, 0.0]).unwrap();
            assert!((c[0] - 320.0).abs() + (c[1] - 240.0).abs() + (corner[0].abs() + corner[1].abs()) > 1.0);
        }
    }

    #[test]
    fn the_zoom_rotation_copy_turns_and_magnifies() {
        let mut rng = Rng::new(11);
        let h = zoom_rotation(&mut rng, 640, 480).unwrap();
        let [x0, y0] = h.apply([320.0, 240.0]).unwrap();
        assert!((x0 - 320.0).abs() < 1e-6 && (y0 - 240.0).abs() < 1e-6, "the centre stays");
        let [x1, y1] = h.apply([420.0, 240.0]).unwrap();
        let (len, angle) = (((x1 - 320.0).powi(2) + (y1 - 240.0).powi(2)).sqrt(), (y1 - 240.0).atan2(x1 - 320.0));
        assert!((150.0..=200.0).contains(&len), "{len}");
        assert!((25.0..=45.0).contains(&angle.to_degrees().abs()), "{}", angle.to_degrees());
    }

    #[test]
    fn a_motion_blur_of_a_vertical_edge_along_x_ramps_over_its_length() {
        let (w, h) = (40, 10);
        let data = (0..w * h).map(|i| if i % w < 20 { 0.0 } else { 1.0 }).collect();
        let b = motion_blurred(&GrayImage::new(w, h, data).unwrap(), 9, 0.0);
        let row: Vec<f32> = b.data[5 * w..6 * w].to_vec();
        assert_eq!(row[10], 0.0);
        assert_eq!(row[30], 1.0);
        assert!((row[20] - 5.0 / 9.0).abs() < 1e-6, "{}", row[20]);
    }
}
