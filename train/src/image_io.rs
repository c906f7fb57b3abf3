//! Image files to grayscale f32 images.
//!
//! - Decoding: the `image` crate (JPEG, PNG, PPM/PGM/PNM), with the dimensions read from the
//!   header and checked against `limits` before any pixel is decoded.
//! - Grayscale: ITU-R BT.601 luma, Y = 0.299 R + 0.587 G + 0.114 B (OpenCV's `COLOR_RGB2GRAY`),
//!   on the 8-bit sRGB values, scaled to [0, 1]. Gray files are used as they are.
//! - Resize: to exactly width x height (aspect not kept, as the paper did with MS-COCO) with the
//!   `image` crate's separable triangle filter, whose support widens with the downscale factor:
//!   an area-weighted anti-aliasing filter (computed by `crate::resize`, the crate's bits).

use crate::error::{Error, Result};
use crate::limits;
use image::{DynamicImage, ImageReader};
use std::path::{Path, PathBuf};

/// A grayscale image, row-major, values in [0, 1].
#[derive(Clone, PartialEq)]
pub struct GrayImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major grey values in [0, 1].
    pub data: Vec<f32>,
}

/// Debug shows the size, not the pixels.
impl std::fmt::Debug for GrayImage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "GrayImage({}x{})", self.width, self.height)
    }
}

impl GrayImage {
    /// An image of `width` x `height` values; an error if the lengths disagree or a side is 0.
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Result<GrayImage> {
        if width == 0 || height == 0 || width.checked_mul(height) != Some(data.len()) {
            return Err(Error::Config(format!(
                "a {width}x{height} image needs {} pixels, got {}",
                width.saturating_mul(height),
                data.len()
            )));
        }
        Ok(GrayImage { width, height, data })
    }

    /// Resized to exactly `width` x `height` with the anti-aliasing triangle filter.
    pub fn resized(&self, width: usize, height: usize) -> Result<GrayImage> {
        if width == 0
            || height == 0
            || width > limits::MAX_IMAGE_SIDE as usize
            || height > limits::MAX_IMAGE_SIDE as usize
        {
            return Err(Error::Config(format!("cannot resize to {width}x{height}")));
        }
        if width == self.width && height == self.height {
            return Ok(self.clone());
        }
        let data = crate::resize::triangle(&self.data, self.width, self.height, width, height);
        GrayImage::new(width, height, data)
    }

    /// Blurred by a Gaussian of `sigma` pixels (separable, cut at 3 sigma, borders reflected
    /// without repeating the edge pixel).
    pub fn blurred(&self, sigma: f32) -> GrayImage {
        use rayon::prelude::*;
        let r = (3.0 * sigma).ceil().max(1.0) as isize;
        let mut k: Vec<f32> = (-r..=r).map(|i| (-((i * i) as f32) / (2.0 * sigma * sigma)).exp()).collect();
        let total: f32 = k.iter().sum();
        k.iter_mut().for_each(|v| *v /= total);
        let reflect = |i: isize, n: usize| -> usize {
            let n = n as isize;
            if n == 1 {
                return 0;
            }
            let mut i = i;
            while i < 0 || i >= n {
                i = if i < 0 { -i } else { 2 * n - 2 - i };
            }
            i as usize
        };
        let (w, h) = (self.width, self.height);
        let mut rows = vec![0f32; w * h];
        rows.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
            let src = &self.data[y * w..(y + 1) * w];
            for (x, o) in out.iter_mut().enumerate() {
                let x = x as isize;
                *o = if x >= r && x + r < w as isize {
                    k.iter().zip(&src[(x - r) as usize..]).map(|(a, b)| a * b).sum()
                } else {
                    k.iter().enumerate().map(|(j, kv)| kv * src[reflect(x - r + j as isize, w)]).sum()
                };
            }
        });
        let mut data = vec![0f32; w * h];
        data.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
            for (j, &kv) in k.iter().enumerate() {
                let sy = reflect(y as isize - r + j as isize, h);
                for (o, &v) in out.iter_mut().zip(&rows[sy * w..(sy + 1) * w]) {
                    *o += kv * v;
                }
            }
        });
        GrayImage { width: w, height: h, data }
    }

    /// The pixels as u8, rounded.
    pub fn to_u8(&self) -> Vec<u8> {
        self.data.iter().map(|&v| to_u8(v)).collect()
    }
}

/// [0, 1] -> 0..=255, rounded to nearest.
pub fn to_u8(v: f32) -> u8 {
    (v * 255.0).round().clamp(0.0, 255.0) as u8
}

fn luma_bt601(img: DynamicImage) -> (usize, usize, Vec<f32>) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data = match img {
        DynamicImage::ImageLuma8(g) => g.into_raw().into_iter().map(|v| v as f32 / 255.0).collect(),
        DynamicImage::ImageLuma16(g) => g.into_raw().into_iter().map(|v| v as f32 / 65535.0).collect(),
        other => {
            let rgb = other.to_rgb8();
            rgb.pixels().map(|p| (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32) / 255.0).collect()
        }
    };
    (w, h, data)
}

/// Decodes one image file to grayscale, checking its size and header dimensions against the
/// limits first. A JPEG without its end-of-image marker is refused as truncated (the decoder
/// would silently fill the missing part with gray). Errors name the file.
pub fn load_image(path: &Path) -> Result<GrayImage> {
    let decode_err = |detail: String| Error::Decode { path: path.into(), detail };
    let len = std::fs::metadata(path).map_err(|e| Error::io(path, e))?.len();
    if len > limits::MAX_IMAGE_FILE_BYTES {
        return Err(decode_err(format!("file is {len} bytes, above the limit of {}", limits::MAX_IMAGE_FILE_BYTES)));
    }
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode_image(&bytes, path)
}

/// Decodes an image held in memory (`path` only names it in errors); the checks of
/// `load_image` apart from the file size.
pub fn decode_image(bytes: &[u8], path: &Path) -> Result<GrayImage> {
    let decode_err = |detail: String| Error::Decode { path: path.into(), detail };
    if bytes.is_empty() {
        return Err(decode_err("file is empty".into()));
    }
    if bytes.starts_with(&[0xFF, 0xD8]) {
        let tail = &bytes[bytes.len().saturating_sub(64)..];
        if !tail.windows(2).any(|w| w == [0xFF, 0xD9]) {
            return Err(decode_err("truncated JPEG: no end-of-image marker".into()));
        }
    }
    let open = || ImageReader::new(std::io::Cursor::new(bytes)).with_guessed_format().map_err(|e| Error::io(path, e));
    let (w, h) = open()?.into_dimensions().map_err(|e| decode_err(e.to_string()))?;
    if w > limits::MAX_IMAGE_SIDE || h > limits::MAX_IMAGE_SIDE || (w as u64) * (h as u64) > limits::MAX_IMAGE_PIXELS {
        return Err(Error::ImageTooLarge {
            path: path.into(),
            width: w as u64,
            height: h as u64,
            limit: format!("{} px per side, {} pixels", limits::MAX_IMAGE_SIDE, limits::MAX_IMAGE_PIXELS),
        });
    }
    let mut reader = open()?;
    let mut lim = image::Limits::default();
    lim.max_image_width = Some(limits::MAX_IMAGE_SIDE);
    lim.max_image_height = Some(limits::MAX_IMAGE_SIDE);
    lim.max_alloc = Some(limits::MAX_DECODE_BYTES);
    reader.limits(lim);
    let img = reader.decode().map_err(|e| decode_err(e.to_string()))?;
    let (w, h, data) = luma_bt601(img);
    GrayImage::new(w, h, data)
}

fn is_image(path: &Path) -> bool {
    let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase());
    matches!(ext.as_deref(), Some("jpg" | "jpeg" | "png" | "ppm" | "pgm" | "pnm"))
}

/// All image files under `dir` (recursively), sorted by path so every run sees the same order.
pub fn scan_dir(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = std::fs::read_dir(&d).map_err(|e| Error::io(&d, e))?;
        for entry in entries {
            let entry = entry.map_err(|e| Error::io(&d, e))?;
            let path = entry.path();
            let ft = entry.file_type().map_err(|e| Error::io(&path, e))?;
            if ft.is_dir() {
                stack.push(path);
            } else if is_image(&path) {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// What `load_dir` loaded and skipped.
#[derive(Debug, Default)]
pub struct LoadReport {
    /// The files loaded, in order.
    pub loaded: Vec<PathBuf>,
    /// Files that could not be read or decoded, with the reason.
    pub skipped: Vec<(PathBuf, String)>,
}

/// Loads every image under the directories (or the named files), resized to width x height.
/// A corrupt or unreadable file *inside a directory* is skipped and reported; a file named
/// explicitly that fails is an error naming it; no image at all is an error.
pub fn load_dir(paths: &[PathBuf], width: usize, height: usize) -> Result<(Vec<GrayImage>, LoadReport)> {
    use rayon::prelude::*;
    let mut files: Vec<(PathBuf, bool)> = Vec::new();
    for p in paths {
        if p.is_dir() {
            files.extend(scan_dir(p)?.into_iter().map(|f| (f, false)));
        } else {
            files.push((p.clone(), true));
        }
    }
    let results: Vec<(PathBuf, bool, Result<GrayImage>)> = files
        .into_par_iter()
        .map(|(f, explicit)| {
            let r = load_image(&f).and_then(|g| g.resized(width, height));
            (f, explicit, r)
        })
        .collect();
    let mut images = Vec::new();
    let mut report = LoadReport::default();
    for (f, explicit, r) in results {
        match r {
            Ok(g) => {
                images.push(g);
                report.loaded.push(f);
            }
            Err(e) if !explicit => report.skipped.push((f, e.to_string())),
            Err(e) => return Err(e),
        }
    }
    if images.is_empty() {
        let shown: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
        let detail = if report.skipped.is_empty() {
            String::new()
        } else {
            format!(" ({} files could not be decoded)", report.skipped.len())
        };
        return Err(Error::NoImages { path: PathBuf::from(shown.join(", ")), detail });
    }
    Ok((images, report))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blurring_keeps_a_flat_image_and_spreads_a_point_as_a_gaussian() {
        let flat = GrayImage::new(9, 7, vec![0.25; 63]).unwrap().blurred(1.5);
        assert!(flat.data.iter().all(|v| (v - 0.25).abs() < 1e-6));
        let (w, h, sigma) = (41usize, 31usize, 2.0f32);
        let mut data = vec![0.0; w * h];
        data[15 * w + 20] = 1.0;
        let b = GrayImage::new(w, h, data).unwrap().blurred(sigma);
        assert!((b.data.iter().sum::<f32>() - 1.0).abs() < 1e-4, "mass kept away from the borders");
        let g = |d: f32| (-(d * d) / (2.0 * sigma * sigma)).exp();
        // Separable: the value at (dx, dy) over the peak is g(dx) g(dy).
        for (dx, dy) in [(1usize, 0usize), (2, 1), (3, 3)] {
            let ratio = b.data[(15 + dy) * w + 20 + dx] / b.data[15 * w + 20];
            assert!((ratio - g(dx as f32) * g(dy as f32)).abs() < 1e-4, "({dx}, {dy}): {ratio}");
        }
        // Reflection at a border (without repeating the edge): what the edge row sees one pixel
        // outside is the row one pixel inside.
        let mut ramp = vec![0.0; w * h];
        for y in 0..h {
            for x in 0..w {
                ramp[y * w + x] = x as f32 / w as f32;
            }
        }
        let r = GrayImage::new(w, h, ramp).unwrap().blurred(0.6);
        let (x0, x1) = (r.data[15 * w], r.data[15 * w + 1]);
        assert!(x0 > 0.0 && x0 < x1, "{x0} {x1}");
    }
}
