//! Test-time averaging over the symmetries of the problem (beyond the paper).
//!
//! The pair generator's homographies are symmetric under the eight symmetries of the square
//! (flips and transposes of the patch: every corner is perturbed independently and uniformly in
//! [-rho, rho]) and under swapping A and B (the swapped pair's label is the inverse map). A
//! network is not exactly invariant, so each variant gives a slightly different estimate; their
//! mean over the variants is a better one. `homnet eval --symmetries K` scores it.
//!
//! For a symmetry T of the patch's pixel grid (pixel centres at integers, T maps [0, S-1]^2 onto
//! itself) the transformed pair is A' = A∘T⁻¹, B' = B∘T⁻¹ and its B -> A homography is
//! H' = T H T⁻¹; so an estimate H' of the transformed pair gives H = T⁻¹ H' T. Swapped, the
//! network sees (B, A) and estimates H⁻¹. Each estimate is brought back to the label's 8 offsets
//! at the patch corners, and the offsets are averaged.

use crate::error::{Error, Result};
use homnet_core::geometry::{b_to_a_from_offsets, offsets_from_b_to_a, patch_corners, Homography};

/// One variant of a pair: a symmetry of the square, and whether A and B are swapped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Variant {
    /// x and y exchanged first.
    pub transpose: bool,
    /// then x -> S-1-x.
    pub flip_x: bool,
    /// then y -> S-1-y.
    pub flip_y: bool,
    /// the network sees (B, A).
    pub swap: bool,
}

impl Variant {
    /// The pair as it is.
    pub const IDENTITY: Variant = Variant { transpose: false, flip_x: false, flip_y: false, swap: false };

    /// The eight symmetries of the square, unswapped, in [`Variant::first`]'s order: the
    /// identity, the horizontal flip, the vertical flip, both, then the same four after a transpose.
    pub const SQUARE: [Variant; 8] = {
        let mut out = [Variant::IDENTITY; 8];
        let mut i = 0;
        while i < 8 {
            out[i] = Variant { transpose: i >= 4, flip_x: i % 2 == 1, flip_y: i % 4 >= 2, swap: false };
            i += 1;
        }
        out
    };

    /// The first `k` variants in a fixed order: the identity, the horizontal flip, the vertical
    /// flip, both (k = 4: the flips), the four with a transpose (k = 8: the whole group of the
    /// square), then the same eight with A and B swapped (k = 16). `k` must be 1, 2, 4, 8 or 16.
    pub fn first(k: usize) -> Result<Vec<Variant>> {
        if ![1, 2, 4, 8, 16].contains(&k) {
            return Err(Error::Config(format!("symmetries: {k} variants asked for; 1, 2, 4, 8 or 16 are offered")));
        }
        let swapped = Variant::SQUARE.map(|v| Variant { swap: true, ..v });
        Ok(Variant::SQUARE.iter().chain(&swapped).copied().take(k).collect())
    }

    /// The grid map T (original pixel coordinates -> transformed ones) as a homography.
    fn grid_map(&self, side: usize) -> Homography {
        let m = (side - 1) as f64;
        let (sx, tx) = if self.flip_x { (-1.0, m) } else { (1.0, 0.0) };
        let (sy, ty) = if self.flip_y { (-1.0, m) } else { (1.0, 0.0) };
        if self.transpose {
            Homography([0.0, sx, tx, sy, 0.0, ty, 0.0, 0.0, 1.0])
        } else {
            Homography([sx, 0.0, tx, 0.0, sy, ty, 0.0, 0.0, 1.0])
        }
    }

    /// The source pixel (column, row) of transformed pixel (x, y): T⁻¹(x, y).
    fn source(&self, x: usize, y: usize, side: usize) -> (usize, usize) {
        let m = side - 1;
        let (u, v) = (if self.flip_x { m - x } else { x }, if self.flip_y { m - y } else { y });
        if self.transpose {
            (v, u)
        } else {
            (u, v)
        }
    }

    /// Patch `src` (side x side, row-major) as this variant's grid sees it, into `out`.
    pub fn transform_patch<T: Copy>(&self, src: &[T], side: usize, out: &mut Vec<T>) {
        for y in 0..side {
            for x in 0..side {
                let (sx, sy) = self.source(x, y, side);
                out.push(src[sy * side + sx]);
            }
        }
    }

    /// The network's input for this variant: (A', B'), or (B', A') when swapped.
    pub fn transform_pair<'a, T: Copy>(&self, a: &'a [T], b: &'a [T]) -> (&'a [T], &'a [T]) {
        if self.swap {
            (b, a)
        } else {
            (a, b)
        }
    }

    /// The offsets (the label's B -> A, at the corners of the side x side patch) that the
    /// variant's estimate `d` of its own pair means for the original pair.
    pub fn offsets_back(&self, d: &[f32; 8], side: usize) -> Result<[f64; 8]> {
        let d64 = d.map(|v| v as f64);
        if *self == Variant::IDENTITY {
            return Ok(d64);
        }
        let corners = patch_corners(0.0, 0.0, side as f64);
        let seen = b_to_a_from_offsets(&corners, &d64)?;
        let seen = if self.swap { seen.inverse()? } else { seen };
        let t = self.grid_map(side);
        let h = t.inverse()?.then_after(&seen.then_after(&t));
        Ok(offsets_from_b_to_a(&h, &corners)?)
    }
}

impl Variant {
    /// The label of this variant's pair, from the original pair's label `d` (offsets of the
    /// B -> A homography H at the corners of the side x side patch): the offsets of T H T⁻¹,
    /// or of its inverse when swapped. The inverse of [`Variant::offsets_back`]; training on a
    /// random variant of each pair (`homnet train --symmetry-augment`) uses it.
    pub fn offsets_forward(&self, d: &[f64; 8], side: usize) -> Result<[f64; 8]> {
        if *self == Variant::IDENTITY {
            return Ok(*d);
        }
        let corners = patch_corners(0.0, 0.0, side as f64);
        let h = b_to_a_from_offsets(&corners, d)?;
        let t = self.grid_map(side);
        let seen = t.then_after(&h.then_after(&t.inverse()?));
        let seen = if self.swap { seen.inverse()? } else { seen };
        Ok(offsets_from_b_to_a(&seen, &corners)?)
    }
}

/// The mean of the variants' offsets, each brought back with [`Variant::offsets_back`].
pub fn mean_offsets(variants: &[Variant], estimates: &[[f32; 8]], side: usize) -> Result<[f32; 8]> {
    if variants.len() != estimates.len() || variants.is_empty() {
        return Err(Error::Config(format!(
            "symmetries: {} estimates for {} variants",
            estimates.len(),
            variants.len()
        )));
    }
    let mut sum = [0.0f64; 8];
    for (v, d) in variants.iter().zip(estimates) {
        for (s, x) in sum.iter_mut().zip(v.offsets_back(d, side)?) {
            *s += x;
        }
    }
    Ok(sum.map(|s| (s / variants.len() as f64) as f32))
}

#[cfg(test)]
mod tests {
    use super::*;
    use homnet_core::geometry::warp::warp_inverse_f32;

    fn warp(src: &[f32], side: usize, dst_to_src: &Homography) -> Vec<f32> {
        let mut out = vec![0.0; side * side];
        warp_inverse_f32(src, side, side, dst_to_src, &mut out, side, side).unwrap();
        out
    }

    #[test]
    fn the_variants_are_distinct_and_in_order() {
        let all = Variant::first(16).unwrap();
        assert_eq!(all[0], Variant::IDENTITY);
        for (i, a) in all.iter().enumerate() {
            assert!(all[i + 1..].iter().all(|b| b != a));
        }
        assert!(all[..8].iter().all(|v| !v.swap) && all[8..].iter().all(|v| v.swap));
        assert!(Variant::first(3).is_err() && Variant::first(0).is_err());
    }

    #[test]
    fn transform_patch_moves_pixels_as_the_grid_map_says() {
        let side = 5;
        let src: Vec<u32> = (0..25).collect();
        for v in Variant::first(8).unwrap() {
            let mut out = Vec::new();
            v.transform_patch(&src, side, &mut out);
            let t = v.grid_map(side);
            for y in 0..side {
                for x in 0..side {
                    let p = t.apply([x as f64, y as f64]).unwrap();
                    let (tx, ty) = (p[0].round() as usize, p[1].round() as usize);
                    assert_eq!(out[ty * side + tx], src[y * side + x], "{v:?} at ({x}, {y})");
                }
            }
        }
    }

    /// A pair made by a known warp: each variant's exact estimate of its own pair (computed from
    /// the same warp, conjugated) comes back to the original offsets.
    #[test]
    fn offsets_back_undoes_every_variant() {
        let side = 16;
        let corners = patch_corners(0.0, 0.0, side as f64);
        let d = [1.5, -2.0, 0.25, 3.0, -1.0, -0.5, 2.0, 1.0];
        let h = b_to_a_from_offsets(&corners, &d).unwrap();
        for v in Variant::first(16).unwrap() {
            let t = v.grid_map(side);
            let seen = t.then_after(&h.then_after(&t.inverse().unwrap()));
            let seen = if v.swap { seen.inverse().unwrap() } else { seen };
            let ds = offsets_from_b_to_a(&seen, &corners).unwrap().map(|x| x as f32);
            let back = v.offsets_back(&ds, side).unwrap();
            for k in 0..8 {
                assert!((back[k] - d[k]).abs() < 1e-5, "{v:?}: {back:?} against {d:?}");
            }
        }
    }

    /// The forward label map is the inverse of `offsets_back`. The label's corners are the
    /// patch's outer corners (0 and S) while the grid map flips about pixel centres (S - 1), so
    /// a flip moves the corners by a pixel: the forward label is close to, not exactly, the
    /// original offsets permuted and negated.
    #[test]
    fn offsets_forward_is_undone_by_offsets_back() {
        let side = 128;
        let d = [11.5, -20.0, 0.25, 31.0, -1.0, -17.5, 2.0, 9.0];
        for v in Variant::first(16).unwrap() {
            let f = v.offsets_forward(&d, side).unwrap();
            let back = v.offsets_back(&f.map(|x| x as f32), side).unwrap();
            for k in 0..8 {
                assert!((back[k] - d[k]).abs() < 1e-4, "{v:?}: {back:?} against {d:?}");
            }
        }
        // A horizontal flip: top-left <-> top-right, bottom-right <-> bottom-left, dx negated.
        let v = Variant { transpose: false, flip_x: true, flip_y: false, swap: false };
        let f = v.offsets_forward(&d, side).unwrap();
        let near = [-0.25, 31.0, -11.5, -20.0, -2.0, 9.0, 1.0, -17.5];
        for k in 0..8 {
            assert!((f[k] - near[k]).abs() < 1.0, "{f:?} against {near:?}");
        }
        // A transpose: x and y exchanged at each corner, top-right <-> bottom-left.
        let v = Variant { transpose: true, flip_x: false, flip_y: false, swap: false };
        let f = v.offsets_forward(&d, side).unwrap();
        let near = [-20.0, 11.5, 9.0, 2.0, -17.5, -1.0, 31.0, 0.25];
        for k in 0..8 {
            assert!((f[k] - near[k]).abs() < 1.0, "{f:?} against {near:?}");
        }
    }

    /// The conjugation is the one the images obey: warping the transformed B by the conjugated
    /// homography gives the transformed A (pixel for pixel, away from the border).
    #[test]
    fn the_conjugated_homography_maps_the_transformed_images() {
        let side = 24;
        let img: Vec<f32> = (0..side * side).map(|i| ((i * 37) % 101) as f32 / 101.0).collect();
        let corners = patch_corners(0.0, 0.0, side as f64);
        let h = b_to_a_from_offsets(&corners, &[0.5, -0.25, 0.0, 0.75, -0.5, 0.25, 0.25, 0.0]).unwrap();
        // B = A warped so that B(p) = A(H p)
        let b = warp(&img, side, &h);
        for v in Variant::first(8).unwrap() {
            let (mut ta, mut tb) = (Vec::new(), Vec::new());
            v.transform_patch(&img, side, &mut ta);
            v.transform_patch(&b, side, &mut tb);
            let t = v.grid_map(side);
            let conj = t.then_after(&h.then_after(&t.inverse().unwrap()));
            let tb2 = warp(&ta, side, &conj);
            for y in 3..side - 3 {
                for x in 3..side - 3 {
                    let (p, q) = (tb[y * side + x], tb2[y * side + x]);
                    assert!((p - q).abs() < 1e-4, "{v:?} at ({x}, {y}): {p} against {q}");
                }
            }
        }
    }
}
