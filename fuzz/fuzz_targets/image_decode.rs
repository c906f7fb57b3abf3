//! Image decoding and the pair generator on arbitrary bytes and sizes.
#![no_main]

use homnet_train::data::{augment::Augment, decode_image, PairGenerator, Preset};
use libfuzzer_sys::fuzz_target;
use std::sync::Arc;

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    let (params, bytes) = data.split_at(4);
    let Ok(img) = decode_image(bytes, std::path::Path::new("fuzz.img")) else { return };
    let width = 8 + params[0] as usize;
    let height = 8 + params[1] as usize;
    let Ok(small) = img.resized(width, height) else { return };
    let preset = Preset { name: "fuzz", width, height, patch: 2 + params[2] as usize % 64, rho: (params[3] % 32) as f32, pairs: 0 };
    if let Ok(gen) = PairGenerator::new(Arc::new(vec![small]), preset, params[3] as u64, Augment::default()) {
        let pair = gen.sample(0).expect("a valid generator samples");
        assert!(pair.b.iter().all(|v| v.is_finite()));
    }
});
