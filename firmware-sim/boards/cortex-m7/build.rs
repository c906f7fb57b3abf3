//! Checks the board profile before linking: the model and the pairs must fit the flash budget,
//! the planned arena plus heap, input scratch and stack the RAM budget; otherwise the build
//! fails saying by how much. Writes the arena size for `main.rs`, and the model (or a cascade's
//! stages, `HOMNET_FW_MODEL=s1:s2:...`) as one blob.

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
    // One model, or a cascade's stages separated by ':' (stage 1 first).
    let models: Vec<PathBuf> = match std::env::var("HOMNET_FW_MODEL") {
        Ok(v) => v.split(':').filter(|s| !s.is_empty()).map(PathBuf::from).collect(),
        // The bundled board cascade (what run-qemu.sh runs by default).
        Err(_) => ["board-regression", "board-regression-stage2", "board-regression-stage3"]
            .iter()
            .map(|s| dir.join(format!("../../../models/{s}.int8.safetensors")))
            .collect(),
    };
    let pairs = std::env::var("HOMNET_FW_PAIRS").map(PathBuf::from).unwrap_or(assets.join("pairs.bin"));
    for p in models.iter().chain([&pairs]) {
        println!("cargo:rerun-if-changed={}", p.display());
    }
    println!("cargo:rerun-if-env-changed=HOMNET_FW_MODEL");
    println!("cargo:rerun-if-env-changed=HOMNET_FW_PAIRS");
    println!("cargo:rerun-if-changed=memory.x");
    let read = |p: &PathBuf| {
        std::fs::read(p).unwrap_or_else(|e| panic!("cortex-m7 profile: cannot read {}: {e}", p.display()))
    };
    if models.is_empty() || models.len() > homnet_firmware_sim::MAX_STAGES {
        panic!(
            "cortex-m7 profile: HOMNET_FW_MODEL names {} files; 1 to {} are run",
            models.len(),
            homnet_firmware_sim::MAX_STAGES
        );
    }
    let m: Vec<Vec<u8>> = models.iter().map(read).collect();
    let q = read(&pairs);
    let refs: Vec<&[u8]> = m.iter().map(Vec::as_slice).collect();
    let arena = homnet_firmware_sim::cascade_arena_bytes(&refs).unwrap_or_else(|e| panic!("cortex-m7 profile: {e}"));
    let p = homnet_firmware_sim::model_input_side(&m[0]).expect("checked above");
    let input = 2 * p * p * 4;
    // A cascade keeps patch A as values in [0, 1] beside the input (stages 2 on warp it).
    let patch = if m.len() > 1 { p * p * 4 } else { 0 };
    let model_bytes: usize = m.iter().map(Vec::len).sum();
    let flash = model_bytes + q.len() + CODE;
    let ram = arena + input + patch + HEAP + STACK;
    if flash > FLASH {
        panic!(
            "cortex-m7 profile: the model{} ({model_bytes} bytes) and pairs ({} bytes) plus {CODE} bytes for code need {flash} bytes of flash; the board has {FLASH} ({} too many).",
            if m.len() > 1 { "s" } else { "" },
            q.len(),
            flash - FLASH
        );
    }
    if ram > RAM {
        panic!(
            "cortex-m7 profile: the arena ({arena} bytes), input ({input}), patch ({patch}), heap ({HEAP}) and stack ({STACK}) need {ram} bytes of RAM; the board has {RAM} ({} too many).",
            ram - RAM
        );
    }
    // The stages in one blob: u32 count, u32 length per stage, then each stage from an offset
    // that is a multiple of 8.
    let mut blob = Vec::new();
    blob.extend((m.len() as u32).to_le_bytes());
    for s in &m {
        blob.extend((s.len() as u32).to_le_bytes());
    }
    for s in &m {
        while blob.len() % 8 != 0 {
            blob.push(0);
        }
        blob.extend(s);
    }
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    std::fs::write(out.join("models.bin"), &blob).unwrap();
    std::fs::write(
        out.join("budget.rs"),
        format!(
            "pub const ARENA_BYTES: usize = {arena};\npub const INPUT_FLOATS: usize = {};\npub const PATCH_FLOATS: usize = {};\npub const HEAP_BYTES: usize = {HEAP};\npub const FLASH_USED: usize = {};\npub const RAM_PLANNED: usize = {ram};\n",
            input / 4,
            patch / 4,
            model_bytes + q.len()
        ),
    )
    .unwrap();
    std::fs::copy(dir.join("memory.x"), out.join("memory.x")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rustc-env=HOMNET_PAIRS={}", pairs.display());
}
