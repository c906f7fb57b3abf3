//! int8 dot products vectorised over output channels, on x86_64 with AVX-512 VNNI: the same
//! sums as [`super::dots_int8::dots`] (out[c * rows + r] = sum_k w\[r\]\[k\] x\[c\]\[k\] over im2col
//! rows), without its horizontal reductions.
//!
//! [`super::dots_int8`] vectorises along k, so every output ends with a 16-lane horizontal sum,
//! which costs as much as the products for a 3x3 conv's k of 576. Here four bytes of one pixel's
//! row are broadcast to all 16 lanes and `vpdpbusd` multiplies them with four k-values of 16
//! output channels at once (weights re-laid as `[k_pad / 4][rows][4]`), so each lane accumulates
//! one output channel and a 12-pixel x 32-channel tile stays in 24 registers until it is stored.
//!
//! `vpdpbusd` multiplies unsigned by signed bytes. Activations after a ReLU are >= 0 and go in
//! as they are; any other input is offset by 128 (`x ^ 0x80`, exact) and 128 * sum_k w\[r\]\[k\] is
//! subtracted at the end. Integer sums are exact in any order (int32 wrapping, as the reference),
//! so the outputs are [`super::dots_int8::dots_reference`]'s bit for bit (tests/tests/infer.rs).
//!
//! This file holds the weights' layout and the entry points over im2col rows; `direct.rs` the
//! conv kernels that read an NHWC input in place (no im2col copy); `vnni.rs` the intrinsics.

#![cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]

use std::prelude::v1::*;

mod direct;
#[cfg(test)]
mod tests;
#[cfg(target_arch = "x86_64")]
mod vnni;

pub use direct::{conv_first_direct, conv_pixels_direct, direct_eligible, first_direct_eligible, DIRECT_CIN};

/// Output channels per register.
const LANES: usize = 16;

/// Whether a layer of `rows` outputs and inner dimension `k_pad` runs on this kernel: whole
/// registers of output channels.
pub fn eligible(rows: usize, k_pad: usize) -> bool {
    rows > 0 && rows.is_multiple_of(LANES) && k_pad.is_multiple_of(4) && k_pad <= super::MAX_K
}

/// True if this machine runs the kernel (AVX-512 F/BW/VNNI).
pub fn available() -> bool {
    crate::kernels::simd::vnni_available()
}

/// A layer's weights in this kernel's layout, with the per-row sums for the offset path.
#[derive(Clone, PartialEq, Eq)]
pub struct Weights {
    /// Output channels.
    pub rows: usize,
    /// Inputs per output, padded.
    pub k_pad: usize,
    /// `[k_pad / 4][rows][4]`.
    pub values: Vec<i8>,
    /// 128 * sum_k w\[r\]\[k\] per row (wrapping).
    pub offset_sums: Vec<i32>,
    /// The k the kernel runs over: `k_pad` cut after the last group of four k-values with a
    /// non-zero weight in any row (the rest multiply zeros: conv1's 18 inputs padded to 32).
    pub k_used: usize,
    /// For a 3x3 conv of 2 input channels ([`first_direct_eligible`]), the weights regrouped for
    /// [`conv_first_direct`]: `[3 tap rows][2 groups][rows][4]`, group 0 holding the row's
    /// k-values (kx 0, c 0), (0, 1), (1, 0), (1, 1) and group 1 two zeros then (2, 0), (2, 1);
    /// empty for other layers.
    pub first_taps: Vec<i8>,
}

impl core::fmt::Debug for Weights {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "channels_int8::Weights {{ rows: {}, k_pad: {} }}", self.rows, self.k_pad)
    }
}

impl Weights {
    /// From `[rows][k_pad]` int8 weights (the engine's layout).
    pub fn new(w: &[i8], rows: usize, k_pad: usize) -> Weights {
        assert!(eligible(rows, k_pad) && w.len() >= rows * k_pad);
        let mut values = vec![0i8; rows * k_pad];
        for r in 0..rows {
            for k in 0..k_pad {
                values[((k / 4) * rows + r) * 4 + k % 4] = w[r * k_pad + k];
            }
        }
        let offset_sums = (0..rows)
            .map(|r| w[r * k_pad..(r + 1) * k_pad].iter().fold(0i32, |a, &v| a.wrapping_add(128 * v as i32)))
            .collect();
        let k_used = (0..k_pad / 4)
            .rev()
            .find(|&g| (0..rows).any(|r| w[r * k_pad + 4 * g..][..4].iter().any(|&v| v != 0)))
            .map_or(0, |g| 4 * (g + 1));
        Weights { rows, k_pad, values, offset_sums, k_used, first_taps: Vec::new() }
    }

    /// [`Weights::new`] for a 3x3 conv of `cin` inputs (its `[rows][k_pad]` weights), with
    /// [`Weights::first_taps`] filled where the layer is [`first_direct_eligible`].
    pub fn for_conv(w: &[i8], cin: usize, rows: usize, k_pad: usize) -> Weights {
        let mut wl = Weights::new(w, rows, k_pad);
        if first_direct_eligible(cin, rows, k_pad) {
            wl.first_taps = vec![0i8; 3 * 2 * rows * 4];
            for ky in 0..3 {
                for r in 0..rows {
                    let tap = |kx: usize, c: usize| w[r * k_pad + (ky * 3 + kx) * 2 + c];
                    let g0 = [tap(0, 0), tap(0, 1), tap(1, 0), tap(1, 1)];
                    let g1 = [0, 0, tap(2, 0), tap(2, 1)];
                    for (h, g) in [g0, g1].into_iter().enumerate() {
                        wl.first_taps[((ky * 2 + h) * rows + r) * 4..][..4].copy_from_slice(&g);
                    }
                }
            }
        }
        wl
    }
}

/// out[c * rows + r] = sum_k w\[r\]\[k\] x\[c\]\[k\] for `cols` im2col rows of `k_pad` bytes.
///
/// # Panics
/// If the kernel is not [`available`] or the slices are short.
pub fn dots(wl: &Weights, x: &[i8], cols: usize, out: &mut [i32]) {
    assert!(available(), "channels_int8 needs AVX-512 VNNI");
    assert!(x.len() >= cols * wl.k_pad && out.len() >= cols * wl.rows);
    #[cfg(target_arch = "x86_64")]
    {
        let nonneg = x[..cols * wl.k_pad].iter().fold(0u8, |a, &v| a | v as u8) < 0x80;
        // SAFETY: the features are available (asserted); the sizes are checked above.
        unsafe {
            if nonneg {
                vnni::dots::<false>(wl, x, cols, out)
            } else {
                vnni::dots::<true>(wl, x, cols, out)
            }
        }
    }
}

/// [`dots`] for inputs known to be in 0..=127 (the output of a ReLU layer, as every conv after
/// the first sees): the same sums without scanning `x` for negative values first. A negative
/// input would be read as x + 256 (wrong sums, never undefined behaviour); debug builds check.
///
/// # Panics
/// As [`dots`].
pub fn dots_after_relu(wl: &Weights, x: &[i8], cols: usize, out: &mut [i32]) {
    assert!(available(), "channels_int8 needs AVX-512 VNNI");
    assert!(x.len() >= cols * wl.k_pad && out.len() >= cols * wl.rows);
    debug_assert!(x[..cols * wl.k_pad].iter().all(|&v| v >= 0), "dots_after_relu: a negative input");
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the features are available (asserted); the sizes are checked above.
    unsafe {
        vnni::dots::<false>(wl, x, cols, out)
    }
}

/// [`dots`] for inputs of any sign, without scanning them: every input offset by 128 (the
/// first layer's input, the quantised image, has both signs). The same sums as [`dots`].
///
/// # Panics
/// As [`dots`].
pub fn dots_any_sign(wl: &Weights, x: &[i8], cols: usize, out: &mut [i32]) {
    assert!(available(), "channels_int8 needs AVX-512 VNNI");
    assert!(x.len() >= cols * wl.k_pad && out.len() >= cols * wl.rows);
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the features are available (asserted); the sizes are checked above.
    unsafe {
        vnni::dots::<true>(wl, x, cols, out)
    }
}
