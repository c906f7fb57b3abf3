//! The default estimator through the C ABI: the same bits as homnet-train's `Aligner` on the
//! same pair (whatever the caller's row stride), close to the known truth, and every bad input
//! a status with a message.
#![cfg(feature = "aligner")]

use core::ffi::{c_char, CStr};
use homnet_core::geometry::{Homography, Point};
use homnet_ffi::aligner::*;
use homnet_ffi::*;
use homnet_train::align::Aligner;
use homnet_train::data::moved_pairs::warped;
use homnet_train::image_io::{load_image, GrayImage};
use std::ffi::CString;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A 320x240 bundled photograph and a copy moved by a known homography.
fn pair() -> &'static (GrayImage, GrayImage, Homography) {
    static PAIR: OnceLock<(GrayImage, GrayImage, Homography)> = OnceLock::new();
    PAIR.get_or_init(|| {
        let a = load_image(&root().join("data/cc0/astronaut.png")).unwrap().resized(320, 240).unwrap();
        let h = Homography::new([1.03, 0.04, 7.0, -0.03, 0.98, -5.0, 4e-5, -2e-5, 1.0]).unwrap();
        let b = warped(&a, &h).unwrap();
        (a, b, h)
    })
}

fn new_aligner(home: Option<&Path>) -> (homnet_status, *mut homnet_aligner, String) {
    let c = home.map(|h| CString::new(h.to_str().unwrap()).unwrap());
    let mut out: *mut homnet_aligner = core::ptr::dangling_mut();
    let mut msg = [0 as c_char; 200];
    // SAFETY: valid buffers.
    let s = unsafe {
        homnet_aligner_new(c.as_ref().map_or(core::ptr::null(), |c| c.as_ptr()), &mut out, msg.as_mut_ptr(), msg.len())
    };
    // SAFETY: always NUL-terminated.
    (s, out, unsafe { CStr::from_ptr(msg.as_ptr()) }.to_string_lossy().into_owned())
}

/// `img` as u8 rows `stride` bytes apart (the padding filled with a value the image never has
/// there, so reading it would show).
fn bytes(img: &GrayImage, stride: usize) -> Vec<u8> {
    let px = img.to_u8();
    let mut out = vec![0xA5u8; (img.height - 1) * stride + img.width];
    for y in 0..img.height {
        out[y * stride..y * stride + img.width].copy_from_slice(&px[y * img.width..(y + 1) * img.width]);
    }
    out
}

fn image(px: &[u8], width: usize, height: usize, stride: usize) -> homnet_image {
    homnet_image { pixels: px.as_ptr(), width, height, stride }
}

fn align(al: *const homnet_aligner, a: &homnet_image, b: &homnet_image) -> (homnet_status, homnet_alignment) {
    // SAFETY: zero is a valid homnet_alignment (all numbers and the route 0).
    let mut out: homnet_alignment = unsafe { core::mem::zeroed() };
    // SAFETY: valid handle and images.
    let s = unsafe { homnet_align(al, a, b, &mut out) };
    (s, out)
}

fn reason(out: &homnet_alignment) -> String {
    // SAFETY: always NUL-terminated.
    unsafe { CStr::from_ptr(out.reason.as_ptr()) }.to_string_lossy().into_owned()
}

fn mean_corner_error(est: &[f64; 9], truth: &Homography, w: f64, h: f64) -> f64 {
    let est = Homography::new(*est).unwrap();
    let corners = [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)];
    corners
        .iter()
        .map(|&(x, y)| {
            let p: Point = est.apply([x, y]).unwrap();
            let q = truth.apply([x, y]).unwrap();
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
        })
        .sum::<f64>()
        / 4.0
}

#[test]
fn the_c_call_gives_the_aligners_bits_at_any_stride_and_finds_the_truth() {
    let (a, b, truth) = pair();
    let (s, al, msg) = new_aligner(Some(&root()));
    assert_eq!(s, homnet_status::Ok, "{msg}");
    assert!(!al.is_null());
    let rust = Aligner::bundled_at(&root()).unwrap().estimate(a, b).unwrap();
    for stride in [a.width, a.width + 13] {
        let (pa, pb) = (bytes(a, stride), bytes(b, stride));
        let (s, out) = align(al, &image(&pa, a.width, a.height, stride), &image(&pb, b.width, b.height, stride));
        assert_eq!(s, homnet_status::Ok, "{}", reason(&out));
        assert_eq!(out.a_to_b, rust.a_to_b.0, "stride {stride}");
        assert_eq!(out.trusted, rust.trusted as i32);
        assert_eq!(reason(&out), rust.reason);
        assert_eq!(out.inliers as usize, rust.classical.as_ref().map_or(0, |c| c.inliers));
        assert!(out.correlation > 0.5 && out.overlap > 0.5, "{} {}", out.correlation, out.overlap);
        let e = mean_corner_error(&out.a_to_b, truth, a.width as f64, a.height as f64);
        assert!(e < 1.0, "mean corner error {e} px");
        assert_eq!(out.trusted, 1, "{}", reason(&out));
    }
    // SAFETY: made above, used no more.
    unsafe { homnet_aligner_free(al) };
}

#[test]
fn missing_model_files_are_named() {
    let nowhere = std::env::temp_dir().join("homnet-no-models-here");
    let (s, al, msg) = new_aligner(Some(&nowhere));
    assert_eq!(s, homnet_status::ModelFile);
    assert!(al.is_null());
    assert!(msg.contains("homnet-no-models-here") && msg.contains("models/"), "{msg}");
    let mut msg = [0 as c_char; 16];
    // SAFETY: a NULL `out` is refused before anything else is read.
    let s = unsafe { homnet_aligner_new(core::ptr::null(), core::ptr::null_mut(), msg.as_mut_ptr(), msg.len()) };
    assert_eq!(s, homnet_status::NullPointer);
    // SAFETY: NUL-terminated within the 16 bytes.
    let m = unsafe { CStr::from_ptr(msg.as_ptr()) }.to_str().unwrap().to_string();
    assert_eq!(m.len(), 15, "cut to the buffer: {m:?}");
}

#[test]
fn bad_images_are_refused_with_a_reason() {
    let (s, al, msg) = new_aligner(Some(&root()));
    assert_eq!(s, homnet_status::Ok, "{msg}");
    let px = vec![128u8; 64 * 64];
    let good = image(&px, 64, 64, 64);
    let cases: [(homnet_image, &str); 4] = [
        (homnet_image { pixels: core::ptr::null(), ..good }, "NULL"),
        (image(&px, 64, 64, 63), "stride"),
        (image(&px, 0, 64, 64), "0x64"),
        (image(&px, 20, 64, 64), "at least 32"),
    ];
    for (bad, says) in cases {
        for (a, b) in [(&bad, &good), (&good, &bad)] {
            let (s, out) = align(al, a, b);
            assert_eq!(s, homnet_status::Image, "{}", reason(&out));
            assert!(reason(&out).contains(says), "{:?} lacks {says}", reason(&out));
            assert_eq!(out.a_to_b, [0.0; 9]);
        }
    }
    let (s, out) = align(core::ptr::null(), &good, &good);
    assert_eq!(s, homnet_status::NullPointer);
    assert!(reason(&out).contains("NULL"));
    // A flat pair has no texture to align: whatever the estimate, it is not trusted.
    let (s, out) = align(al, &good, &good);
    if s == homnet_status::Ok {
        assert_eq!(out.trusted, 0);
        assert!(reason(&out).contains("flat"), "{}", reason(&out));
    } else {
        assert_eq!(s, homnet_status::NoEstimate, "{}", reason(&out));
    }
    // SAFETY: made above, used no more.
    unsafe { homnet_aligner_free(al) };
    // SAFETY: NULL is allowed.
    unsafe { homnet_aligner_free(core::ptr::null_mut()) };
}
