//! The board profile: a Raspberry-Pi-Zero-2-class Cortex-A53 with 512 MB of RAM, everything
//! (code, model, arena, heap, stack) in RAM. Fails saying by how much if it does not fit.

use std::path::PathBuf;

const RAM: usize = 512 * 1024 * 1024;
const HEAP: usize = 4 * 1024 * 1024; // the model tables and the Winograd-transformed weights (2.2 MB for paper)
const STACK: usize = 1024 * 1024;
const CODE: usize = 1024 * 1024;

fn main() {
    let dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    let assets = dir.join("../../assets/generated");
    let model = std::env::var("HOMNET_FW_MODEL").map(PathBuf::from).unwrap_or(assets.join("paper.int8.safetensors"));
    let pairs = std::env::var("HOMNET_FW_PAIRS").map(PathBuf::from).unwrap_or(dir.join("../../assets/pairs.bin"));
    for p in [&model, &pairs] {
        println!("cargo:rerun-if-changed={}", p.display());
    }
    println!("cargo:rerun-if-env-changed=HOMNET_FW_MODEL");
    println!("cargo:rerun-if-env-changed=HOMNET_FW_PAIRS");
    println!("cargo:rerun-if-changed=link.ld");
    let read = |p: &PathBuf| {
        std::fs::read(p)
            .unwrap_or_else(|e| panic!("cortex-a53 profile: cannot read {}: {e} (run-qemu.sh makes it)", p.display()))
    };
    let (m, q) = (read(&model), read(&pairs));
    let arena =
        homnet_firmware_sim::arena_bytes(&m).unwrap_or_else(|e| panic!("cortex-a53 profile: {}: {e}", model.display()));
    let p = homnet_firmware_sim::model_input_side(&m).expect("checked above");
    let input = 2 * p * p * 4;
    let total = m.len() + q.len() + CODE + arena + input + HEAP + STACK;
    if total > RAM {
        panic!(
            "cortex-a53 profile: model, pairs, code, arena ({arena}), input, heap and stack need {total} bytes; the board has {RAM}"
        );
    }
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    std::fs::write(
        out.join("budget.rs"),
        format!(
            "pub const ARENA_BYTES: usize = {arena};\npub const INPUT_FLOATS: usize = {};\npub const HEAP_BYTES: usize = {HEAP};\n",
            input / 4
        ),
    )
    .unwrap();
    std::fs::copy(dir.join("link.ld"), out.join("link.ld")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-env=HOMNET_MODEL={}", model.display());
    println!("cargo:rustc-env=HOMNET_PAIRS={}", pairs.display());
}
