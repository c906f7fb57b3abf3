//! The host side of the bit-for-bit check: the same `run` as the firmware, on the host's int8
//! engine (AVX2 kernels where available; they equal the portable ones exactly).
//!
//!     host-reference MODEL.int8.safetensors PAIRS.bin

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 {
        eprintln!("usage: host-reference MODEL.int8.safetensors PAIRS.bin");
        std::process::exit(2);
    }
    let read = |p: &str| {
        std::fs::read(p).unwrap_or_else(|e| {
            eprintln!("host-reference: {p}: {e}");
            std::process::exit(1)
        })
    };
    let (model, pairs) = (read(&args[1]), read(&args[2]));
    let bytes = homnet_firmware_sim::arena_bytes(&model).unwrap_or_else(|e| {
        eprintln!("host-reference: {e}");
        std::process::exit(1)
    });
    let mut arena = vec![0u8; bytes];
    let mut input = vec![0.0f32; 2 * 256 * 256];
    let r = homnet_firmware_sim::run(
        &model,
        &pairs,
        &mut arena,
        &mut input,
        &mut |l| println!("{l}"),
        None,
        homnet_firmware_sim::Load::Full,
    );
    if let Err(e) = r {
        eprintln!("host-reference: {e}");
        std::process::exit(1);
    }
}
