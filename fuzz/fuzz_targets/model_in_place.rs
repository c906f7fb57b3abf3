//! The allocation-free readers and the C ABI on arbitrary bytes (as given, and resealed with a
//! matching checksum): `format::scan` and `Int8Model::from_bytes` agree with the full reader on
//! every file (both accept it, with the same network, or both refuse it); `homnet_model_load`
//! returns a status, never panics, and loads only what an in-place reader (the plain presets'
//! or the mobile one's) accepts; a small model that loads also estimates through the ABI.
#![no_main]

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::format::scan::Header;
use homnet_core::infer::int8::Int8Model;
use homnet_core::infer::mobile_int8::MobileInt8Model;
use homnet_ffi::{homnet_arena_bytes, homnet_estimate, homnet_model, homnet_model_load, homnet_status, HOMNET_MODEL_WORDS};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    check(data);
    let mut sealed = data.to_vec();
    if homnet_core::format::checksum::reseal(&mut sealed).is_ok() {
        check(&sealed);
    }
});

fn check(data: &[u8]) {
    // The two header readers agree on what is a well-formed file.
    let full = SafeTensors::parse(data);
    let light = Header::parse(data);
    if let (Ok(f), Ok(h)) = (&full, &light) {
        for t in &f.tensors {
            let r = h.tensor(&t.name).unwrap().expect("a tensor the full reader found");
            assert_eq!((r.dtype, &*r.shape, r.bytes), (t.dtype, &t.shape[..], t.bytes));
        }
    }
    // The two int8 loaders agree.
    let a = full.as_ref().ok().and_then(|f| Int8Model::from_file(f).ok()).map(|m| m.config);
    let b = Int8Model::from_bytes(data).ok().map(|m| m.config);
    assert_eq!(a, b, "the full and the in-place int8 readers disagree");
    // The C ABI: a status, and an estimate for a small model that loads.
    let mut h = Box::new(homnet_model { opaque: [0; HOMNET_MODEL_WORDS] });
    // SAFETY: valid buffers; `data` outlives the handle (both end with this function).
    let s = unsafe { homnet_model_load(data.as_ptr(), data.len(), &mut *h) };
    if s != homnet_status::Ok {
        return;
    }
    let cfg = b
        .or_else(|| MobileInt8Model::from_bytes(data).ok().map(|m| m.config))
        .expect("the ABI loaded what both in-place readers refused");
    if cfg.input > 64 || cfg.convs.iter().any(|&c| c > 64) || cfg.fc > 256 {
        return;
    }
    let mut need = 0;
    // SAFETY: a loaded handle and a valid output.
    assert_eq!(unsafe { homnet_arena_bytes(&*h, &mut need) }, homnet_status::Ok);
    let mut arena = vec![0u8; need];
    let img = vec![77u8; cfg.input * cfg.input];
    let stages = [&*h as *const homnet_model];
    let mut out = homnet_ffi::homnet_estimate { offsets: [0.0; 8], a_to_b: [0.0; 9] };
    // SAFETY: valid buffers of the sizes given.
    let s = unsafe {
        homnet_estimate(stages.as_ptr(), 1, img.as_ptr(), img.as_ptr(), cfg.input, arena.as_mut_ptr(), need, &mut out)
    };
    assert_eq!(s, homnet_status::Ok, "a loaded model failed to estimate");
    assert!(out.offsets.iter().all(|v| v.is_finite()) && out.a_to_b.iter().all(|v| v.is_finite()));
}
