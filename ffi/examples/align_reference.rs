//! The reference lines for `ffi/c-firmware/align_host.c`: writes a test pair (a bundled CC0
//! photograph at 320x240 and a copy moved by a known homography) as binary PGM files into DIR,
//! then prints what homnet-train's `Aligner` says about them, in the C program's format (the
//! matrix as bit patterns). `ffi/c-firmware/run.sh` runs the C program on the same files and
//! compares.
//!
//! `cargo run --release -p homnet-ffi --example align_reference -- HOME DIR`

use homnet_core::geometry::Homography;
use homnet_train::align::Aligner;
use homnet_train::data::moved_pairs::warped;
use homnet_train::image_io::load_image;
use std::path::Path;

fn write_pgm(path: &Path, width: usize, height: usize, px: &[u8]) -> std::io::Result<()> {
    let mut bytes = format!("P5\n{width} {height}\n255\n").into_bytes();
    bytes.extend_from_slice(px);
    std::fs::write(path, bytes)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() != 2 {
        return Err("usage: align_reference HOME DIR".into());
    }
    let (home, dir) = (Path::new(&args[0]), Path::new(&args[1]));
    let a = load_image(&home.join("data/cc0/astronaut.png"))?.resized(320, 240)?;
    let truth = Homography::new([1.03, 0.04, 7.0, -0.03, 0.98, -5.0, 4e-5, -2e-5, 1.0])?;
    let b = warped(&a, &truth)?;
    // The estimator sees what the C program reads: the u8 pixels of the files.
    let (pa, pb) = (a.to_u8(), b.to_u8());
    write_pgm(&dir.join("a.pgm"), a.width, a.height, &pa)?;
    write_pgm(&dir.join("b.pgm"), b.width, b.height, &pb)?;
    let as_read =
        |px: &[u8], w, h| homnet_train::image_io::GrayImage::new(w, h, px.iter().map(|&v| v as f32 / 255.0).collect());
    let (ra, rb) = (as_read(&pa, a.width, a.height)?, as_read(&pb, b.width, b.height)?);
    let al = Aligner::bundled_at(home)?.estimate(&ra, &rb)?;
    println!("status HOMNET_STATUS_OK");
    println!("route {}", al.route.name());
    println!("trusted {}", al.trusted as i32);
    println!("matches {}", al.classical.as_ref().map_or(0, |c| c.matches));
    println!("inliers {}", al.classical.as_ref().map_or(0, |c| c.inliers));
    for (k, v) in al.a_to_b.0.iter().enumerate() {
        println!("h{k} {:016x}", v.to_bits());
    }
    println!("reason {}", al.reason);
    Ok(())
}
