//! The host side of the bit-for-bit check: the same `run` as the firmware, on the host's int8
//! engine (AVX2 kernels where available; they equal the portable ones exactly).
//!
//!     host-reference MODEL.int8.safetensors PAIRS.bin
//!     host-reference STAGE1.int8.safetensors,STAGE2.int8.safetensors,... PAIRS.bin   (a cascade)

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 {
        eprintln!("usage: host-reference MODEL.int8.safetensors[,STAGE2.int8.safetensors,...] PAIRS.bin");
        std::process::exit(2);
    }
    let read = |p: &str| {
        std::fs::read(p).unwrap_or_else(|e| {
            eprintln!("host-reference: {p}: {e}");
            std::process::exit(1)
        })
    };
    let models: Vec<Vec<u8>> = args[1].split(',').map(read).collect();
    let pairs = read(&args[2]);
    let fail = |e: String| -> ! {
        eprintln!("host-reference: {e}");
        std::process::exit(1)
    };
    let mut input = vec![0.0f32; 2 * 256 * 256];
    let r = if models.len() == 1 {
        let bytes = homnet_firmware_sim::arena_bytes(&models[0]).unwrap_or_else(|e| fail(e));
        let mut arena = vec![0u8; bytes];
        homnet_firmware_sim::run(
            &models[0],
            &pairs,
            &mut arena,
            &mut input,
            &mut |l| println!("{l}"),
            None,
            homnet_firmware_sim::Load::Full,
        )
    } else {
        let refs: Vec<&[u8]> = models.iter().map(Vec::as_slice).collect();
        let bytes = homnet_firmware_sim::cascade_arena_bytes(&refs).unwrap_or_else(|e| fail(e));
        let mut arena = vec![0u8; bytes];
        let mut a = vec![0.0f32; 256 * 256];
        homnet_firmware_sim::run_cascade(&refs, &pairs, &mut arena, &mut a, &mut input, &mut |l| println!("{l}"), None)
    };
    if let Err(e) = r {
        eprintln!("host-reference: {e}");
        std::process::exit(1);
    }
}
