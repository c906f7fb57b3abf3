//! Geometry on arbitrary floats (NaN, Inf, huge, degenerate): an error or finite numbers.
#![no_main]

use homnet_core::geometry::{dlt, homography_from_4, mean_corner_error, warp, Homography};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let vals: Vec<f64> = data.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
    if vals.len() < 16 {
        return;
    }
    let pts = |o: usize| [[vals[o], vals[o + 1]], [vals[o + 2], vals[o + 3]], [vals[o + 4], vals[o + 5]], [vals[o + 6], vals[o + 7]]];
    let (src, dst) = (pts(0), pts(8));
    if let Ok(h) = homography_from_4(&src, &dst) {
        assert!(h.0.iter().all(|v| v.is_finite()));
        if let Ok(p) = h.apply(src[0]) {
            assert!(p.iter().all(|v| v.is_finite()));
        }
        if let Ok(inv) = h.inverse() {
            assert!(inv.0.iter().all(|v| v.is_finite()));
        }
        let img = [0.5f32; 64];
        if let Ok(out) = warp::warp_perspective_f32(&img, 8, 8, &h, 8, 8) {
            assert!(out.iter().all(|v| v.is_finite()));
        }
    }
    let n = vals.len() / 4;
    let s: Vec<[f64; 2]> = (0..n).map(|i| [vals[2 * i], vals[2 * i + 1]]).collect();
    let d: Vec<[f64; 2]> = (0..n).map(|i| [vals[2 * (n + i) % vals.len()], vals[(2 * (n + i) + 1) % vals.len()]]).collect();
    if let Ok(h) = dlt::find_homography_least_squares(&s, &d, 5) {
        assert!(h.0.iter().all(|v| v.is_finite()));
    }
    let off: [f64; 8] = vals[..8].try_into().unwrap();
    if let Ok(e) = mean_corner_error(&off, &[0.0; 8]) {
        assert!(e.is_finite() || off.iter().any(|v| v.abs() > 1e300));
    }
    let _ = Homography::new(vals[..9].try_into().unwrap()).and_then(|h| h.normalized_unit());
});
