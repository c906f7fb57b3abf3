//! The default estimator for two photographs from C (hosted builds only, the `aligner`
//! feature): homnet-train's real-pair [`Aligner`] (feature matches, the network cascade and the
//! real-pair refiner, with a verdict on whether the estimate can be trusted) behind a handle.
//!
//! Unlike the engine calls in the crate root this part allocates (the images at full
//! resolution, the feature lists) and reads the bundled model files from disk when the handle
//! is made; it uses the machine's cores. It keeps the root's other rules: no panics across the
//! boundary by design (every input is checked and every failure is a status with a message),
//! no global state (a handle holds its models; calls on one handle from several threads at once
//! are allowed: it is only read), and images in the caller's memory of any size, stride and
//! aspect.

use crate::homnet_status;
use core::ffi::{c_char, CStr};
use homnet_train::align::{Aligner, Route};
use homnet_train::estimator::GraySlice;
use std::path::Path;

/// Bytes of the message buffers in [`homnet_alignment`] (NUL included).
pub const HOMNET_MESSAGE_BYTES: usize = 256;

/// The default estimator's models and settings: made by [`homnet_aligner_new`], released by
/// [`homnet_aligner_free`]. Its contents are private.
pub struct homnet_aligner {
    aligner: Aligner,
}

// The handle is only read by `homnet_align`, so calls from several threads may share it.
const _: fn() = || {
    fn shared<T: Sync + Send>() {}
    shared::<homnet_aligner>();
};

/// An 8-bit grey image in the caller's memory: `height` rows of `width` bytes, rows `stride`
/// bytes apart (`stride >= width`).
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct homnet_image {
    /// The first row's first pixel.
    pub pixels: *const u8,
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Bytes from one row's start to the next's.
    pub stride: usize,
}

/// Which way the default estimator made its estimate.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum homnet_route {
    /// Feature matches and RANSAC alone.
    Features = 0,
    /// Feature matches and RANSAC, refined by the network at full resolution.
    FeaturesRefined = 1,
    /// The network cascade on the whole images.
    Cascade = 2,
    /// The network cascade, refined by the network.
    CascadeRefined = 3,
}

/// What the default estimator says about a pair.
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct homnet_alignment {
    /// The homography mapping A's pixels to B's, row-major, h33 = 1, in full-resolution pixels.
    pub a_to_b: [f64; 9],
    /// 1 when the estimate can be trusted, 0 when not (`reason` says why).
    pub trusted: i32,
    /// How the estimate was made.
    pub route: homnet_route,
    /// Normalised cross-correlation of gradient magnitudes of A warped by the estimate and B,
    /// -1..1: the score the estimate was chosen by.
    pub correlation: f64,
    /// Share of B that A covers under the estimate, 0..1.
    pub overlap: f64,
    /// Feature matches that passed the ratio test in the classical start (0: it found none).
    pub matches: u32,
    /// RANSAC's inliers among them.
    pub inliers: u32,
    /// Why the estimate is or is not trusted, NUL-terminated (cut at a character boundary to
    /// fit); on a failed call, what went wrong.
    pub reason: [c_char; HOMNET_MESSAGE_BYTES],
}

/// Copies `text` into `buf` (`len` bytes) NUL-terminated, cut at a UTF-8 character boundary
/// when it does not fit. Nothing is written when `buf` is NULL or `len` is 0.
///
/// # Safety
/// `buf` is NULL or points to `len` writable bytes.
unsafe fn write_message(buf: *mut c_char, len: usize, text: &str) {
    if buf.is_null() || len == 0 {
        return;
    }
    let mut n = text.len().min(len - 1);
    while !text.is_char_boundary(n) {
        n -= 1;
    }
    // SAFETY: n + 1 <= len bytes, the caller's promise.
    unsafe {
        core::ptr::copy_nonoverlapping(text.as_ptr(), buf as *mut u8, n);
        *buf.add(n) = 0;
    }
}

/// Makes the default estimator from the bundled model files of the homnet checkout (or a copy
/// of its `models/` directory) at `home`, a NUL-terminated UTF-8 path; with `home` NULL, from
/// `HOMNET_HOME` or else the current directory or the nearest parent holding them (as the
/// `homnet` program finds them). On success `*out` is the handle; on failure `*out` is NULL and
/// `message` (when not NULL) holds `message_len` bytes at most of why, NUL-terminated.
///
/// Statuses: `NULL_POINTER` (`out` is NULL), `MODEL_FILE` (a file is missing, unreadable or
/// not a homnet model, or `home` is not UTF-8; the message names the file).
///
/// # Safety
/// `home` is NULL or a NUL-terminated string; `out` points to a writable pointer; `message` is
/// NULL or points to `message_len` writable bytes.
#[no_mangle]
pub unsafe extern "C" fn homnet_aligner_new(
    home: *const c_char,
    out: *mut *mut homnet_aligner,
    message: *mut c_char,
    message_len: usize,
) -> homnet_status {
    if out.is_null() {
        // SAFETY: the caller's promise on message.
        unsafe { write_message(message, message_len, "the handle pointer `out` is NULL") };
        return homnet_status::NullPointer;
    }
    // SAFETY: checked non-null; writable by the caller's promise.
    unsafe { *out = core::ptr::null_mut() };
    let made = if home.is_null() {
        Aligner::bundled()
    } else {
        // SAFETY: the caller promises a NUL-terminated string.
        match unsafe { CStr::from_ptr(home) }.to_str() {
            Ok(h) => Aligner::bundled_at(Path::new(h)),
            Err(_) => {
                // SAFETY: as above.
                unsafe { write_message(message, message_len, "the path `home` is not UTF-8") };
                return homnet_status::ModelFile;
            }
        }
    };
    match made {
        Ok(aligner) => {
            // SAFETY: checked non-null above.
            unsafe { *out = Box::into_raw(Box::new(homnet_aligner { aligner })) };
            // SAFETY: the caller's promise on message.
            unsafe { write_message(message, message_len, "") };
            homnet_status::Ok
        }
        Err(e) => {
            // SAFETY: the caller's promise on message.
            unsafe { write_message(message, message_len, &e.to_string()) };
            homnet_status::ModelFile
        }
    }
}

/// Releases a handle made by [`homnet_aligner_new`] (NULL: nothing happens). The handle must
/// not be used after.
///
/// # Safety
/// `aligner` is NULL or a handle from `homnet_aligner_new` not yet released, which no other
/// call is using.
#[no_mangle]
pub unsafe extern "C" fn homnet_aligner_free(aligner: *mut homnet_aligner) {
    if !aligner.is_null() {
        // SAFETY: made by Box::into_raw in homnet_aligner_new and not yet released.
        drop(unsafe { Box::from_raw(aligner) });
    }
}

/// The caller's image as a slice description, or why it cannot be one.
///
/// # Safety
/// `img.pixels` is NULL or points to `(height - 1) * stride + width` readable bytes.
unsafe fn slice_of<'a>(which: &str, img: &homnet_image) -> Result<GraySlice<'a>, String> {
    if img.pixels.is_null() {
        return Err(format!("image {which}'s pixels are NULL"));
    }
    let (w, h, s) = (img.width, img.height, img.stride);
    if w == 0 || h == 0 || s < w {
        return Err(format!(
            "image {which} is {w}x{h} with a row stride of {s} bytes (the stride must be at least the width)"
        ));
    }
    let Some(span) = (h - 1).checked_mul(s).and_then(|v| v.checked_add(w)) else {
        return Err(format!("image {which}: {w}x{h} at stride {s} overflows the address space"));
    };
    // SAFETY: the caller promises span readable bytes.
    Ok(GraySlice { pixels: unsafe { core::slice::from_raw_parts(img.pixels, span) }, width: w, height: h, stride: s })
}

/// Estimates the homography from image A to image B (two photographs of a scene, any sizes,
/// at full resolution) into `out`, with the verdict on whether it can be trusted. On failure
/// `out->reason` says why and the rest of `out` is zero.
///
/// Statuses: `NULL_POINTER` (`aligner`, `a`, `b` or `out` is NULL; nothing is written when `out`
/// is), `IMAGE` (NULL pixels, a stride below the width, a side of 0 or below the
/// estimator's 32 px), `NO_ESTIMATE` (no route found an estimate at all: no matching features
/// and no usable network estimate).
///
/// # Safety
/// `aligner` is a live handle from `homnet_aligner_new`; `a` and `b` point to `homnet_image`s
/// whose pixels are `(height - 1) * stride + width` readable bytes; `out` points to a writable
/// `homnet_alignment`.
#[no_mangle]
pub unsafe extern "C" fn homnet_align(
    aligner: *const homnet_aligner,
    a: *const homnet_image,
    b: *const homnet_image,
    out: *mut homnet_alignment,
) -> homnet_status {
    if out.is_null() {
        return homnet_status::NullPointer;
    }
    let blank = homnet_alignment {
        a_to_b: [0.0; 9],
        trusted: 0,
        route: homnet_route::Features,
        correlation: 0.0,
        overlap: 0.0,
        matches: 0,
        inliers: 0,
        reason: [0; HOMNET_MESSAGE_BYTES],
    };
    // SAFETY: checked non-null; writable by the caller's promise.
    let out = unsafe {
        *out = blank;
        &mut *out
    };
    let fail = |out: &mut homnet_alignment, status: homnet_status, why: &str| {
        // SAFETY: the reason buffer is HOMNET_MESSAGE_BYTES bytes of `out`.
        unsafe { write_message(out.reason.as_mut_ptr(), HOMNET_MESSAGE_BYTES, why) };
        status
    };
    if aligner.is_null() || a.is_null() || b.is_null() {
        return fail(out, homnet_status::NullPointer, "the aligner, image A or image B is NULL");
    }
    // SAFETY: the caller promises a live handle and two image descriptions.
    let (aligner, a, b) = unsafe { (&(*aligner).aligner, &*a, &*b) };
    // SAFETY: the caller's promise on the pixels.
    let images = unsafe { slice_of("A", a).and_then(|sa| Ok((sa, slice_of("B", b)?))) };
    let (sa, sb) = match images {
        Ok(s) => s,
        Err(why) => return fail(out, homnet_status::Image, &why),
    };
    let (ia, ib) = match (sa.to_image(), sb.to_image()) {
        (Ok(x), Ok(y)) => (x, y),
        (Err(e), _) | (_, Err(e)) => return fail(out, homnet_status::Image, &e.to_string()),
    };
    if let Err(e) = homnet_train::align::check_sides(&ia, &ib) {
        return fail(out, homnet_status::Image, &e.to_string());
    }
    match aligner.estimate(&ia, &ib) {
        Ok(al) => {
            let chosen = al.candidates.iter().find(|c| c.route == al.route && c.a_to_b == al.a_to_b);
            out.a_to_b = al.a_to_b.0;
            out.trusted = al.trusted as i32;
            out.route = match al.route {
                Route::Classical => homnet_route::Features,
                Route::ClassicalRefined => homnet_route::FeaturesRefined,
                Route::Network => homnet_route::Cascade,
                Route::NetworkRefined => homnet_route::CascadeRefined,
            };
            if let Some(c) = chosen {
                out.correlation = c.score.correlation;
                out.overlap = c.score.overlap;
            }
            if let Some(f) = &al.classical {
                out.matches = f.matches.min(u32::MAX as usize) as u32;
                out.inliers = f.inliers.min(u32::MAX as usize) as u32;
            }
            // SAFETY: the reason buffer is HOMNET_MESSAGE_BYTES bytes of `out`.
            unsafe { write_message(out.reason.as_mut_ptr(), HOMNET_MESSAGE_BYTES, &al.reason) };
            homnet_status::Ok
        }
        Err(e) => fail(out, homnet_status::NoEstimate, &e.to_string()),
    }
}
