//! Checks the board profile before linking: the model and the pairs must fit the flash budget,
//! the planned arena plus heap, input scratch and stack the RAM budget; otherwise the build
//! fails saying by how much. Writes the arena size for `main.rs`.

use std::path::PathBuf;

const FLASH: usize = 2048 * 1024;
const RAM: usize = 1024 * 1024;
/// Room kept for code and constants in flash, and for the stack in RAM (the profile has no
/// heap: the model is read in place).
const CODE: usize = 128 * 1024;
const HEAP: usize = 0;
const STACK: usize = 32 * 1024;

fn main() {
    let dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    let assets = dir.join("../../assets");
    let model = std::env::var("HOMNET_FW_MODEL")
        .map(PathBuf::from)
        .unwrap_or(dir.join("../../../models/compact-regression.int8.safetensors"));
    let pairs = std::env::var("HOMNET_FW_PAIRS").map(PathBuf::from).unwrap_or(assets.join("pairs.bin"));
    for p in [&model, &pairs] {
        println!("cargo:rerun-if-changed={}", p.display());
    }
    println!("cargo:rerun-if-env-changed=HOMNET_FW_MODEL");
    println!("cargo:rerun-if-env-changed=HOMNET_FW_PAIRS");
    println!("cargo:rerun-if-changed=memory.x");
    let read = |p: &PathBuf| {
        std::fs::read(p).unwrap_or_else(|e| panic!("cortex-m7 profile: cannot read {}: {e}", p.display()))
    };
    let (m, q) = (read(&model), read(&pairs));
    let arena =
        homnet_firmware_sim::arena_bytes(&m).unwrap_or_else(|e| panic!("cortex-m7 profile: {}: {e}", model.display()));
    let p = homnet_firmware_sim::model_input_side(&m).expect("checked above");
    let input = 2 * p * p * 4;
    let flash = m.len() + q.len() + CODE;
    let ram = arena + input + HEAP + STACK;
    if flash > FLASH {
        panic!(
            "cortex-m7 profile: the model ({} bytes) and pairs ({} bytes) plus {CODE} bytes for code need {flash} bytes of flash; the board has {FLASH} ({} too many). Use the compact preset.",
            m.len(),
            q.len(),
            flash - FLASH
        );
    }
    if ram > RAM {
        panic!(
            "cortex-m7 profile: the arena ({arena} bytes), input ({input}), heap ({HEAP}) and stack ({STACK}) need {ram} bytes of RAM; the board has {RAM} ({} too many).",
            ram - RAM
        );
    }
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    std::fs::write(
        out.join("budget.rs"),
        format!(
            "pub const ARENA_BYTES: usize = {arena};\npub const INPUT_FLOATS: usize = {};\npub const HEAP_BYTES: usize = {HEAP};\npub const FLASH_USED: usize = {};\npub const RAM_PLANNED: usize = {ram};\n",
            input / 4,
            m.len() + q.len()
        ),
    )
    .unwrap();
    std::fs::copy(dir.join("memory.x"), out.join("memory.x")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-env=HOMNET_MODEL={}", model.display());
    println!("cargo:rustc-env=HOMNET_PAIRS={}", pairs.display());
}
