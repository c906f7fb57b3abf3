//! The bundled models, on a small paper-protocol test set made here from the bundled CC0 images
//! (640x480, 256 px patches, rho 64; 96 pairs): each beats the identity by a wide margin, and the
//! int8 file agrees with its f32 source about as closely as it does on the full test set.

use homnet_train::data::augment::Augment;
use homnet_train::data::dataset::{read_dataset, write_dataset};
use homnet_train::data::{load_dir, PairGenerator, Preset};
use homnet_train::eval;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn small_test_set(dir: &Path) -> homnet_train::data::dataset::Dataset {
    let p = Preset::PAPER_TEST;
    let imgs = Arc::new(load_dir(&[repo().join("data/cc0")], p.width, p.height).unwrap().0);
    let gen = PairGenerator::new(imgs, p, 11, Augment::default()).unwrap();
    let path = dir.join("test.safetensors");
    write_dataset(&path, &gen, 96, &BTreeMap::new(), &|_| {}).unwrap();
    read_dataset(&path).unwrap()
}

/// One bundled regression network, f32 and int8, on the small set: far better than the
/// identity, and int8 within `mace_gap` of f32 in MACE and `pair_gap` per pair.
fn regression_pair_beats_the_identity(stem: &str, mace_gap: f64, pair_gap: f64) {
    let dir = tempfile::tempdir().unwrap();
    let ds = small_test_set(dir.path());
    let identity = eval::identity(&ds).unwrap().mace;
    let mut f32_model = homnet_train::predict::load_model(&repo().join(format!("models/{stem}.safetensors"))).unwrap();
    let mut int8_model =
        homnet_train::predict::load_model(&repo().join(format!("models/{stem}.int8.safetensors"))).unwrap();
    let f = eval::network(&mut f32_model, &ds, 0, &|_| {}).unwrap();
    let q = eval::network(&mut int8_model, &ds, 0, &|_| {}).unwrap();
    println!("{stem}: identity {identity:.2} px, f32 {:.2} px, int8 {:.2} px", f.mace, q.mace);
    // 3.3x better than the identity on the 5,000-pair paper-test set (BSDS500); the CC0 images
    // are harder (2.4x measured here when this test was written).
    assert!(f.mace < identity / 2.0, "{stem}: f32 {:.2} px against the identity's {identity:.2}", f.mace);
    assert!(q.mace < identity / 2.0, "{stem}: int8 {:.2} px against the identity's {identity:.2}", q.mace);
    let gap = (q.mace - f.mace).abs() / f.mace;
    assert!(gap < mace_gap, "{stem}: int8 and f32 MACE {:.3} and {:.3} are {:.2}% apart", q.mace, f.mace, 100.0 * gap);
    let per_pair: f64 =
        f.errors.iter().zip(&q.errors).map(|(a, b)| (a - b).abs()).sum::<f64>() / (f.errors.len() as f64 * f.mace);
    println!(
        "{stem}: int8 vs f32: MACE {:.3}% apart, per-pair error difference {:.2}% of the MACE",
        100.0 * gap,
        100.0 * per_pair
    );
    assert!(
        per_pair < pair_gap,
        "{stem}: per pair, int8 and f32 errors differ by {:.2}% of the MACE",
        100.0 * per_pair
    );
}

#[test]
fn bundled_regression_models_beat_the_identity_and_int8_tracks_f32() {
    // Per pair, int8 and f32 estimates: their mean corner distance relative to the f32 error
    // (0.34% apart in MACE on the full set, 0.06% here; per pair they differ by about 2% of
    // the MACE here when this test was written).
    regression_pair_beats_the_identity("compact-regression", 0.005, 0.04);
    // The wide network (w-s16): 0.4% apart in MACE on the full set (11.04 against 11.08 px).
    regression_pair_beats_the_identity("wide-regression", 0.01, 0.05);
}

/// The bundled cascade (the regression model, then its stage 2), f32 and int8: its later stage
/// improves on its first by a wide margin (45% on the 5,000-pair paper-test set).
#[test]
fn the_bundled_cascade_improves_on_its_first_stage() {
    use homnet_train::predict::cascade::Cascade;
    let dir = tempfile::tempdir().unwrap();
    let ds = small_test_set(dir.path());
    for (first, second) in [
        ("models/compact-regression.safetensors", "models/compact-regression-stage2.safetensors"),
        ("models/compact-regression.int8.safetensors", "models/compact-regression-stage2.int8.safetensors"),
    ] {
        let mut one = Cascade::load(&[repo().join(first)]).unwrap();
        let mut two = Cascade::load(&[repo().join(first), repo().join(second)]).unwrap();
        let a = eval::cascade(&mut one, &ds, 0, &|_| {}).unwrap();
        let b = eval::cascade(&mut two, &ds, 0, &|_| {}).unwrap();
        println!("{first}: stage 1 {:.2} px, with stage 2 {:.2} px", a.mace, b.mace);
        assert!(b.mace < 0.8 * a.mace, "{second} after {first}: {:.2} px against stage 1's {:.2}", b.mace, a.mace);
    }
}

/// The bundled three-stage cascade (f32 and int8): stage 3 improves on the two-stage cascade
/// (7.26 -> 3.86 px on the 5,000-pair paper-test set), and the bundled classification head
/// (f32 and int8) beats the identity by a wide margin, its int8 file within 1% of f32.
#[test]
fn the_third_stage_and_the_classification_head() {
    use homnet_train::predict::cascade::Cascade;
    let dir = tempfile::tempdir().unwrap();
    let ds = small_test_set(dir.path());
    for suffix in ["", ".int8"] {
        let file = |stage: &str| repo().join(format!("models/compact-regression{stage}{suffix}.safetensors"));
        let mut two = Cascade::load(&[file(""), file("-stage2")]).unwrap();
        let mut three = Cascade::load(&[file(""), file("-stage2"), file("-stage3")]).unwrap();
        let a = eval::cascade(&mut two, &ds, 0, &|_| {}).unwrap();
        let b = eval::cascade(&mut three, &ds, 0, &|_| {}).unwrap();
        println!("compact-regression{suffix}: two stages {:.2} px, three {:.2} px", a.mace, b.mace);
        assert!(b.mace < 0.85 * a.mace, "stage 3{suffix}: {:.2} px against two stages' {:.2}", b.mace, a.mace);
    }
    let identity = eval::identity(&ds).unwrap().mace;
    let mut f = homnet_train::predict::load_model(&repo().join("models/compact-classification.safetensors")).unwrap();
    let mut q =
        homnet_train::predict::load_model(&repo().join("models/compact-classification.int8.safetensors")).unwrap();
    let (f, q) = (eval::network(&mut f, &ds, 0, &|_| {}).unwrap(), eval::network(&mut q, &ds, 0, &|_| {}).unwrap());
    println!("classification: identity {identity:.2} px, f32 {:.2} px, int8 {:.2} px", f.mace, q.mace);
    assert!(f.mace < identity / 1.5 && q.mace < identity / 1.5, "classification {:.2} / {:.2} px", f.mace, q.mace);
    assert!((q.mace - f.mace).abs() < 0.01 * f.mace, "classification int8 {:.2} against f32 {:.2}", q.mace, f.mace);
}

/// The bundled board cascade (the mobile preset's three stages, f32 and int8): each stage
/// improves on the ones before it, every stage beats the identity by a wide margin, and the int8
/// cascade stays close to the f32 one (figures on the 5,000-pair paper-test set in
/// models/README.md).
#[test]
fn the_board_cascade_improves_stage_by_stage_and_int8_tracks_f32() {
    use homnet_train::predict::cascade::Cascade;
    let dir = tempfile::tempdir().unwrap();
    let ds = small_test_set(dir.path());
    let identity = eval::identity(&ds).unwrap().mace;
    let mut full = Vec::new();
    for suffix in ["", ".int8"] {
        let file = |stage: &str| repo().join(format!("models/board-regression{stage}{suffix}.safetensors"));
        let files = [file(""), file("-stage2"), file("-stage3")];
        let mace: Vec<f64> = (1..=3)
            .map(|k| eval::cascade(&mut Cascade::load(&files[..k]).unwrap(), &ds, 0, &|_| {}).unwrap().mace)
            .collect();
        println!("board-regression{suffix}: identity {identity:.2} px, stages 1 / 1-2 / 1-3: {mace:.2?} px");
        // Stage 1 alone: 2.0x better than the identity here when this test was written (2.6x on
        // the 5,000-pair paper-test set); each later stage took 26-28% off here (31-32% there).
        assert!(
            mace[0] < identity / 1.7,
            "board stage 1{suffix}: {:.2} px against the identity's {identity:.2}",
            mace[0]
        );
        assert!(mace[1] < 0.85 * mace[0], "board stage 2{suffix}: {:.2} px after stage 1's {:.2}", mace[1], mace[0]);
        assert!(mace[2] < 0.9 * mace[1], "board stage 3{suffix}: {:.2} px after two stages' {:.2}", mace[2], mace[1]);
        full.push(mace[2]);
    }
    let gap = (full[1] - full[0]).abs() / full[0];
    assert!(
        gap < BOARD_INT8_GAP,
        "board cascade: int8 {:.3} px against f32 {:.3} ({:.2}% apart)",
        full[1],
        full[0],
        100.0 * gap
    );
}

/// How far the board cascade's int8 MACE may be from its f32 one on the small set: the board's
/// bound, 2% (the cascade bundled on 2026-12-22: 0.6% apart here, 10.37 against 10.43 px, and
/// 0.9% on the 5,000-pair paper-test set; under 0.1% here for the first board cascade).
const BOARD_INT8_GAP: f64 = 0.02;

/// `estimate` (one network, and the bundled two-stage cascade through the cascade code) reports
/// the homography that maps A's pixels to B's, and offsets in the label convention: on pairs with
/// a known homography its answer is far closer to the truth than to the inverse. (`--refine`, the
/// same network run again on A warped by its estimate, is not used here: a first stage never saw
/// warped inputs with black borders, and its second pass makes the estimate worse, 18.9 -> 108 px
/// on these pairs with the bundled stage 1; the cascade's stage 2 was trained for them.)
#[test]
fn estimate_points_from_a_to_b_on_pairs_with_a_known_homography() {
    use homnet_core::geometry::{a_to_b_from_offsets, patch_corners};
    use homnet_train::data::GrayImage;
    use homnet_train::predict::estimate::{estimate_stages, Fit};
    use homnet_train::truth::corner_error;
    let p = Preset::PAPER_TRAIN;
    let imgs = Arc::new(load_dir(&[repo().join("data/cc0")], p.width, p.height).unwrap().0);
    let gen = PairGenerator::new(imgs, p, 23, Augment::default()).unwrap();
    let stages = [
        homnet_train::predict::load_model(&repo().join("models/compact-regression.safetensors")).unwrap(),
        homnet_train::predict::load_model(&repo().join("models/compact-regression-stage2.safetensors")).unwrap(),
    ];
    let corners = patch_corners(0.0, 0.0, p.patch as f64);
    for passes in [vec![0], vec![0, 1]] {
        let (mut to_truth, mut to_inverse, mut off_right, mut off_flipped) = (0.0, 0.0, 0.0, 0.0);
        let n = 24;
        for i in 0..n {
            let pair = gen.sample(i).unwrap();
            let a = GrayImage::new(p.patch, p.patch, pair.a.clone()).unwrap();
            let b = GrayImage::new(p.patch, p.patch, pair.b.clone()).unwrap();
            let e = estimate_stages(&stages, &passes, &a, &b, Fit::Resize).unwrap();
            let truth = a_to_b_from_offsets(&corners, &pair.offsets.map(|v| v as f64)).unwrap();
            to_truth += corner_error(&e.a_to_b, &truth, p.patch, p.patch).unwrap();
            to_inverse += corner_error(&e.a_to_b, &truth.inverse().unwrap(), p.patch, p.patch).unwrap();
            for k in 0..8 {
                off_right += (e.offsets[k] - pair.offsets[k] as f64).abs();
                off_flipped += (e.offsets[k] + pair.offsets[k] as f64).abs();
            }
        }
        let (t, inv) = (to_truth / n as f64, to_inverse / n as f64);
        let k = passes.len();
        println!("{k} stage(s): corner error to the truth {t:.2} px, to its inverse {inv:.2} px");
        assert!(t < 0.6 * inv, "{k} stage(s): {t:.2} px from the truth, {inv:.2} px from its inverse");
        assert!(off_right < 0.6 * off_flipped, "{k} stage(s): offsets {off_right:.1} vs flipped {off_flipped:.1}");
    }
}

/// The library entry point (`Estimator`) gives what the CLI's code path gives, from files, from
/// images and from u8 slices with a row stride; a short buffer or a stride below the width is an
/// error naming the size.
#[test]
fn the_estimator_api_matches_the_cli_path() {
    use homnet_train::estimator::{Estimator, GraySlice};
    use homnet_train::predict::cascade::Cascade;
    use homnet_train::predict::estimate::{estimate_stages, Fit};
    let stages: Vec<PathBuf> = ["", "-stage2", "-stage3"]
        .iter()
        .map(|s| repo().join(format!("models/compact-regression{s}.int8.safetensors")))
        .collect();
    let (pa, pb) = (repo().join("data/cc0/astronaut.png"), repo().join("data/cc0/camera.png"));
    let (a, b) = (homnet_train::data::load_image(&pa).unwrap(), homnet_train::data::load_image(&pb).unwrap());
    let c = Cascade::load(&stages).unwrap();
    let passes = c.passes(0);
    let want = estimate_stages(&c.stages, &passes, &a, &b, Fit::Resize).unwrap();
    let mut est = Estimator::load(&stages).unwrap();
    assert_eq!(est.estimate(&a, &b).unwrap(), want);
    assert_eq!(est.estimate_files(&pa, &pb).unwrap(), want);
    // The same pixels as u8 with padding at the end of every row.
    let to_u8 = |img: &homnet_train::data::GrayImage, stride: usize| {
        let mut v = vec![7u8; stride * img.height];
        for y in 0..img.height {
            for x in 0..img.width {
                v[y * stride + x] = homnet_train::image_io::to_u8(img.data[y * img.width + x]);
            }
        }
        v
    };
    let (ua, ub) = (to_u8(&a, a.width + 5), to_u8(&b, b.width + 3));
    let sa = GraySlice { pixels: &ua, width: a.width, height: a.height, stride: a.width + 5 };
    let sb = GraySlice { pixels: &ub, width: b.width, height: b.height, stride: b.width + 3 };
    // The PNGs' grey values are not all multiples of 1/255 (colour converted to luma): compare
    // with the images rounded to u8 the same way.
    let rounded = |v: &[u8], img: &homnet_train::data::GrayImage, stride: usize| {
        let data = (0..img.height)
            .flat_map(|y| v[y * stride..y * stride + img.width].iter().map(|&p| p as f32 / 255.0))
            .collect();
        homnet_train::data::GrayImage::new(img.width, img.height, data).unwrap()
    };
    let want_u8 = est.estimate(&rounded(&ua, &a, a.width + 5), &rounded(&ub, &b, b.width + 3)).unwrap();
    assert_eq!(est.estimate_u8(sa, sb).unwrap(), want_u8, "u8 slices with a stride");
    // The same buffers as ndarray views with a row stride, and as `image` grey buffers.
    fn view<'v>(v: &'v [u8], img: &homnet_train::data::GrayImage, stride: usize) -> ndarray::ArrayView2<'v, u8> {
        use ndarray::ShapeBuilder;
        ndarray::ArrayView2::from_shape((img.height, img.width).strides((stride, 1)), v).unwrap()
    }
    fn flip(v: ndarray::ArrayView2<'_, u8>) -> ndarray::ArrayView2<'_, u8> {
        v.slice_move(ndarray::s![.., ..;-1])
    }
    let (va, vb) = (view(&ua, &a, a.width + 5), view(&ub, &b, b.width + 3));
    assert_eq!(est.estimate_arrays(va, vb).unwrap(), want_u8, "ndarray views with a row stride");
    let luma = |v: &[u8], img: &homnet_train::data::GrayImage, stride: usize| {
        let packed: Vec<u8> = (0..img.height).flat_map(|y| v[y * stride..y * stride + img.width].to_vec()).collect();
        image::GrayImage::from_raw(img.width as u32, img.height as u32, packed).unwrap()
    };
    let (ia, ib) = (luma(&ua, &a, a.width + 5), luma(&ub, &b, b.width + 3));
    assert_eq!(est.estimate_luma(&ia, &ib).unwrap(), want_u8, "image crate grey buffers");
    // A flipped view is a flipped image: both inputs flipped left-right equal the flipped copies.
    let flipped = |im: &image::GrayImage| image::imageops::flip_horizontal(im);
    assert_eq!(
        est.estimate_arrays(flip(va), flip(vb)).unwrap(),
        est.estimate_luma(&flipped(&ia), &flipped(&ib)).unwrap(),
        "negative strides"
    );
    let empty = ndarray::Array2::<u8>::zeros((0, 4));
    assert!(est.estimate_arrays(empty.view(), vb).unwrap_err().to_string().contains("image A"));
    let short = GraySlice { pixels: &ua[..100], ..sa };
    assert!(est.estimate_u8(short, sb).unwrap_err().to_string().contains("image A"));
    let narrow = GraySlice { stride: a.width - 1, ..sa };
    assert!(est.estimate_u8(narrow, sb).unwrap_err().to_string().contains("stride"));
    assert!(Estimator::load::<&str>(&[]).is_err());
}

/// `Estimator::with_symmetries(8)` (the mean over the flips and transposes of each pair): on
/// pairs with a known homography it stays far closer to the truth than to its inverse and is no
/// worse than one pass by more than the noise of 24 pairs (on the 5,000-pair test set it is 17%
/// better, docs/eval.md); `with_symmetries(1)` is the plain estimate bit for bit, and a count the
/// group does not offer is an error.
#[test]
fn the_estimator_averaged_over_symmetries_points_from_a_to_b() {
    use homnet_core::geometry::{a_to_b_from_offsets, patch_corners};
    use homnet_train::data::GrayImage;
    use homnet_train::estimator::Estimator;
    use homnet_train::truth::corner_error;
    let p = Preset::PAPER_TRAIN;
    let imgs = Arc::new(load_dir(&[repo().join("data/cc0")], p.width, p.height).unwrap().0);
    let gen = PairGenerator::new(imgs, p, 29, Augment::default()).unwrap();
    let model = [repo().join("models/compact-regression.int8.safetensors")];
    let mut plain = Estimator::load(&model).unwrap();
    let mut one = Estimator::load(&model).unwrap().with_symmetries(1).unwrap();
    let mut avg = Estimator::load(&model).unwrap().with_symmetries(8).unwrap();
    assert!(Estimator::load(&model).unwrap().with_symmetries(5).is_err());
    let corners = patch_corners(0.0, 0.0, p.patch as f64);
    let (mut e_plain, mut e_avg, mut e_inv) = (0.0, 0.0, 0.0);
    let n = 24;
    for i in 0..n {
        let pair = gen.sample(i).unwrap();
        let a = GrayImage::new(p.patch, p.patch, pair.a.clone()).unwrap();
        let b = GrayImage::new(p.patch, p.patch, pair.b.clone()).unwrap();
        let truth = a_to_b_from_offsets(&corners, &pair.offsets.map(|v| v as f64)).unwrap();
        let ep = plain.estimate(&a, &b).unwrap();
        assert_eq!(one.estimate(&a, &b).unwrap(), ep);
        let ea = avg.estimate(&a, &b).unwrap();
        e_plain += corner_error(&ep.a_to_b, &truth, p.patch, p.patch).unwrap() / n as f64;
        e_avg += corner_error(&ea.a_to_b, &truth, p.patch, p.patch).unwrap() / n as f64;
        e_inv += corner_error(&ea.a_to_b, &truth.inverse().unwrap(), p.patch, p.patch).unwrap() / n as f64;
    }
    println!("one pass {e_plain:.2} px, mean of 8 {e_avg:.2} px (to the inverse {e_inv:.2})");
    assert!(e_avg < 0.6 * e_inv, "mean of 8: {e_avg:.2} px from the truth, {e_inv:.2} from its inverse");
    assert!(e_avg < 1.15 * e_plain, "mean of 8 {e_avg:.2} px against one pass {e_plain:.2}");
}
