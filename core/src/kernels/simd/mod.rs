//! Hand-written SIMD kernels, each with a portable path kept as fallback and reference.
//!
//! - `avx512`: a packed f32 GEMM (8x48 register tile, 24 zmm accumulators) for x86_64 CPUs with
//!   AVX-512F. On std builds it is chosen at run time (`is_x86_feature_detected!`); on no_std
//!   builds only if the target was compiled with `avx512f` enabled.

#[cfg(target_arch = "x86_64")]
mod avx512;

/// True if the AVX-512 GEMM can run on this CPU.
pub fn avx512_available() -> bool {
    #[cfg(all(target_arch = "x86_64", feature = "std"))]
    {
        use core::sync::atomic::{AtomicU8, Ordering};
        static STATE: AtomicU8 = AtomicU8::new(0); // 0 unknown, 1 no, 2 yes
        match STATE.load(Ordering::Relaxed) {
            1 => false,
            2 => true,
            _ => {
                let yes = std::is_x86_feature_detected!("avx512f");
                let disabled = std::env::var_os("HOMNET_NO_AVX512").is_some();
                let ok = yes && !disabled;
                STATE.store(if ok { 2 } else { 1 }, Ordering::Relaxed);
                ok
            }
        }
    }
    #[cfg(all(target_arch = "x86_64", not(feature = "std")))]
    {
        cfg!(target_feature = "avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// C (+)= A * B on the AVX-512 kernel.
///
/// # Safety
/// The caller has checked the extents (every strided index lies inside the buffers) and that
/// `avx512_available()` is true.
#[allow(clippy::too_many_arguments)]
pub unsafe fn sgemm_avx512(
    m: usize,
    n: usize,
    k: usize,
    a: *const f32,
    rsa: usize,
    csa: usize,
    b: *const f32,
    rsb: usize,
    csb: usize,
    c: *mut f32,
    rsc: usize,
    accumulate: bool,
) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: forwarded from the caller.
    unsafe {
        avx512::sgemm(m, n, k, a, rsa, csa, b, rsb, csb, c, rsc, accumulate)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (m, n, k, a, rsa, csa, b, rsb, csb, c, rsc, accumulate);
        unreachable!("avx512 kernel called on a non-x86_64 target")
    }
}
