//! Geometry against known transforms, round trips (proptest), the DLT's least-squares benefit,
//! OpenCV golden data (tests/fixtures/make_golden_opencv.py), and degenerate input.

use homnet_core::geometry::dlt::{find_homography_dlt, find_homography_least_squares};
use homnet_core::geometry::warp::{warp_perspective_f32, warp_perspective_u8};
use homnet_core::geometry::*;
use homnet_core::{Error, Rng};
use homnet_tests::prop_config;
use proptest::prelude::*;
use serde_json::Value;

fn corners() -> Corners {
    patch_corners(60.0, 40.0, 128.0)
}

fn offsets(rng: &mut Rng, rho: f64) -> Offsets {
    let mut d = [0.0; 8];
    for v in d.iter_mut() {
        *v = rng.range(-rho as f32, rho as f32) as f64;
    }
    d
}

proptest! {
    #![proptest_config(prop_config(256))]

    /// offsets -> H -> offsets within 1e-3 px, for rho up to 64 on a 128 patch.
    #[test]
    fn offsets_round_trip(seed in any::<u64>(), rho in 1.0f64..64.0) {
        let mut rng = Rng::new(seed);
        let c = corners();
        let d = offsets(&mut rng, rho);
        let h = b_to_a_from_offsets(&c, &d).unwrap();
        let back = offsets_from_b_to_a(&h, &c).unwrap();
        for i in 0..8 {
            prop_assert!((back[i] - d[i]).abs() < 1e-3, "{:?} vs {:?}", back, d);
        }
        // a_to_b is exactly the inverse direction.
        let ab = a_to_b_from_offsets(&c, &d).unwrap();
        prop_assert!(ab.then_after(&h).approx_eq_up_to_scale(&Homography::IDENTITY, 1e-9));
    }

    /// H -> its 4 corner images -> H again, equal up to scale.
    #[test]
    fn homography_round_trip_through_four_points(seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let mut m = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        for (i, v) in m.iter_mut().enumerate() {
            let s = match i { 2 | 5 => 20.0, 6 | 7 => 5e-4, 8 => 0.0, _ => 0.2 };
            *v += rng.range(-1.0, 1.0) as f64 * s;
        }
        let h = Homography::new(m).unwrap();
        let c = corners();
        let mapped = c.map(|p| h.apply(p).unwrap());
        prop_assume!(four_point::check_quad("test", "mapped", &mapped).is_ok());
        let back = homography_from_4(&c, &mapped).unwrap();
        prop_assert!(back.approx_eq_up_to_scale(&h, 1e-8), "{:?} vs {:?}", back, h);
        // Inverse and composition agree with the round trip.
        let inv = h.inverse().unwrap();
        prop_assert!(h.then_after(&inv).approx_eq_up_to_scale(&Homography::IDENTITY, 1e-9));
    }
}

#[test]
fn known_transforms() {
    let c = corners();
    // Pure translation by (5, -3): every offset is (5, -3).
    let h = b_to_a_from_offsets(&c, &[5.0, -3.0, 5.0, -3.0, 5.0, -3.0, 5.0, -3.0]).unwrap();
    let expect = [1.0, 0.0, 5.0, 0.0, 1.0, -3.0, 0.0, 0.0, 1.0];
    for (a, b) in h.0.iter().zip(&expect) {
        assert!((a - b).abs() < 1e-9, "{:?}", h.0);
    }
    // Rotation by 90 degrees about the origin maps (x, y) -> (-y, x).
    let src = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0 - 1e-3]];
    let dst = src.map(|p| [-p[1], p[0]]);
    let r = homography_from_4(&src, &dst).unwrap();
    assert!(r.approx_eq_up_to_scale(&Homography([0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]), 1e-9), "{:?}", r.0);
    // Scaling by 2 about the origin.
    let s = homography_from_4(&c, &c.map(|p| [2.0 * p[0], 2.0 * p[1]])).unwrap();
    assert!(s.approx_eq_up_to_scale(&Homography([2.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 1.0]), 1e-9));
    // Rescaling a 128-patch homography to the 256 version doubles the offsets.
    let mut rng = Rng::new(3);
    let d = offsets(&mut rng, 32.0);
    let small = patch_corners(0.0, 0.0, 128.0);
    let h128 = b_to_a_from_offsets(&small, &d).unwrap();
    let h256 = h128.rescaled(2.0, 2.0, 2.0, 2.0).unwrap();
    let resized_corners = small.map(|p| [2.0 * (p[0] + 0.5) - 0.5, 2.0 * (p[1] + 0.5) - 0.5]);
    let d256 = offsets_from_b_to_a(&h256, &resized_corners).unwrap();
    for i in 0..8 {
        assert!((d256[i] - 2.0 * d[i]).abs() < 1e-9, "{d256:?} vs 2 x {d:?}");
    }
    // MACE of a known error: corners off by (3, 4) -> 5 px.
    assert!((mean_corner_error(&[0.0; 8], &[3.0, 4.0, -3.0, 4.0, 3.0, -4.0, 0.0, 5.0]).unwrap() - 5.0).abs() < 1e-12);
}

/// The normalised DLT on N = 40 noisy correspondences recovers the homography better than the
/// exact 4-point solve on the same noise (4 of those correspondences), over 200 trials.
#[test]
fn dlt_beats_four_points_under_noise() {
    let mut rng = Rng::new(77);
    let c = corners();
    let (mut e4, mut edlt, mut els) = (0.0, 0.0, 0.0);
    for _ in 0..200 {
        let d = offsets(&mut rng, 32.0);
        let h = b_to_a_from_offsets(&c, &d).unwrap();
        let mut src: Vec<Point> = c.to_vec();
        for _ in 0..36 {
            src.push([60.0 + 128.0 * rng.uniform_f64(), 40.0 + 128.0 * rng.uniform_f64()]);
        }
        let dst: Vec<Point> = src
            .iter()
            .map(|p| {
                let q = h.apply(*p).unwrap();
                [q[0] + rng.normal() as f64, q[1] + rng.normal() as f64]
            })
            .collect();
        let h4 = homography_from_4(&c, &[dst[0], dst[1], dst[2], dst[3]]).unwrap();
        let hd = find_homography_dlt(&src, &dst).unwrap();
        let hl = find_homography_least_squares(&src, &dst, 20).unwrap();
        e4 += mean_corner_error(&d, &offsets_from_b_to_a(&h4, &c).unwrap()).unwrap();
        edlt += mean_corner_error(&d, &offsets_from_b_to_a(&hd, &c).unwrap()).unwrap();
        els += mean_corner_error(&d, &offsets_from_b_to_a(&hl, &c).unwrap()).unwrap();
    }
    let (e4, edlt, els) = (e4 / 200.0, edlt / 200.0, els / 200.0);
    println!("mean corner error with unit noise: 4-point {e4:.3} px, DLT {edlt:.3} px, DLT + LM {els:.3} px");
    assert!(edlt < 0.7 * e4 && els < 0.7 * e4, "4-point {e4}, DLT {edlt}, LM {els}");
}

#[test]
fn degenerate_input_is_an_error() {
    let c = corners();
    let collinear = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [0.0, 5.0]];
    let coincident = [[0.0, 0.0], [0.0, 0.0], [10.0, 0.0], [0.0, 10.0]];
    let nan = [[f64::NAN, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
    for bad in [collinear, coincident, nan] {
        assert!(matches!(homography_from_4(&c, &bad), Err(Error::Degenerate { .. })));
        assert!(matches!(homography_from_4(&bad, &c), Err(Error::Degenerate { .. })));
    }
    // Offsets that fold a corner onto another.
    let fold = [128.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let e = b_to_a_from_offsets(&c, &fold).unwrap_err();
    assert!(e.to_string().contains("collinear or coincident"), "{e}");
    assert!(Homography::new([0.0; 9]).is_err());
    assert!(Homography::new([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, f64::INFINITY]).is_err());
    let singular = Homography([1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 1.0]);
    assert!(singular.inverse().is_err());
    // A point on the line at infinity.
    let h = Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0]);
    assert!(h.apply([0.0, 5.0]).is_err());
    assert!(Homography([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0]).normalized_h33().is_err());
    assert!(find_homography_dlt(&c[..3], &c[..3]).is_err());
    let line: Vec<Point> = (0..10).map(|i| [i as f64, 2.0 * i as f64]).collect();
    assert!(find_homography_dlt(&line, &line).is_err());
    assert!(mean_corner_error(&[f64::NAN; 8], &[0.0; 8]).is_err());
    assert!(warp_perspective_f32(&[0.0; 5], 2, 3, &Homography::IDENTITY, 2, 2).is_err());
    assert!(warp_perspective_f32(&[0.0; 6], 2, 3, &singular, 2, 2).is_err());
}

/// Regression (fuzz/geometry): subnormal spreads overflowed the normalised system into NaN, and
/// nalgebra's SVD panicked on it.
#[test]
fn dlt_on_subnormal_coordinates_is_an_error_not_a_panic() {
    let src = [[0.0, 0.0], [0.0, 1.7581e-319], [4.557231026147829e-305, 0.0], [0.0, 0.0], [3.1083923e-317, 0.0]];
    let dst = [
        [128.0, 2.000000000021828],
        [8.1417e-320, 1.821779221652771e-307],
        [0.0, 1.821779221652771e-307],
        [9.5e-322, 1.49e-154],
        [0.0, -128.0],
    ];
    assert!(find_homography_dlt(&src, &dst).is_err());
    assert!(find_homography_least_squares(&src, &dst, 5).is_err());
    let huge = [[1e300, 1e300], [-1e300, 1e300], [1e300, -1e300], [-1e300, -1e300], [0.0, 1e300]];
    let _ = find_homography_least_squares(&huge, &huge, 5);
    // The fuzzer's input itself, decoded as the fuzz target does.
    let bytes =
        std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/fuzz-regressions/geometry-svd-nan")).unwrap();
    let vals: Vec<f64> = bytes.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
    let n = vals.len() / 4;
    let s: Vec<Point> = (0..n).map(|i| [vals[2 * i], vals[2 * i + 1]]).collect();
    let d: Vec<Point> =
        (0..n).map(|i| [vals[2 * (n + i) % vals.len()], vals[(2 * (n + i) + 1) % vals.len()]]).collect();
    if let Ok(h) = find_homography_least_squares(&s, &d, 5) {
        assert!(h.0.iter().all(|v| v.is_finite()));
    }
}

fn fixture() -> Value {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/golden_opencv.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn pts(v: &Value) -> Vec<Point> {
    v.as_array().unwrap().iter().map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()]).collect()
}

fn mat(v: &Value) -> Homography {
    let m: Vec<f64> = v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    Homography(m.try_into().unwrap())
}

/// getPerspectiveTransform: the same matrix up to scale to 1e-6 (unit-norm entries), and ours
/// maps the 4 sources onto the destinations to 1e-8 px. (The two differ around 1e-8 relative:
/// OpenCV solves the unnormalised 8x8 system by LU, we solve on Hartley-normalised points.)
#[test]
fn opencv_get_perspective_transform() {
    let g = fixture();
    assert!(g["opencv_version"].as_str().is_some());
    for case in g["get_perspective_transform"].as_array().unwrap() {
        let (src, dst) = (pts(&case["src"]), pts(&case["dst"]));
        let ours = homography_from_4(&src.clone().try_into().unwrap(), &dst.clone().try_into().unwrap()).unwrap();
        let cv = mat(&case["h"]);
        assert!(ours.approx_eq_up_to_scale(&cv, 1e-6), "ours {:?} vs OpenCV {:?}", ours.0, cv.0);
        for (s, d) in src.iter().zip(&dst) {
            let q = ours.apply(*s).unwrap();
            assert!((q[0] - d[0]).abs() < 1e-8 && (q[1] - d[1]).abs() < 1e-8, "{q:?} vs {d:?}");
        }
    }
}

/// findHomography(method 0): same reprojection of the points to 1e-3 px (both minimise the
/// reprojection error from a normalised DLT start; iterations and stopping rules differ).
#[test]
fn opencv_find_homography_least_squares() {
    let g = fixture();
    for case in g["find_homography"].as_array().unwrap() {
        let (src, dst) = (pts(&case["src"]), pts(&case["dst"]));
        let ours = find_homography_least_squares(&src, &dst, 50).unwrap();
        let cv = mat(&case["h"]);
        for p in &src {
            let (a, b) = (ours.apply(*p).unwrap(), cv.apply(*p).unwrap());
            assert!((a[0] - b[0]).abs() < 1e-3 && (a[1] - b[1]).abs() < 1e-3, "{a:?} vs OpenCV {b:?}");
        }
    }
}

/// warpPerspective, bilinear, constant-0 border. OpenCV quantises the interpolation weights to
/// 1/32 pixel, so values differ by up to |gradient| / 64: on this smooth image (|gradient| < 25
/// levels/px) that bounds the difference by 0.5 levels in f32, 1 level in u8 (plus rounding). At
/// the border OpenCV's fixed-point coordinates can put a sample on the other side of the image
/// edge, so the comparison skips pixels that map within 1 px of the source border.
#[test]
fn opencv_warp_perspective() {
    let g = fixture();
    let wp = &g["warp"];
    let (w, h) = (wp["w"].as_u64().unwrap() as usize, wp["h"].as_u64().unwrap() as usize);
    let m = mat(&wp["m"]);
    let inv = m.inverse().unwrap();
    let f = |k: &str| -> Vec<f64> { wp[k].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect() };
    let img: Vec<f32> = f("image_f32").iter().map(|&v| v as f32).collect();
    let img_u8: Vec<u8> = f("image_u8").iter().map(|&v| v as u8).collect();
    let (cv_f, cv_u8) = (f("out_f32"), f("out_u8"));
    let ours_f = warp_perspective_f32(&img, w, h, &m, w, h).unwrap();
    let ours_u8 = warp_perspective_u8(&img_u8, w, h, &m, w, h).unwrap();
    let (mut compared, mut sum_diff) = (0, 0.0);
    for y in 0..h {
        for x in 0..w {
            let s = inv.apply([x as f64, y as f64]).unwrap();
            if s[0] < 1.0 || s[1] < 1.0 || s[0] > w as f64 - 2.0 || s[1] > h as f64 - 2.0 {
                continue;
            }
            let i = y * w + x;
            let d = (ours_f[i] as f64 - cv_f[i]).abs();
            assert!(d <= 0.5, "f32 pixel ({x}, {y}): ours {} vs OpenCV {}", ours_f[i], cv_f[i]);
            assert!(
                (ours_u8[i] as f64 - cv_u8[i]).abs() <= 1.0,
                "u8 pixel ({x}, {y}): ours {} vs OpenCV {}",
                ours_u8[i],
                cv_u8[i]
            );
            sum_diff += d;
            compared += 1;
        }
    }
    assert!(compared > w * h / 2, "compared only {compared} pixels");
    println!("warpPerspective: {compared} interior pixels, mean |diff| {:.4} levels", sum_diff / compared as f64);
    assert!(sum_diff / (compared as f64) < 0.1);
}
