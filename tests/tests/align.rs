//! The default real-pair estimator (`homnet_train::align`) on pairs whose truth is known: a
//! photograph against itself moved by a large homography (rotation, zoom, perspective) and
//! darkened, against a flat image, against an unrelated photograph, and too small to align.

use homnet_core::geometry::Homography;
use homnet_train::align::{Aligner, Route};
use homnet_train::data::{load_image, GrayImage};
use homnet_train::truth::corner_error;
use std::path::PathBuf;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The estimator with a bundled regression network as its refiner and no network start (the
/// tests check the pipeline's geometry and verdicts, not a particular network).
fn aligner() -> Aligner {
    let refiner =
        homnet_train::predict::load_model(&repo().join("models/compact-regression-stage3.safetensors")).unwrap();
    Aligner::new(refiner, None)
}

fn moved(a: &GrayImage, a_to_b: &Homography, gain: f32) -> GrayImage {
    let mut b = homnet_train::data::moved_pairs::warped(a, a_to_b).unwrap();
    b.data.iter_mut().for_each(|v| *v *= gain);
    b
}

/// About the image centre (256, 256): rotate 25 degrees, zoom 1.2, a little perspective.
fn big_motion() -> Homography {
    let (c, s) = (25f64.to_radians().cos() * 1.2, 25f64.to_radians().sin() * 1.2);
    let (cx, cy) = (256.0, 256.0);
    let h = Homography([c, -s, cx - c * cx + s * cy + 8.0, s, c, cy - s * cx - c * cy - 5.0, 1e-4, -5e-5, 1.0]);
    h.normalized_h33().unwrap()
}

#[test]
fn a_large_motion_under_a_change_of_light_is_found_within_a_pixel_and_trusted() {
    let a = load_image(&repo().join("data/cc0/astronaut.png")).unwrap();
    let truth = big_motion();
    let b = moved(&a, &truth, 0.6);
    let al = aligner().estimate(&a, &b).unwrap();
    let err = corner_error(&al.a_to_b, &truth, a.width, a.height).unwrap();
    assert!(err < 1.0, "corner error {err} px via {:?}: {}", al.route, al.reason);
    assert!(al.trusted, "{}", al.reason);
    assert!(matches!(al.route, Route::Classical | Route::ClassicalRefined), "{:?}", al.route);
    // The direction: the inverse of the truth is far from the estimate.
    assert!(corner_error(&al.a_to_b, &truth.inverse().unwrap(), a.width, a.height).unwrap() > 50.0);
    // Every candidate was scored, and the chosen one scores best.
    let best = al.candidates.iter().map(|c| c.score.correlation).fold(f64::MIN, f64::max);
    assert!(al.candidates.iter().any(|c| c.route == al.route && c.score.correlation == best));
}

#[test]
fn a_flat_image_or_an_unrelated_one_gives_no_trusted_estimate_and_says_why() {
    let a = load_image(&repo().join("data/cc0/astronaut.png")).unwrap();
    let flat = GrayImage::new(a.width, a.height, vec![0.4; a.width * a.height]).unwrap();
    // Without a network start the classical route's failure is the whole answer: an error
    // naming it.
    let e = aligner().estimate(&a, &flat).expect_err("a flat image gave an estimate with no route");
    assert!(e.to_string().contains("no estimate") && e.to_string().contains("feature matches"), "{e}");
    // With the bundled cascade as the network start there is a candidate; it must not be trusted,
    // and the reason must name the flat image.
    let stages: Vec<PathBuf> = ["compact-regression", "compact-regression-stage2", "compact-regression-stage3"]
        .iter()
        .map(|s| repo().join(format!("models/{s}.safetensors")))
        .collect();
    let refiner =
        homnet_train::predict::load_model(&repo().join("models/compact-regression-stage3.safetensors")).unwrap();
    let with_start = Aligner::new(refiner, Some(homnet_train::predict::Cascade::load(&stages).unwrap()));
    let al = with_start.estimate(&a, &flat).unwrap();
    assert!(!al.trusted && al.reason.contains("image B is flat"), "{}", al.reason);
    let est = aligner();
    let other = load_image(&repo().join("data/cc0/gravel.png")).unwrap().resized(a.width, a.height).unwrap();
    match est.estimate(&a, &other) {
        Ok(al) => assert!(!al.trusted, "an unrelated pair was trusted: {} ({:?})", al.reason, al.route),
        Err(e) => assert!(e.to_string().contains("no estimate"), "{e}"),
    }
}

#[test]
fn an_image_too_small_is_an_error_naming_its_size() {
    let a = load_image(&repo().join("data/cc0/astronaut.png")).unwrap();
    let tiny = a.resized(20, 24).unwrap();
    let e = aligner().estimate(&a, &tiny).expect_err("a 20x24 image was accepted").to_string();
    assert!(e.contains("20x24") && e.contains("image B"), "{e}");
}
