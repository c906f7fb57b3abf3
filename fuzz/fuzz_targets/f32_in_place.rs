//! The f32 in-place loader on arbitrary bytes (as given, and resealed with a matching checksum):
//! `F32Layers::from_bytes_into` (what boards and `homnet_f32_model_load` use) and the full reader
//! `F32Model::from_weights_file` agree on every file (both accept it, with the same network, or
//! both refuse it); on a small network that loads, the two give the same output bits in the
//! exact mode; the storage size the ABI asks for is enough; `homnet_f32_model_load` returns a
//! status, never panics, and a model it loads estimates through `homnet_estimate` with finite
//! results.
#![no_main]

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::f32::{forward, forward_layers, storage_floats, F32Layers, F32Model};
use homnet_core::infer::{Kernels, Plan, Precision};
use homnet_ffi::{
    homnet_arena_bytes, homnet_estimate, homnet_f32_model_load, homnet_f32_storage_bytes, homnet_model,
    homnet_status, HOMNET_MODEL_WORDS,
};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    check(data);
    let mut sealed = data.to_vec();
    if homnet_core::format::checksum::reseal(&mut sealed).is_ok() {
        check(&sealed);
    }
});

fn small(cfg: &homnet_core::model::NetConfig) -> bool {
    cfg.input <= 64 && cfg.convs.iter().all(|&c| c <= 64) && cfg.fc <= 256 && cfg.outputs <= 64
}

fn check(data: &[u8]) {
    let full = SafeTensors::parse(data).ok().and_then(|f| F32Model::from_weights_file(&f).ok());
    let size = F32Layers::storage_floats_for(data).ok();
    if let Some(m) = &full {
        assert_eq!(size, Some(storage_floats(&m.config)), "the full reader loads what the size query refuses");
    }
    let Some(n) = size else { return };
    if n > 4 << 20 {
        return;
    }
    let mut storage = vec![f32::NAN; n];
    let light = F32Layers::from_bytes_into(data, &mut storage).ok();
    assert_eq!(
        full.as_ref().map(|m| m.config),
        light.as_ref().map(|m| m.config),
        "the full and the in-place f32 readers disagree"
    );
    // Too little storage is refused, never overrun.
    if n > 0 {
        let mut short = vec![0.0f32; n - 1];
        assert!(F32Layers::from_bytes_into(data, &mut short).is_err(), "loaded into too little storage");
    }
    let (Some(m), Some(l)) = (&full, &light) else { return };
    if !small(&m.config) {
        return;
    }
    let plan = Plan::new(&m.config, Precision::F32).unwrap();
    let mut arena = vec![0u8; plan.arena_bytes];
    let p = m.config.input;
    let x: Vec<f32> = (0..2 * p * p).map(|i| ((i * 37 % 255) as f32 / 127.5) - 1.0).collect();
    let (mut a, mut b) = (vec![0.0f32; m.config.outputs], vec![0.0f32; m.config.outputs]);
    let ra = forward(m, &plan, &x, &mut arena, &mut a, None, Kernels::Fast);
    let rb = forward_layers(l, &plan, &x, &mut arena, &mut b, Kernels::Fast);
    assert_eq!(ra.is_ok(), rb.is_ok());
    if ra.is_ok() {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b), "the in-place model computes other bits");
    }
    // The C ABI on the same bytes.
    let mut need = 0usize;
    // SAFETY: valid buffers.
    assert_eq!(unsafe { homnet_f32_storage_bytes(data.as_ptr(), data.len(), &mut need) }, homnet_status::Ok);
    let mut bytes = vec![0u8; need];
    let mut h = Box::new(homnet_model { opaque: [0; HOMNET_MODEL_WORDS] });
    // SAFETY: valid buffers of the sizes given; both outlive the handle.
    let s = unsafe { homnet_f32_model_load(data.as_ptr(), data.len(), bytes.as_mut_ptr(), need, &mut *h) };
    if s != homnet_status::Ok {
        return;
    }
    let mut arena_need = 0;
    // SAFETY: a loaded handle and a valid output.
    assert_eq!(unsafe { homnet_arena_bytes(&*h, &mut arena_need) }, homnet_status::Ok);
    let mut arena = vec![0u8; arena_need];
    let img = vec![77u8; p * p];
    let stages = [&*h as *const homnet_model];
    let mut out = homnet_ffi::homnet_estimate { offsets: [0.0; 8], a_to_b: [0.0; 9] };
    // SAFETY: valid buffers of the sizes given.
    let s = unsafe {
        homnet_estimate(stages.as_ptr(), 1, img.as_ptr(), img.as_ptr(), p, arena.as_mut_ptr(), arena_need, &mut out)
    };
    // A loaded model estimates, or says its outputs make no homography (non-finite outputs of
    // a hostile file's weights, degenerate corners).
    assert!(matches!(s, homnet_status::Ok | homnet_status::Internal), "estimate status {s:?}");
    if s == homnet_status::Ok {
        assert!(out.offsets.iter().all(|v| v.is_finite()) && out.a_to_b.iter().all(|v| v.is_finite()));
    }
}
