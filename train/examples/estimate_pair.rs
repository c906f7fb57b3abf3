//! Estimate the homography between two images with the bundled int8 cascade, from Rust.
//!
//! ```sh
//! cargo run --release -p homnet-train --example estimate_pair              # a bundled image and a known warp of it
//! cargo run --release -p homnet-train --example estimate_pair -- A.png B.png
//! ```
//!
//! Run from a homnet checkout (or set HOMNET_HOME to one): the models are found as `homnet`
//! finds them.

use homnet_core::geometry::warp::warp_inverse_f32;
use homnet_core::geometry::Homography;
use homnet_train::data::{load_image, GrayImage};
use homnet_train::estimator::Estimator;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let stages: Vec<_> = ["", "-stage2", "-stage3"]
        .iter()
        .map(|s| homnet_train::bundled::find(&format!("models/compact-regression{s}.int8.safetensors")))
        .collect::<Result<_, _>>()?;
    let mut est = Estimator::load(&stages)?;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (a, b, truth) = match args.as_slice() {
        [a, b] => (load_image(a.as_ref())?, load_image(b.as_ref())?, None),
        [] => {
            // B = A seen through a known homography (a small perspective change).
            let a = load_image(&homnet_train::bundled::find("data/cc0")?.join("astronaut.png"))?.resized(320, 240)?;
            let a_to_b = Homography([1.05, 0.04, -9.0, -0.03, 0.98, 6.0, 0.0001, -0.00005, 1.0]);
            let mut data = vec![0.0f32; a.width * a.height];
            warp_inverse_f32(&a.data, a.width, a.height, &a_to_b.inverse()?, &mut data, a.width, a.height)?;
            let b = GrayImage::new(a.width, a.height, data)?;
            (a, b, Some(a_to_b))
        }
        _ => return Err("give two image files, or none for the built-in example".into()),
    };
    let e = est.estimate(&a, &b)?;
    println!("{}: H (A -> B) = {:?}", est.name(), e.a_to_b.0);
    println!("offsets at A's corners (label convention, px): {:?}", e.offsets);
    if let Some(t) = truth {
        let err = homnet_train::truth::corner_error(&e.a_to_b, &t, a.width, a.height)?;
        println!("corner error against the known homography: {err:.2} px");
    }
    Ok(())
}
