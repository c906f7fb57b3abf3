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

#[test]
fn bundled_regression_models_beat_the_identity_and_int8_tracks_f32() {
    let dir = tempfile::tempdir().unwrap();
    let ds = small_test_set(dir.path());
    let identity = eval::identity(&ds).unwrap().mace;
    let mut f32_model = eval::load_model(&repo().join("models/compact-regression.safetensors")).unwrap();
    let mut int8_model = eval::load_model(&repo().join("models/compact-regression.int8.safetensors")).unwrap();
    let f = eval::network(&mut f32_model, &ds, 0, &|_| {}).unwrap();
    let q = eval::network(&mut int8_model, &ds, 0, &|_| {}).unwrap();
    println!("identity {identity:.2} px, f32 {:.2} px, int8 {:.2} px", f.mace, q.mace);
    // 3.3x better than the identity on the 5,000-pair paper-test set (BSDS500); the CC0 images
    // are harder (2.4x measured here when this test was written).
    assert!(f.mace < identity / 2.0, "f32 {:.2} px against the identity's {identity:.2}", f.mace);
    assert!(q.mace < identity / 2.0, "int8 {:.2} px against the identity's {identity:.2}", q.mace);
    // Per pair, int8 and f32 estimates: their mean corner distance relative to the f32 error
    // (0.34% apart in MACE on the full set, 0.06% here; per pair they differ by about 2% of
    // the MACE here when this test was written).
    let gap = (q.mace - f.mace).abs() / f.mace;
    assert!(gap < 0.005, "int8 and f32 MACE {:.3} and {:.3} are {:.2}% apart", q.mace, f.mace, 100.0 * gap);
    let per_pair: f64 =
        f.errors.iter().zip(&q.errors).map(|(a, b)| (a - b).abs()).sum::<f64>() / (f.errors.len() as f64 * f.mace);
    println!(
        "int8 vs f32: MACE {:.3}% apart, per-pair error difference {:.2}% of the MACE",
        100.0 * gap,
        100.0 * per_pair
    );
    assert!(per_pair < 0.04, "per pair, int8 and f32 errors differ by {:.2}% of the MACE", 100.0 * per_pair);
}
