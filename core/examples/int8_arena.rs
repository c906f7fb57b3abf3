//! The int8 engine as a firmware runs it: the model is a byte buffer (on a board, flash), the
//! weights are borrowed from it, and the forward pass works in one arena the caller owns and
//! sizes from the plan; it allocates nothing.
//!
//! ```sh
//! cargo run --release --example int8_arena                      # the bundled int8 stage 1 on the firmware's test pairs
//! cargo run --release --example int8_arena -- MODEL.int8.safetensors PAIRS.bin
//! ```
//!
//! PAIRS.bin: a `u32` little-endian count, then per pair A's and B's P x P u8 pixels
//! (`firmware-sim/assets/pairs.bin` is one). Each pair's offsets are printed in pixels of the
//! network input, from the fast kernels, and checked bit for bit against the reference kernels.

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::int8::{forward, Int8Model};
use homnet_core::infer::{Kernels, Plan, Precision};
use homnet_core::model::heads::{normalize_input, u8_to_unit};
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let repo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (model_path, pairs_path) = match args.as_slice() {
        [m, p] => (PathBuf::from(m), PathBuf::from(p)),
        [] => (repo.join("models/compact-regression.int8.safetensors"), repo.join("firmware-sim/assets/pairs.bin")),
        _ => return Err("usage: int8_arena [MODEL.int8.safetensors PAIRS.bin]".into()),
    };
    // 1. The model: bytes in memory, parsed and validated (checksum, format, every tensor's shape).
    let bytes = std::fs::read(&model_path).map_err(|e| format!("{}: {e}", model_path.display()))?;
    let file = SafeTensors::parse(&bytes)?;
    let model = Int8Model::from_file(&file)?;
    let scale: f32 = file.meta("target_scale").and_then(|s| s.parse().ok()).unwrap_or(1.0);
    // 2. The plan says how many arena bytes the forward pass needs; the caller provides them.
    let plan = Plan::new(&model.config, Precision::Int8)?;
    let mut arena = vec![0u8; plan.arena_bytes];
    let name = model_path.file_name().unwrap_or_default().to_string_lossy();
    println!(
        "{name}: {} conv layers, input {} px, arena {} bytes",
        model.convs.len(),
        model.config.input,
        plan.arena_bytes
    );

    let pairs = std::fs::read(&pairs_path).map_err(|e| format!("{}: {e}", pairs_path.display()))?;
    let p = model.config.input;
    let per = 2 * p * p;
    let count = pairs.get(..4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as usize).unwrap_or(0);
    if pairs.len() != 4 + count * per {
        return Err(format!(
            "{}: {} bytes, not a count and {count} pairs of {per} bytes",
            pairs_path.display(),
            pairs.len()
        )
        .into());
    }
    let mut input = vec![0.0f32; per];
    let (mut fast, mut reference) = ([0.0f32; 8], [0.0f32; 8]);
    for i in 0..count {
        // 3. The input: A then B, P x P each, normalised as in training.
        for (x, &px) in input.iter_mut().zip(&pairs[4 + i * per..4 + (i + 1) * per]) {
            *x = normalize_input(u8_to_unit(px));
        }
        // 4. One forward pass in the arena, on the fast kernels and on the reference ones.
        forward(&model, &plan, &input, &mut arena, &mut fast, Kernels::Fast)?;
        forward(&model, &plan, &input, &mut arena, &mut reference, Kernels::Reference)?;
        let same = fast.iter().zip(&reference).all(|(a, b)| a.to_bits() == b.to_bits());
        let shown: Vec<String> = fast.iter().map(|v| format!("{:7.2}", v * scale)).collect();
        println!(
            "pair {i}: offsets {} px ({})",
            shown.join(" "),
            if same { "fast = reference, bit for bit" } else { "FAST AND REFERENCE DIFFER" }
        );
        if !same {
            return Err(format!("pair {i}: the fast and reference kernels disagree").into());
        }
    }
    Ok(())
}
