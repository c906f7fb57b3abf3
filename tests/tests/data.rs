//! The data pipeline: image loading, the paper's pair generator (self-consistency, direction,
//! determinism), augmentations, data-set files, and bad input.

use homnet_core::geometry::{b_to_a_from_offsets, patch_corners, warp::sample_bilinear};
use homnet_train::data::augment::Augment;
use homnet_train::data::dataset::{read_dataset, write_dataset};
use homnet_train::data::{load_dir, load_image, scan_dir, GrayImage, PairGenerator, Preset};
use homnet_train::Error;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

fn bundled() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0")
}

fn train_images() -> Arc<Vec<GrayImage>> {
    let (imgs, report) = load_dir(&[bundled()], 320, 240).unwrap();
    assert_eq!(report.loaded.len(), 8, "the 8 bundled CC0 images");
    assert!(report.skipped.is_empty());
    Arc::new(imgs)
}

/// Warping patch A by the label's homography reproduces patch B wherever the sample lands at
/// least one pixel inside A. Both sides are the same bilinear interpolation of the same source
/// pixels (A's pixels are the image's pixels), so they agree to f32 rounding: the bound 1e-5
/// (in [0, 1] units, 1/400 of a gray level) leaves room only for rounding.
/// Mean |A warped by the label's homography - B| over the pixels whose sample lands at least
/// one pixel inside A, and their count, over pairs 0..n.
fn label_consistency(gen: &PairGenerator, n: u64) -> (f64, usize) {
    let p = 128usize;
    let local = patch_corners(0.0, 0.0, p as f64);
    let (mut total, mut count) = (0.0f64, 0usize);
    for i in 0..n {
        let pair = gen.sample(i).unwrap();
        let d = pair.offsets.map(|v| v as f64);
        let h = b_to_a_from_offsets(&local, &d).unwrap();
        for v in 0..p {
            for u in 0..p {
                let s = h.apply([u as f64, v as f64]).unwrap();
                if s[0] < 1.0 || s[1] < 1.0 || s[0] > p as f64 - 2.0 || s[1] > p as f64 - 2.0 {
                    continue;
                }
                let from_a = sample_bilinear(&pair.a, p, p, s[0], s[1]);
                total += (from_a - pair.b[v * p + u]).abs() as f64;
                count += 1;
            }
        }
    }
    (total / count as f64, count)
}

/// Warping patch A by the label's homography reproduces patch B wherever the sample lands at
/// least one pixel inside A. Both sides are the same bilinear interpolation of the same source
/// pixels (A's pixels are the image's pixels), so they agree to f32 rounding: the bound 1e-5
/// (in [0, 1] units, 1/400 of a gray level) leaves room only for rounding.
#[test]
fn generator_is_self_consistent_and_label_direction_is_b_to_a() {
    let gen = PairGenerator::new(train_images(), Preset::PAPER_TRAIN, 7, Augment::default()).unwrap();
    for i in 0..40 {
        let pair = gen.sample(i).unwrap();
        // Patch A is the source image cropped at its corners.
        assert!(pair.offsets.iter().all(|o| o.abs() <= 32.0));
        let [x, y] = pair.corners[0];
        assert!(x >= 33.0 && y >= 33.0 && x + 128.0 + 33.0 <= 320.0 && y + 128.0 + 33.0 <= 240.0, "{:?}", pair.corners);
    }
    let (mad, count) = label_consistency(&gen, 40);
    println!("self-consistency: mean |A warped - B| = {mad:e} over {count} pixels");
    assert!(count > 40 * 128 * 128 / 3 && mad < 1e-5, "mean abs diff {mad}");
}

/// With the symmetry augmentation each pair is one of the eight flips/transposes of the plain
/// pair (both patches alike), all eight occur, and the conjugated label still maps A onto B as
/// exactly as the plain one does.
#[test]
fn symmetry_augmented_pairs_keep_their_labels_true() {
    use homnet_train::symmetry::Variant;
    let imgs = train_images();
    let plain = PairGenerator::new(imgs.clone(), Preset::PAPER_TRAIN, 7, Augment::default()).unwrap();
    let aug = plain.clone().with_symmetry_augment(true);
    let variants = Variant::first(8).unwrap();
    let mut seen = [0usize; 8];
    for i in 0..64 {
        let (p0, p1) = (plain.sample(i).unwrap(), aug.sample(i).unwrap());
        let hits: Vec<usize> = (0..8)
            .filter(|&k| {
                let (mut ta, mut tb) = (Vec::new(), Vec::new());
                variants[k].transform_patch(&p0.a, 128, &mut ta);
                variants[k].transform_patch(&p0.b, 128, &mut tb);
                ta == p1.a && tb == p1.b
            })
            .collect();
        assert_eq!(hits.len(), 1, "pair {i}: matches variants {hits:?}");
        seen[hits[0]] += 1;
        assert_eq!(p1, aug.sample(i).unwrap(), "a pure function of (seed, index)");
    }
    assert!(seen.iter().all(|&n| n > 0), "variants drawn: {seen:?}");
    let (mad, count) = label_consistency(&aug, 40);
    println!("symmetry-augmented self-consistency: mean |A warped - B| = {mad:e} over {count} pixels");
    assert!(count > 40 * 128 * 128 / 3 && mad < 1e-5, "mean abs diff {mad}");
}

#[test]
fn pairs_are_a_pure_function_of_seed_and_index() {
    let imgs = train_images();
    let gen = PairGenerator::new(imgs.clone(), Preset::PAPER_TRAIN, 11, Augment::default()).unwrap();
    let one = |threads| {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| gen.batch(100, 16).unwrap())
    };
    let (b1, b2) = (one(1), one(2));
    assert_eq!(b1, b2);
    assert_eq!(b1[5], gen.sample(105).unwrap());
    let other = PairGenerator::new(imgs, Preset::PAPER_TRAIN, 12, Augment::default()).unwrap();
    assert_ne!(other.sample(105).unwrap().offsets, b1[5].offsets);
}

#[test]
fn augmentations_are_seeded_bounded_and_off_by_default() {
    let imgs = train_images();
    let plain = PairGenerator::new(imgs.clone(), Preset::PAPER_TRAIN, 3, Augment::default()).unwrap();
    let aug =
        Augment { motion_blur: 9, noise: 0.05, brightness: 0.2, contrast: 0.3, occlusions: 3, ..Augment::default() };
    let g = PairGenerator::new(imgs.clone(), Preset::PAPER_TRAIN, 3, aug.clone()).unwrap();
    let (p0, p1) = (plain.sample(4).unwrap(), g.sample(4).unwrap());
    assert_eq!(p0.offsets, p1.offsets, "augmentation does not change the geometry");
    assert_ne!(p0.b, p1.b);
    assert_eq!(p1, g.sample(4).unwrap());
    assert!(p1.a.iter().chain(&p1.b).all(|v| (0.0..=1.0).contains(v)));
    let bad = Augment { noise: 2.0, ..Augment::default() };
    assert!(PairGenerator::new(imgs, Preset::PAPER_TRAIN, 3, bad).is_err());
}

#[test]
fn grayscale_is_bt601_luma() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("red.png");
    image::RgbImage::from_pixel(4, 3, image::Rgb([255, 0, 0])).save(&path).unwrap();
    let g = load_image(&path).unwrap();
    assert_eq!((g.width, g.height), (4, 3));
    assert!(g.data.iter().all(|&v| (v - 0.299).abs() < 1e-6), "{:?}", g.data);
    let path = dir.path().join("mix.ppm");
    image::RgbImage::from_pixel(2, 2, image::Rgb([10, 200, 50])).save(&path).unwrap();
    let g = load_image(&path).unwrap();
    assert!((g.data[0] - (0.299 * 10.0 + 0.587 * 200.0 + 0.114 * 50.0) / 255.0).abs() < 1e-6);
}

#[test]
fn data_set_round_trip_and_rejects_damaged_files() {
    let gen = PairGenerator::new(train_images(), Preset::PAPER_TRAIN, 5, Augment::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pairs.safetensors");
    let mut extra = BTreeMap::new();
    extra.insert("source_hash".to_string(), "abc".to_string());
    write_dataset(&path, &gen, 300, &extra, &|_| {}).unwrap();
    let ds = read_dataset(&path).unwrap();
    assert_eq!((ds.pairs, ds.patch), (300, 128));
    assert_eq!(ds.metadata["preset"], "paper-train");
    assert_eq!(ds.metadata["seed"], "5");
    assert_eq!(ds.metadata["source_hash"], "abc");
    for i in [0usize, 255, 256, 299] {
        let pair = gen.sample(i as u64).unwrap();
        assert_eq!(ds.offsets_of(i), pair.offsets);
        let (a, b) = ds.patches_of(i);
        assert!(a.iter().zip(&pair.a).all(|(&q, &v)| (q as f32 / 255.0 - v).abs() <= 0.5 / 255.0 + 1e-6));
        assert!(b.iter().zip(&pair.b).all(|(&q, &v)| (q as f32 / 255.0 - v).abs() <= 0.5 / 255.0 + 1e-6));
    }
    // No temporary file is left behind.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

    let bytes = std::fs::read(&path).unwrap();
    let damaged = |name: &str, data: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, data).unwrap();
        match read_dataset(&p) {
            Err(Error::Dataset { path, detail }) => {
                assert_eq!(path, p);
                detail
            }
            Err(other) => panic!("{name}: expected a data-set error, got {other}"),
            Ok(ds) => panic!("{name}: accepted ({} pairs)", ds.pairs),
        }
    };
    println!("truncated: {}", damaged("truncated.safetensors", &bytes[..bytes.len() - 100]));
    println!("empty: {}", damaged("empty.safetensors", &[]));
    let mut huge = bytes.clone();
    huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    assert!(damaged("huge-header.safetensors", &huge).contains("header length"));
    let text =
        String::from_utf8_lossy(&bytes[8..8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize]).to_string();
    // Another version, resealed so that the checksum matches: the version is what is refused.
    let at = text.find("crc32:").unwrap() + 6;
    let mut wrong_format = text.replace("homnet-pairs/2", "homnet-pairs/9");
    wrong_format.replace_range(at..at + 8, "00000000");
    let mut v = bytes[..8].to_vec();
    v.extend(wrong_format.as_bytes());
    v.extend(&bytes[8 + text.len()..]);
    homnet_core::format::checksum::seal(&mut v).unwrap();
    assert!(damaged("version.safetensors", &v).contains("homnet-pairs/9"));
    // The same edit without resealing: the checksum names the damage.
    let mut unsealed = v.clone();
    unsealed[8 + at] ^= 1;
    assert!(damaged("unsealed.safetensors", &unsealed).contains("checksum"));
    let mut flipped = bytes.clone();
    flipped[20] ^= 0x40;
    damaged("flipped.safetensors", &flipped);
}

#[test]
fn bad_input_gives_clear_errors() {
    let imgs = train_images();
    // rho too large for the image, patch larger than the image, folding perturbations.
    let e = PairGenerator::new(imgs.clone(), Preset { rho: 60.0, ..Preset::PAPER_TRAIN }, 0, Augment::default())
        .unwrap_err();
    assert!(e.to_string().contains("rho 60 is too large"), "{e}");
    let e = PairGenerator::new(imgs.clone(), Preset { patch: 300, ..Preset::PAPER_TRAIN }, 0, Augment::default())
        .unwrap_err();
    assert!(e.to_string().contains("patch size 300"), "{e}");
    let e = Preset { rho: 64.0, patch: 128, width: 1000, height: 1000, ..Preset::PAPER_TRAIN }.check().unwrap_err();
    assert!(e.to_string().contains("half the patch"), "{e}");
    let e = PairGenerator::new(imgs, Preset::PAPER_TEST, 0, Augment::default()).unwrap_err();
    assert!(e.to_string().contains("needs 640x480"), "{e}");
    assert!(Preset::by_name("paper-tset").unwrap_err().to_string().contains("unknown preset"));

    let dir = tempfile::tempdir().unwrap();
    let jpeg = std::fs::read(bundled().join("rocket.jpg")).unwrap();
    let truncated = dir.path().join("truncated.jpg");
    std::fs::write(&truncated, &jpeg[..jpeg.len() / 3]).unwrap();
    let zero = dir.path().join("zero.png");
    std::fs::write(&zero, b"").unwrap();
    let bomb = dir.path().join("bomb.pgm");
    std::fs::write(&bomb, b"P5\n100000 100000\n255\n\x00\x00").unwrap();
    let err = |r: homnet_train::Result<GrayImage>| match r {
        Ok(g) => panic!("expected an error, decoded a {}x{} image", g.width, g.height),
        Err(e) => e,
    };
    for (f, want) in [(&truncated, "truncated JPEG"), (&zero, "empty")] {
        let e = err(load_image(f));
        assert!(
            e.to_string().contains(f.file_name().unwrap().to_str().unwrap()) && e.to_string().contains(want),
            "{e}"
        );
    }
    let e = err(load_image(&bomb));
    assert!(matches!(e, Error::ImageTooLarge { .. }) && e.to_string().contains("100000x100000"), "{e}");
    // Named explicitly: an error naming the file. Inside a directory: skipped and reported.
    let e = match load_dir(std::slice::from_ref(&truncated), 320, 240) {
        Ok((imgs, _)) => panic!("expected an error, loaded {} images", imgs.len()),
        Err(e) => e,
    };
    assert!(e.to_string().contains("truncated.jpg"), "{e}");
    std::fs::copy(bundled().join("camera.png"), dir.path().join("good.png")).unwrap();
    let (imgs, report) = load_dir(&[dir.path().to_path_buf()], 320, 240).unwrap();
    assert_eq!(imgs.len(), 1);
    assert_eq!(report.skipped.len(), 3, "{:?}", report.skipped);
    // A directory with no images.
    let empty = tempfile::tempdir().unwrap();
    std::fs::write(empty.path().join("notes.txt"), b"no images here").unwrap();
    let e = match load_dir(&[empty.path().to_path_buf()], 320, 240) {
        Ok((imgs, _)) => panic!("expected an error, loaded {} images", imgs.len()),
        Err(e) => e,
    };
    assert!(matches!(e, Error::NoImages { .. }) && e.to_string().contains("no readable images"), "{e}");
    assert!(scan_dir(&empty.path().join("missing")).unwrap_err().to_string().contains("missing"));
}
