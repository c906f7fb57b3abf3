//! The triangle-filter resize every image takes on its way to the network: the `image` crate's
//! `imageops::resize(.., FilterType::Triangle)` on one f32 channel, computed the same way (the
//! same f32 weights, normalised the same way, each output summed over its taps in the same
//! order, a multiply then an add) so that its bits are the crate's, but with the vertical pass
//! run over whole rows (one multiply-add per column and tap, vectorised) instead of one generic
//! four-channel pixel at a time. [`reference()`] is the crate's own call, kept for the tests
//! (`tests::equals_the_image_crate_bit_for_bit`).
//!
//! The filter: output pixel o of an axis of n -> m pixels has its centre at c = (o + 0.5) n / m
//! in input coordinates; with s = max(n / m, 1), the taps are the input pixels i in
//! [floor(c - s), ceil(c + s)) (clamped to the image), weighted by max(0, 1 - |i + 0.5 - c| / s)
//! and normalised to sum to 1. Rows first (to an n x m_rows image), then columns; values are
//! clamped to [0, 1] at the end.

/// One axis's taps: per output pixel, its first input pixel and its normalised weights.
struct Taps {
    first: Vec<usize>,
    weights: Vec<Vec<f32>>,
}

fn taps(from: usize, to: usize) -> Taps {
    let ratio = from as f32 / to as f32;
    let sratio = if ratio < 1.0 { 1.0 } else { ratio };
    let support = sratio;
    let mut first = Vec::with_capacity(to);
    let mut weights = Vec::with_capacity(to);
    for o in 0..to {
        let centre = (o as f32 + 0.5) * ratio;
        let left = ((centre - support).floor() as i64).clamp(0, from as i64 - 1);
        let right = ((centre + support).ceil() as i64).clamp(left + 1, from as i64);
        let centre = centre - 0.5;
        let mut ws: Vec<f32> = (left..right)
            .map(|i| {
                let x = ((i as f32 - centre) / sratio).abs();
                if x < 1.0 {
                    1.0 - x
                } else {
                    0.0
                }
            })
            .collect();
        let sum = ws.iter().fold(0.0f32, |s, &w| s + w);
        ws.iter_mut().for_each(|w| *w /= sum);
        first.push(left as usize);
        weights.push(ws);
    }
    Taps { first, weights }
}

/// `src` (`width` x `height`, row-major) resized to `new_width` x `new_height`, values clamped
/// to [0, 1]. The sides must be non-zero (the caller checks).
pub fn triangle(src: &[f32], width: usize, height: usize, new_width: usize, new_height: usize) -> Vec<f32> {
    debug_assert_eq!(src.len(), width * height);
    // Rows: each output row is a weighted sum of whole input rows.
    let rows = taps(height, new_height);
    let mut tmp = vec![0.0f32; width * new_height];
    for (o, out) in tmp.chunks_exact_mut(width).enumerate() {
        for (k, &w) in rows.weights[o].iter().enumerate() {
            let y = rows.first[o] + k;
            for (t, &v) in out.iter_mut().zip(&src[y * width..(y + 1) * width]) {
                *t += v * w;
            }
        }
    }
    // Columns: each output pixel a weighted sum along its row.
    let cols = taps(width, new_width);
    let mut out = Vec::with_capacity(new_width * new_height);
    for row in tmp.chunks_exact(width) {
        for (first, ws) in cols.first.iter().zip(&cols.weights) {
            let mut t = 0.0f32;
            for (&v, &w) in row[*first..].iter().zip(ws) {
                t += v * w;
            }
            // The crate's clamp to [0, 1] and homnet's are one (NaN passes through both).
            out.push(t.clamp(0.0, 1.0));
        }
    }
    out
}

/// The `image` crate's own triangle resize of the same data: the reference [`triangle`] is
/// tested against.
pub fn reference(src: &[f32], width: usize, height: usize, new_width: usize, new_height: usize) -> Vec<f32> {
    use image::{imageops::FilterType, ImageBuffer, Luma};
    let buf: ImageBuffer<Luma<f32>, &[f32]> =
        ImageBuffer::from_raw(width as u32, height as u32, src).expect("the caller's sizes agree");
    let out = image::imageops::resize(&buf, new_width as u32, new_height as u32, FilterType::Triangle);
    out.into_raw().into_iter().map(|v| v.clamp(0.0, 1.0)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equals_the_image_crate_bit_for_bit() {
        let mut rng = homnet_core::Rng::new(17);
        // Down by large and small factors, up, one axis unchanged, odd sizes, a full-size photo's.
        let shapes = [
            (1712, 1368, 128, 128),
            (640, 480, 128, 128),
            (320, 240, 128, 128),
            (37, 23, 128, 128),
            (128, 97, 128, 128),
            (129, 128, 128, 128),
            (101, 67, 33, 41),
            (5, 3, 1, 1),
            (1, 1, 4, 3),
        ];
        for (w, h, nw, nh) in shapes {
            let src: Vec<f32> = (0..w * h).map(|i| if i % 97 == 0 { 1.0 } else { rng.uniform() }).collect();
            let fast = triangle(&src, w, h, nw, nh);
            let slow = reference(&src, w, h, nw, nh);
            assert_eq!(fast.len(), nw * nh);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast), bits(&slow), "{w}x{h} -> {nw}x{nh}");
        }
    }
}
