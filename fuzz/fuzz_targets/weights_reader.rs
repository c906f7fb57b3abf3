//! The weights readers on arbitrary bytes (as given, and resealed with a matching checksum): the no_std safetensors reader, the int8 model reader
//! and the f32 model reader give a validated model or an error, never a panic; a small int8
//! model that loads also runs (no out-of-bounds in the engine).
#![no_main]

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::f32::F32Model;
use homnet_core::infer::int8::{forward, Int8Model, Kernels};
use homnet_core::infer::{Plan, Precision};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    check(data);
    // Mutated files almost never keep a matching checksum; resealed, the readers behind the
    // check see them too.
    let mut sealed = data.to_vec();
    if homnet_core::format::checksum::reseal(&mut sealed).is_ok() {
        check(&sealed);
    }
});

fn check(data: &[u8]) {
    let Ok(file) = SafeTensors::parse(data) else { return };
    for t in &file.tensors {
        assert_eq!(t.bytes.len(), t.shape.iter().product::<usize>() * t.dtype.size());
    }
    let _ = F32Model::from_weights_file(&file);
    if let Ok(m) = Int8Model::from_file(&file) {
        let p = m.config.input;
        if p <= 64 && m.config.convs.iter().all(|&c| c <= 64) && m.config.fc <= 256 {
            let plan = Plan::new(&m.config, Precision::Int8).unwrap();
            let mut arena = vec![0u8; plan.arena_bytes];
            let input = vec![0.25f32; 2 * p * p];
            let mut out = vec![0.0f32; m.config.outputs];
            forward(&m, &plan, &input, &mut arena, &mut out, Kernels::Fast).unwrap();
        }
    }
}
