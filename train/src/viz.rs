//! Pictures for people: two images side by side with quadrilaterals drawn on them (the paper's
//! qualitative figure), and the classification head's corner distributions as heat maps.
//! Plain RGB buffers written as PNG by the `image` crate; lines are drawn 2 px wide.

use crate::data::GrayImage;
use crate::error::{Error, Result};
use std::path::Path;

/// Colour of estimates.
pub const GREEN: [u8; 3] = [40, 220, 60];
/// Colour of ground truth.
pub const BLUE: [u8; 3] = [40, 110, 255];
/// Red, for marks that must stand out.
pub const RED: [u8; 3] = [235, 50, 40];

/// An RGB picture under construction.
pub struct Canvas {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major RGB bytes.
    pub rgb: Vec<u8>,
}

impl Canvas {
    /// Grayscale images next to each other, `gap` white pixels apart, top-aligned.
    pub fn side_by_side(images: &[&GrayImage], gap: usize) -> Canvas {
        let width = images.iter().map(|i| i.width).sum::<usize>() + gap * images.len().saturating_sub(1);
        let height = images.iter().map(|i| i.height).max().unwrap_or(0);
        let mut c = Canvas { width, height, rgb: vec![255; width * height * 3] };
        let mut x0 = 0;
        for img in images {
            for y in 0..img.height {
                for x in 0..img.width {
                    let v = crate::image_io::to_u8(img.data[y * img.width + x]);
                    c.put(x0 + x, y, [v, v, v]);
                }
            }
            x0 += img.width + gap;
        }
        c
    }

    fn put(&mut self, x: usize, y: usize, color: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = (y * self.width + x) * 3;
            self.rgb[i..i + 3].copy_from_slice(&color);
        }
    }

    /// A 2 px line from p to q (points outside the canvas are clipped pixel by pixel).
    pub fn line(&mut self, p: [f64; 2], q: [f64; 2], color: [u8; 3]) {
        if !(p.iter().chain(&q).all(|v| v.is_finite() && v.abs() < 1e6)) {
            return;
        }
        let steps = ((q[0] - p[0]).abs().max((q[1] - p[1]).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (x, y) = (p[0] + (q[0] - p[0]) * t, p[1] + (q[1] - p[1]) * t);
            for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                let (px, py) = ((x + dx - 0.5).round(), (y + dy - 0.5).round());
                if px >= 0.0 && py >= 0.0 {
                    self.put(px as usize, py as usize, color);
                }
            }
        }
    }

    /// A closed quadrilateral, shifted right by `x_offset`.
    pub fn quad(&mut self, corners: &[[f64; 2]; 4], x_offset: f64, color: [u8; 3]) {
        for i in 0..4 {
            let (p, q) = (corners[i], corners[(i + 1) % 4]);
            self.line([p[0] + x_offset, p[1]], [q[0] + x_offset, q[1]], color);
        }
    }

    /// A `k` x `k` probability map drawn as a heat map (black -> red -> yellow) of `cell` px
    /// cells at (x0, y0), with a white frame.
    pub fn heat_map(&mut self, probs: &[f32], k: usize, x0: usize, y0: usize, cell: usize) {
        let max = probs.iter().fold(0.0f32, |a, &b| a.max(b)).max(1e-12);
        for j in 0..k {
            for i in 0..k {
                let t = (probs[j * k + i] / max).clamp(0.0, 1.0);
                let color = [(255.0 * (2.0 * t).min(1.0)) as u8, (255.0 * (2.0 * t - 1.0).max(0.0)) as u8, 0];
                for y in 0..cell {
                    for x in 0..cell {
                        self.put(x0 + i * cell + x, y0 + j * cell + y, color);
                    }
                }
            }
        }
        let side = (k * cell) as f64;
        let (x, y) = (x0 as f64, y0 as f64);
        self.quad(&[[x, y], [x + side, y], [x + side, y + side], [x, y + side]], 0.0, [255, 255, 255]);
    }

    /// Appends `rows` white rows at the bottom (room for heat maps).
    pub fn extend_down(&mut self, rows: usize) {
        self.rgb.resize(self.rgb.len() + rows * self.width * 3, 255);
        self.height += rows;
    }

    /// Writes the canvas as a PNG (atomically).
    pub fn save_png(&self, path: &Path) -> Result<()> {
        let img = image::RgbImage::from_raw(self.width as u32, self.height as u32, self.rgb.clone())
            .ok_or_else(|| Error::Config(format!("{}: canvas size mismatch", path.display())))?;
        let mut bytes = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
            .map_err(|e| Error::Config(format!("{}: cannot encode PNG: {e}", path.display())))?;
        crate::atomic::write_atomically(path, |w, p| {
            use std::io::Write;
            w.write_all(&bytes).map_err(|e| Error::io(p, e))
        })
    }
}

/// Corner k's joint (dv rows, du columns) distribution from the head's per-coordinate softmax.
pub fn corner_distribution(probabilities: &[f32], bins: usize, corner: usize) -> Vec<f32> {
    let (u, v) = (&probabilities[2 * corner * bins..][..bins], &probabilities[(2 * corner + 1) * bins..][..bins]);
    let mut out = Vec::with_capacity(bins * bins);
    for pv in v {
        out.extend(u.iter().map(|pu| pu * pv));
    }
    out
}
