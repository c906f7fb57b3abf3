//! Tone-only real pairs: a photograph against copies of itself changed only in tone (no motion,
//! so the ground truth is the identity), in the Oxford layout `eval-pairs` reads: one scene
//! folder per photograph with `img1.png` (the photograph, grey, resized to 640x480) and
//! `img2.png` ... with `H1to2p` ... each the identity. The first thing a stabilisation or
//! mosaicing user tries, and the check that an estimator is not fooled by light alone.
//!
//! The changes, in order (img2 .. img9): brightness x0.6; x1.4 + 10 levels; gamma 0.5; gamma 2;
//! Gaussian noise of sigma 12 levels (seeded); JPEG at quality 15 (the `image` crate's
//! encoder); brightness x0.5; x1.5. Values are clamped to 0..255.

use crate::error::{Error, Result};
use crate::image_io::{load_image, scan_dir, GrayImage};
use homnet_core::Rng;
use std::path::{Path, PathBuf};

/// The tone changes (name, function of the 0..255 level and a noise draw).
pub const CHANGES: [&str; 8] = [
    "brightness x0.6",
    "brightness x1.4 + 10",
    "gamma 0.5",
    "gamma 2",
    "noise sigma 12",
    "JPEG q15",
    "brightness x0.5",
    "brightness x1.5",
];

fn changed(base: &[u8], k: usize, rng: &mut Rng, w: usize, h: usize) -> Result<Vec<u8>> {
    let map = |f: &dyn Fn(f32) -> f32| base.iter().map(|&v| f(v as f32).round().clamp(0.0, 255.0) as u8).collect();
    Ok(match k {
        0 => map(&|v| v * 0.6),
        1 => map(&|v| v * 1.4 + 10.0),
        2 => map(&|v| 255.0 * (v / 255.0).powf(0.5)),
        3 => map(&|v| 255.0 * (v / 255.0).powf(2.0)),
        4 => base.iter().map(|&v| (v as f32 + 12.0 * rng.normal()).round().clamp(0.0, 255.0) as u8).collect(),
        5 => jpeg_round_trip(base, w, h, 15)?,
        6 => map(&|v| v * 0.5),
        _ => map(&|v| v * 1.5),
    })
}

/// Grey levels encoded as a JPEG at `quality` (the `image` crate's encoder) and decoded again.
pub fn jpeg_round_trip(base: &[u8], w: usize, h: usize, quality: u8) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality)
        .encode(base, w as u32, h as u32, image::ExtendedColorType::L8)
        .map_err(|e| Error::Config(format!("JPEG encoding failed: {e}")))?;
    Ok(image::load_from_memory(&bytes)
        .map_err(|e| Error::Config(format!("JPEG decoding failed: {e}")))?
        .to_luma8()
        .into_raw())
}

/// Writes grey levels as a PNG.
pub fn save_png(path: &Path, w: usize, h: usize, data: Vec<u8>) -> Result<()> {
    let img = image::GrayImage::from_raw(w as u32, h as u32, data).expect("w x h bytes");
    img.save(path).map_err(|e| Error::Config(format!("{}: cannot write PNG: {e}", path.display())))
}

/// For each photograph under `images` (a file or a directory), in order: the photograph grey and
/// resized to 640x480, its scene folder `out/PREFIX-NAME` made with `img1.png` written in it,
/// then `each(index, folder, photograph)` to write the rest; returns the folders. One photograph
/// is in memory at a time.
pub fn write_scenes(
    images: &Path,
    out: &Path,
    prefix: &str,
    mut each: impl FnMut(usize, &Path, &GrayImage) -> Result<()>,
) -> Result<Vec<PathBuf>> {
    let files = if images.is_dir() { scan_dir(images)? } else { vec![images.to_path_buf()] };
    if files.is_empty() {
        return Err(Error::Config(format!("{}: no images found", images.display())));
    }
    let (w, h) = (640, 480);
    let mut scenes = Vec::new();
    for (i, f) in files.iter().enumerate() {
        let img = load_image(f)?.resized(w, h)?;
        let stem = f.file_stem().and_then(|s| s.to_str()).unwrap_or("image");
        let dir = out.join(format!("{prefix}-{stem}"));
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        save_png(&dir.join("img1.png"), w, h, img.to_u8())?;
        each(i, &dir, &img)?;
        scenes.push(dir);
    }
    Ok(scenes)
}

/// Writes one scene per photograph under `images` (a file or a directory) into `out`; returns
/// the scene folders written.
pub fn write_tone_pairs(images: &Path, out: &Path, seed: u64) -> Result<Vec<PathBuf>> {
    write_scenes(images, out, "tone", |i, dir, img| {
        let (w, h) = (img.width, img.height);
        let base = img.to_u8();
        let mut rng = Rng::new(seed).split(i as u64);
        for k in 0..CHANGES.len() {
            save_png(&dir.join(format!("img{}.png", k + 2)), w, h, changed(&base, k, &mut rng, w, h)?)?;
            let hp = dir.join(format!("H1to{}p", k + 2));
            std::fs::write(&hp, "1 0 0\n0 1 0\n0 0 1\n").map_err(|e| Error::io(&hp, e))?;
        }
        Ok(())
    })
}
