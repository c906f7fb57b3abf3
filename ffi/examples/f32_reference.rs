//! The f32 reference lines for `ffi/c-firmware/f32_host.c`: homnet-core's f32 engine (exact
//! mode, weights folded by `F32Model`) on the firmware pairs, one line per pair and number of
//! stages, every value as its bit pattern. `ffi/c-firmware/run.sh` compares the C program's
//! output with this one.
//!
//! `cargo run --release -p homnet-ffi --example f32_reference -- STAGE1 STAGE2 STAGE3 PAIRS`

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::cascade::{self, Stage, StageNet};
use homnet_core::infer::f32::F32Model;
use homnet_core::infer::{Kernels, Plan, Precision};
use homnet_core::model::heads::u8_to_unit;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() != 4 {
        return Err("usage: f32_reference STAGE1 STAGE2 STAGE3 PAIRS".into());
    }
    let files = args[..3].iter().map(std::fs::read).collect::<Result<Vec<_>, _>>()?;
    let parsed = files.iter().map(|f| SafeTensors::parse(f)).collect::<Result<Vec<_>, _>>()?;
    let models = parsed.iter().map(F32Model::from_weights_file).collect::<Result<Vec<_>, _>>()?;
    let stages = models
        .iter()
        .zip(&parsed)
        .map(|(m, f)| Stage::from_metadata(StageNet::F32(m), &|k| f.meta(k)))
        .collect::<Result<Vec<_>, _>>()?;
    let side = models[0].config.input;
    let plan = Plan::new(&models[0].config, Precision::F32)?;
    let mut arena = vec![0u8; plan.arena_bytes];
    let mut scratch = vec![0.0f32; cascade::scratch_floats(side)];
    let raw = std::fs::read(&args[3])?;
    let count = u32::from_le_bytes(raw[..4].try_into()?) as usize;
    let per = side * side;
    if raw.len() != 4 + count * 2 * per {
        return Err("the pairs file does not hold whole pairs of this side".into());
    }
    for i in 0..count {
        let p = &raw[4 + i * 2 * per..];
        let a: Vec<f32> = p[..per].iter().map(|&v| u8_to_unit(v)).collect();
        let b: Vec<f32> = p[per..2 * per].iter().map(|&v| u8_to_unit(v)).collect();
        for n in 1..=3 {
            let (d, h) = cascade::forward(
                &stages[..n],
                &plan,
                cascade::Pair::Unit { a: &a, b: &b },
                &mut scratch,
                &mut arena,
                Kernels::Fast,
            )?;
            let mut line = format!("pair {i} stages {n} offsets");
            d.iter().for_each(|v| line += &format!(" {:08x}", v.to_bits()));
            line += " h";
            h.0.iter().for_each(|v| line += &format!(" {:016x}", v.to_bits()));
            println!("{line}");
        }
    }
    Ok(())
}
