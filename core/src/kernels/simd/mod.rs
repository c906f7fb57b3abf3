//! Hand-written SIMD GEMM: one packed (Goto/BLIS-style) driver, [`packed`], with a micro-kernel
//! per instruction set, chosen at run time on std builds:
//!
//! | ISA | micro-tile (rows x cols) | accumulators | file |
//! |---|---|---|---|
//! | AVX-512F | 8 x 48 | 24 zmm | `avx512.rs` |
//! | AVX2 + FMA | 6 x 16 | 12 ymm | `avx2.rs` |
//!
//! The portable path (`matrixmultiply`, and `reference::gemm` as the oracle) stays as the
//! fallback and as the reference the tests compare against. On no_std builds a kernel is used
//! only if the target was compiled with its features enabled.
//!
//! The driver takes B through the [`packed::PackB`] trait, so convolution can pack its operand
//! straight from the image (im2col fused into packing: no materialised column matrix).

pub mod packed;

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;

/// An instruction set with a micro-kernel here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// AVX2 with FMA (256-bit).
    Avx2,
    /// AVX-512F (512-bit).
    Avx512,
}

fn detect(isa: Isa) -> bool {
    #[cfg(all(target_arch = "x86_64", feature = "std"))]
    {
        match isa {
            Isa::Avx2 => std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma"),
            Isa::Avx512 => std::is_x86_feature_detected!("avx512f"),
        }
    }
    #[cfg(all(target_arch = "x86_64", not(feature = "std")))]
    {
        match isa {
            Isa::Avx2 => cfg!(all(target_feature = "avx2", target_feature = "fma")),
            Isa::Avx512 => cfg!(target_feature = "avx512f"),
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = isa;
        false
    }
}

/// True if this CPU can run `isa`'s micro-kernel (and `HOMNET_NO_SIMD` is not set, nor
/// `HOMNET_NO_AVX512` for AVX-512, on std).
pub fn available(isa: Isa) -> bool {
    cached(isa as usize, || detect(isa))
}

/// True if this CPU has AVX-512 F, BW, VL and VNNI, for the int8 `vpdpbusd` dot kernel (not a
/// GEMM micro-kernel; `HOMNET_NO_SIMD` switches it off too, on std).
pub fn vnni_available() -> bool {
    #[cfg(all(target_arch = "x86_64", feature = "std"))]
    let detect = || {
        std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512vl")
            && std::is_x86_feature_detected!("avx512vnni")
    };
    #[cfg(all(target_arch = "x86_64", not(feature = "std")))]
    let detect = || {
        cfg!(all(
            target_feature = "avx512f",
            target_feature = "avx512bw",
            target_feature = "avx512vl",
            target_feature = "avx512vnni"
        ))
    };
    #[cfg(not(target_arch = "x86_64"))]
    let detect = || false;
    cached(2, detect)
}

/// A detection result, computed once per slot on std (where `HOMNET_NO_SIMD` forces false, and
/// `HOMNET_NO_AVX512` forces the AVX-512 F and VNNI slots false).
fn cached(slot: usize, detect: impl Fn() -> bool) -> bool {
    #[cfg(feature = "std")]
    {
        use core::sync::atomic::{AtomicU8, Ordering};
        static CACHE: [AtomicU8; 3] = [AtomicU8::new(0), AtomicU8::new(0), AtomicU8::new(0)]; // 0 unknown, 1 no, 2 yes
        let cell = &CACHE[slot];
        match cell.load(Ordering::Relaxed) {
            1 => false,
            2 => true,
            _ => {
                // Slots 1 and 2 are AVX-512 F and VNNI: `HOMNET_NO_AVX512` leaves AVX2 alone, so
                // an AVX-512 CPU runs (and measures) the AVX2-only CPUs' kernels.
                let ok = detect() && !env_set(c"HOMNET_NO_SIMD") && !(slot != 0 && env_set(c"HOMNET_NO_AVX512"));
                cell.store(if ok { 2 } else { 1 }, Ordering::Relaxed);
                ok
            }
        }
    }
    #[cfg(not(feature = "std"))]
    {
        let _ = slot;
        detect()
    }
}

/// True if the environment variable `name` is set, to anything. On Unix it asks the C library
/// directly, so the first kernel query of a process allocates nothing even when the variable is
/// set (`std::env::var_os` copies the value into a new `OsString`): the C ABI's and the engines'
/// no-allocation promise holds with `HOMNET_NO_SIMD=1` too.
#[cfg(feature = "std")]
pub(crate) fn env_set(name: &core::ffi::CStr) -> bool {
    #[cfg(unix)]
    {
        extern "C" {
            fn getenv(name: *const core::ffi::c_char) -> *const core::ffi::c_char;
        }
        // SAFETY: `name` is NUL-terminated; the result is only compared with null, never read.
        // Like std's own reads, this relies on no thread calling `setenv` meanwhile, which
        // `std::env::set_var`'s contract already forbids.
        unsafe { !getenv(name.as_ptr()).is_null() }
    }
    #[cfg(not(unix))]
    {
        name.to_str().is_ok_and(|n| std::env::var_os(n).is_some())
    }
}

/// True if the environment variable `name` is set to exactly `value` (without allocating on
/// Unix, as [`env_set`]).
#[cfg(feature = "std")]
pub(crate) fn env_is(name: &core::ffi::CStr, value: &str) -> bool {
    #[cfg(unix)]
    {
        extern "C" {
            fn getenv(name: *const core::ffi::c_char) -> *const core::ffi::c_char;
        }
        // SAFETY: as in `env_set`; a non-null result is a NUL-terminated string the C library
        // owns, read here before any other call of ours can change the environment.
        unsafe {
            let v = getenv(name.as_ptr());
            !v.is_null() && core::ffi::CStr::from_ptr(v).to_bytes() == value.as_bytes()
        }
    }
    #[cfg(not(unix))]
    {
        name.to_str().is_ok_and(|n| std::env::var_os(n).is_some_and(|v| v == value))
    }
}

/// The widest available ISA, if any.
pub fn best() -> Option<Isa> {
    [Isa::Avx512, Isa::Avx2].into_iter().find(|&i| available(i))
}
