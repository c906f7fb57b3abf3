//! The one place where numbers are computed. The training ops (`ops/`, which add the tape) and
//! the forward engine (`infer/`, which adds the memory plan) call these kernels and compute
//! nothing themselves.
//!
//! - [`reference`](mod@reference): plain loops, the specification and the auditor's copy of every training op.
//! - [`nchw`]: the training side: NCHW f32 batches, forward and backward (im2col + GEMM
//!   convolution, BatchNorm, max pool, ReLU, dropout, the GEMM behind them).
//! - [`nhwc`]: the engine side: batch 1, NHWC, forward only, f32 and int8 (the row-streaming
//!   conv driver, dot kernels, requantisation, integer Winograd, tap-by-tap conv); its module
//!   page says why it has a conv of its own.
//! - [`simd`]: CPU feature detection and the shared vector helpers; [`par`]: the work split over
//!   threads, by problem size, never by thread count; `measured` (std builds): the per-shape
//!   choice between two kernels of the same bits, by timing them on their first calls.
//!
//! Every kernel here works on plain slices whose sizes the caller has validated (the `ops/`
//! layer checks shapes and returns errors); kernels assert their preconditions with
//! `debug_assert!` and index-checked slicing, so a bug is a panic, never a wrong number.
//! Kernels import nothing above them (`core/src/lib.rs` gives the layering rule).

/// The register-tile walk every dot kernel shares: tiles of up to 4 weight rows x 2 columns over
/// a rows x cols output, calling `tile::<R, C ...>(args)` with the tile's constant size (so
/// its accumulators stay in registers). `(r, c)` name the tile's corner in `args`; the tokens
/// in brackets follow `R, C` in the generic list (e.g. `[, NONNEG]`). Expands inside the
/// caller, so the tile calls inherit its `#[target_feature]`s and inline; the caller wraps it in
/// `unsafe` when the tiles are unsafe.
#[allow(unused_macros)] // no dot kernel of its kind on some targets (32-bit Arm)
macro_rules! tiles_4x2 {
    ($rows:expr, $cols:expr, ($r:ident, $c:ident) => $tile:ident [$($gen:tt)*] ($($arg:expr),* $(,)?)) => {{
        let (rows, cols) = ($rows, $cols);
        let mut $c = 0;
        while $c < cols {
            let cn = (cols - $c).min(2);
            let mut $r = 0;
            while $r < rows {
                let rn = (rows - $r).min(4);
                match (rn, cn) {
                    (4, 2) => $tile::<4, 2 $($gen)*>($($arg),*),
                    (4, _) => $tile::<4, 1 $($gen)*>($($arg),*),
                    (3, 2) => $tile::<3, 2 $($gen)*>($($arg),*),
                    (3, _) => $tile::<3, 1 $($gen)*>($($arg),*),
                    (2, 2) => $tile::<2, 2 $($gen)*>($($arg),*),
                    (2, _) => $tile::<2, 1 $($gen)*>($($arg),*),
                    (_, 2) => $tile::<1, 2 $($gen)*>($($arg),*),
                    _ => $tile::<1, 1 $($gen)*>($($arg),*),
                }
                $r += rn;
            }
            $c += cn;
        }
    }};
}

#[cfg(feature = "std")]
pub mod measured;
pub mod nchw;
pub mod nhwc;
pub mod par;
pub mod reference;
pub mod simd;

/// In a test of a CPU-specific kernel: true, with a line saying so on stderr, when the kernel
/// cannot run here, so the test returns instead of passing silently. With
/// `HOMNET_REQUIRE_AVX512=1` (what `.ci/run` sets on a CPU with AVX-512 F, BW, VL and VNNI) such a
/// skip fails the test instead, unless `HOMNET_NO_SIMD` switched the kernels off on purpose.
#[cfg(all(test, feature = "std"))]
pub(crate) fn skipped(test: &str, available: bool, needs: &str) -> bool {
    if available {
        return false;
    }
    std::eprintln!("SKIPPED {test}: needs {needs}, which this CPU (or HOMNET_NO_SIMD) does not give");
    let required = std::env::var_os("HOMNET_REQUIRE_AVX512").is_some_and(|v| v == "1");
    if required && std::env::var_os("HOMNET_NO_SIMD").is_none() {
        panic!("{test} skipped, but HOMNET_REQUIRE_AVX512=1 says this CPU has AVX-512");
    }
    true
}

/// [`skipped`] without std: no environment, no stderr.
#[cfg(all(test, not(feature = "std")))]
pub(crate) fn skipped(_test: &str, available: bool, _needs: &str) -> bool {
    !available
}
