//! Corrupt files: every homnet file carries a CRC-32 of its bytes (`format::checksum`), so a
//! flipped bit anywhere — tensor data or header — is refused with an error, by each reader:
//! f32 weights (std reader and the no_std engine reader), int8 models, data sets. Truncation
//! and wrong versions are refused too. Version-1 files (before the checksum) are still read.

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::f32::F32Model;
use homnet_core::infer::int8::Int8Model;
use homnet_core::model::config::Widths;
use homnet_core::model::NetConfig;
use homnet_core::quant::quantize::{calibrate, quantize};
use homnet_core::Rng;
use homnet_train::checkpoint::{read_tensors, WEIGHTS_FORMAT};
use homnet_train::data::dataset::{read_dataset, write_dataset};
use std::path::{Path, PathBuf};

fn small() -> NetConfig {
    NetConfig {
        arch: homnet_core::model::config::Arch::Plain,
        input: 16,
        convs: Widths::of(&[4, 4]),
        pool_after: Widths::of(&[1]),
        fc: 8,
        outputs: 8,
        dropout: 0.5,
    }
}

/// Positions to flip: every byte of the first 600 (the header and the start of the data) and
/// 200 random bytes after, each at a random bit.
fn flips(len: usize, seed: u64) -> Vec<(usize, u8)> {
    let mut rng = Rng::new(seed);
    let mut v: Vec<(usize, u8)> = (0..len.min(600)).map(|i| (i, 1u8 << rng.below(8))).collect();
    for _ in 0..200 {
        v.push((rng.below(len as u64) as usize, 1u8 << rng.below(8)));
    }
    v
}

fn flipped(bytes: &[u8], (i, mask): (usize, u8)) -> Vec<u8> {
    let mut b = bytes.to_vec();
    b[i] ^= mask;
    b
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn flipped_bits_in_weights_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = homnet_train::bench::random_weights(&small(), 3).unwrap();
    let good = write(dir.path(), "w.safetensors", &bytes);
    assert!(read_tensors(&good, WEIGHTS_FORMAT).is_ok());
    assert!(SafeTensors::parse(&bytes).unwrap().checked);
    let mut checksum_errors = 0;
    for f in flips(bytes.len(), 1) {
        let b = flipped(&bytes, f);
        let p = write(dir.path(), "bad.safetensors", &b);
        let e = match read_tensors(&p, WEIGHTS_FORMAT) {
            Ok(_) => panic!("std reader accepted a flip at {f:?}"),
            Err(e) => e.to_string(),
        };
        checksum_errors += e.contains("checksum") as usize;
        // The no_std reader + engine loader refuse it too.
        let core = SafeTensors::parse(&b).and_then(|s| F32Model::from_weights_file(&s).map(|_| ()));
        assert!(core.is_err(), "core reader accepted a flip at {f:?}");
    }
    // Most flips are caught by the sum itself (the rest break the JSON first).
    assert!(checksum_errors > 400, "{checksum_errors} checksum errors");
    let e = read_tensors(&good, "homnet-weights/3").err().expect("a reader of version 3 refuses version 2").to_string();
    assert!(e.contains("homnet-weights/3"), "{e}");
}

#[test]
fn flipped_bits_in_int8_models_are_refused() {
    let bytes = homnet_train::bench::random_weights(&small(), 4).unwrap();
    let fm = F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let inputs = homnet_train::bench::synthetic_inputs(16, 3, 1);
    let q = quantize(&fm, &calibrate(&fm, &inputs).unwrap(), &[]).unwrap();
    assert!(Int8Model::from_file(&SafeTensors::parse(&q).unwrap()).is_ok());
    for f in flips(q.len(), 2) {
        let b = flipped(&q, f);
        let r = SafeTensors::parse(&b).and_then(|s| Int8Model::from_file(&s).map(|_| ()));
        assert!(r.is_err(), "int8 reader accepted a flip at {f:?}");
        assert!(Int8Model::from_bytes(&b).is_err(), "the allocation-free reader accepted a flip at {f:?}");
        // Resealed, the flip reaches the parsers behind the checksum: both readers agree.
        let mut resealed = b.clone();
        if homnet_core::format::checksum::reseal(&mut resealed).is_ok() {
            let full = SafeTensors::parse(&resealed).and_then(|s| Int8Model::from_file(&s).map(|m| m.config));
            let light = Int8Model::from_bytes(&resealed).map(|m| m.config);
            assert_eq!(
                full.is_ok(),
                light.is_ok(),
                "readers disagree on a resealed flip at {f:?}: {full:?} / {light:?}"
            );
            if let (Ok(a), Ok(b)) = (full, light) {
                assert_eq!(a, b);
            }
        }
    }
    // Every truncation.
    for n in (0..q.len()).step_by(7) {
        assert!(SafeTensors::parse(&q[..n]).and_then(|s| Int8Model::from_file(&s).map(|_| ())).is_err(), "cut at {n}");
        assert!(Int8Model::from_bytes(&q[..n]).is_err(), "cut at {n}");
    }
}

#[test]
fn flipped_bits_in_data_sets_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cc0 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0");
    let preset = homnet_train::data::Preset::PAPER_TRAIN;
    let imgs = std::sync::Arc::new(homnet_train::data::load_dir(&[cc0], preset.width, preset.height).unwrap().0);
    let gen = homnet_train::data::PairGenerator::new(imgs, preset, 0, Default::default()).unwrap();
    let good = dir.path().join("d.safetensors");
    write_dataset(&good, &gen, 3, &Default::default(), &|_| {}).unwrap();
    let ds = read_dataset(&good).unwrap();
    assert_eq!(ds.pairs, 3);
    let bytes = std::fs::read(&good).unwrap();
    let mut positions = flips(bytes.len(), 3);
    // The label tensors at the end of the file.
    positions.extend((bytes.len() - 64..bytes.len()).map(|i| (i, 0x10)));
    for f in positions {
        let p = write(dir.path(), "bad.safetensors", &flipped(&bytes, f));
        assert!(read_dataset(&p).is_err(), "data set reader accepted a flip at {f:?}");
    }
}

#[test]
fn version_1_files_are_still_read_unchecked() {
    let bytes = homnet_train::bench::random_weights(&small(), 5).unwrap();
    let fm = F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let q = quantize(&fm, &calibrate(&fm, &homnet_train::bench::synthetic_inputs(16, 2, 1)).unwrap(), &[]).unwrap();
    // Edit the header in place (same length): the checksum key renamed to an unknown one,
    // with the tag left at version 2 (refused) or set to version 1 (read, unchecked).
    let hl = u64::from_le_bytes(q[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&q[8..8 + hl]).unwrap();
    let edit = |h: String| {
        let mut b = q.clone();
        b[8..8 + hl].copy_from_slice(h.as_bytes());
        b
    };
    let unchecked_v2 = edit(header.replacen("\"checksum\"", "\"checksux\"", 1));
    let e = SafeTensors::parse(&unchecked_v2).and_then(|s| Int8Model::from_file(&s).map(|_| ())).unwrap_err();
    assert!(e.to_string().contains("requires a checksum"), "{e}");
    assert_eq!(
        Int8Model::from_bytes(&unchecked_v2).unwrap_err().kind,
        homnet_core::infer::int8::LoadErrorKind::Checksum
    );
    let v1 = edit(header.replacen("\"checksum\"", "\"checksux\"", 1).replacen("homnet-int8/2", "homnet-int8/1", 1));
    let f = SafeTensors::parse(&v1).unwrap();
    assert!(!f.checked);
    assert!(Int8Model::from_file(&f).is_ok(), "a version-1 file is read");
    assert!(Int8Model::from_bytes(&v1).is_ok(), "a version-1 file is read without allocating too");
}
