//! Every limit of `homnet_train::limits` tried once: the input just past it is refused with an
//! error naming the limit, before the memory it guards is allocated.

use homnet_train::limits;
use std::io::Write;
use std::path::Path;

fn sparse(path: &Path, len: u64) {
    std::fs::File::create(path).unwrap().set_len(len).unwrap();
}

fn png(path: &Path, w: u32, h: u32) {
    image::GrayImage::new(w, h).save(path).unwrap();
}

#[test]
fn image_limits() {
    let dir = tempfile::tempdir().unwrap();
    // Side: one pixel too wide (checked from the header).
    let wide = dir.path().join("wide.png");
    png(&wide, limits::MAX_IMAGE_SIDE + 1, 1);
    let e = homnet_train::data::load_image(&wide).unwrap_err().to_string();
    assert!(e.contains(&limits::MAX_IMAGE_SIDE.to_string()), "{e}");
    // Pixels: within the side limit, above the pixel count.
    let side = ((limits::MAX_IMAGE_PIXELS as f64).sqrt() as u32) + 1;
    let big = dir.path().join("big.png");
    png(&big, side, side);
    let e = homnet_train::data::load_image(&big).unwrap_err().to_string();
    assert!(e.contains(&limits::MAX_IMAGE_PIXELS.to_string()), "{e}");
    // File size: a sparse file one byte over (never read).
    let huge = dir.path().join("huge.png");
    sparse(&huge, limits::MAX_IMAGE_FILE_BYTES + 1);
    let e = homnet_train::data::load_image(&huge).unwrap_err().to_string();
    assert!(e.contains("above the limit"), "{e}");
}

#[test]
fn file_and_header_limits() {
    let dir = tempfile::tempdir().unwrap();
    // Data set and weights files: sparse files one byte over.
    let ds = dir.path().join("ds.safetensors");
    sparse(&ds, limits::MAX_DATASET_BYTES + 1);
    let e = homnet_train::data::dataset::read_dataset(&ds).unwrap_err().to_string();
    assert!(e.contains("above the limit"), "{e}");
    let w = dir.path().join("w.safetensors");
    sparse(&w, limits::MAX_WEIGHTS_BYTES + 1);
    let e = homnet_train::predict::load_model(&w).err().unwrap().to_string();
    assert!(e.contains("above the limit"), "{e}");
    let h = dir.path().join("H1to2p");
    std::fs::write(&h, " ".repeat(limits::MAX_HOMOGRAPHY_FILE_BYTES as usize + 1)).unwrap();
    let e = homnet_train::truth::read_homography(&h).unwrap_err().to_string();
    assert!(e.contains("above the limit"), "{e}");
    // Headers: a declared length one past the limit (std reader and the no_std reader).
    let hdr = dir.path().join("hdr.safetensors");
    let mut f = std::fs::File::create(&hdr).unwrap();
    f.write_all(&(limits::MAX_HEADER_BYTES + 1).to_le_bytes()).unwrap();
    drop(f);
    std::fs::OpenOptions::new().append(true).open(&hdr).unwrap().set_len(limits::MAX_HEADER_BYTES + 64).unwrap();
    let e = homnet_train::data::dataset::read_dataset(&hdr).unwrap_err().to_string();
    assert!(e.contains(&limits::MAX_HEADER_BYTES.to_string()), "{e}");
    let mut core_hdr = ((limits::MAX_CORE_HEADER_BYTES + 1) as u64).to_le_bytes().to_vec();
    core_hdr.resize(limits::MAX_CORE_HEADER_BYTES + 64, b' ');
    let e = homnet_core::format::safetensors::SafeTensors::parse(&core_hdr).unwrap_err().to_string();
    assert!(e.contains(&limits::MAX_CORE_HEADER_BYTES.to_string()), "{e}");
    // Tensor count of the no_std reader.
    let mut json = String::from("{");
    for i in 0..=limits::MAX_CORE_TENSORS {
        json.push_str(&format!("\"t{i}\":{{\"dtype\":\"U8\",\"shape\":[0],\"data_offsets\":[0,0]}},"));
    }
    json.pop();
    json.push('}');
    let mut bytes = (json.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(json.as_bytes());
    let e = match homnet_core::format::safetensors::SafeTensors::parse(&bytes) {
        Ok(f) => panic!("{} tensors accepted", f.tensors.len()),
        Err(e) => e.to_string(),
    };
    assert!(e.contains(&limits::MAX_CORE_TENSORS.to_string()), "{e}");
}

#[test]
fn size_limits() {
    // Tensor elements.
    let e = homnet_core::Tensor::zeros(&[limits::MAX_TENSOR_ELEMENTS / 2 + 1, 2]).unwrap_err().to_string();
    assert!(e.contains(&limits::MAX_TENSOR_ELEMENTS.to_string()), "{e}");
    // Pairs per data set.
    let dir = tempfile::tempdir().unwrap();
    let cc0 = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/cc0");
    let preset = homnet_train::data::Preset::PAPER_TRAIN;
    let imgs = std::sync::Arc::new(homnet_train::data::load_dir(&[cc0], preset.width, preset.height).unwrap().0);
    let gen = homnet_train::data::PairGenerator::new(imgs, preset, 0, Default::default()).unwrap();
    let out = dir.path().join("x.safetensors");
    let e = homnet_train::data::dataset::write_dataset(&out, &gen, limits::MAX_PAIRS + 1, &Default::default(), &|_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains(&limits::MAX_PAIRS.to_string()), "{e}");
    assert!(!out.exists());
}
