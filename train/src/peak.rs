//! The machine's measured f32 FMA peak: hand-written loops with 12 independent accumulator
//! chains (enough to hide FMA latency on current x86 cores), one copy per thread. Figures in
//! the benchmarks are quoted as a fraction of this, measured in the same run.

use std::time::Instant;

/// Which vector width the peak was measured with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Isa {
    /// AVX-512F FMA (512-bit).
    Avx512,
    /// AVX2 FMA (256-bit).
    Avx2Fma,
    /// Scalar multiply-add.
    Scalar,
}

impl Isa {
    /// The widest this CPU has that the engine runs (`HOMNET_NO_AVX512` / `HOMNET_NO_SIMD`
    /// switch the wide ones off here too, so a peak is the one the engine's kernels see).
    pub fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            use homnet_core::kernels::simd::{available, Isa as Simd};
            if std::is_x86_feature_detected!("avx512f") && available(Simd::Avx512) {
                return Isa::Avx512;
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") && available(Simd::Avx2) {
                return Isa::Avx2Fma;
            }
        }
        Isa::Scalar
    }

    /// The name in the JSON output.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Avx512 => "avx512",
            Isa::Avx2Fma => "avx2+fma",
            Isa::Scalar => "scalar",
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_loop_avx2(iters: u64) -> f32 {
    use std::arch::x86_64::*;
    let mut acc = [_mm256_set1_ps(0.0); 12];
    let a = _mm256_set1_ps(0.999_999_9);
    let b = _mm256_set1_ps(1e-7);
    for _ in 0..iters {
        for r in acc.iter_mut() {
            *r = _mm256_fmadd_ps(*r, a, b);
        }
    }
    let mut s = 0.0;
    for r in acc {
        s += _mm256_cvtss_f32(r);
    }
    s
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_loop_avx512(iters: u64) -> f32 {
    use std::arch::x86_64::*;
    let mut acc = [_mm512_set1_ps(0.0); 16];
    let a = _mm512_set1_ps(0.999_999_9);
    let b = _mm512_set1_ps(1e-7);
    for _ in 0..iters {
        for r in acc.iter_mut() {
            *r = _mm512_fmadd_ps(*r, a, b);
        }
    }
    let mut s = 0.0;
    for r in acc {
        s += _mm512_reduce_add_ps(r);
    }
    s
}

fn one_thread(isa: Isa, iters: u64) -> (f64, f32) {
    let t = Instant::now();
    let (flops, sink) = match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the ISA was detected at run time.
        Isa::Avx512 => (iters as f64 * 16.0 * 32.0, unsafe { fma_loop_avx512(iters) }),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the ISA was detected at run time.
        Isa::Avx2Fma => (iters as f64 * 12.0 * 16.0, unsafe { fma_loop_avx2(iters) }),
        _ => {
            let mut acc = [0.0f32; 12];
            for _ in 0..iters {
                for a in acc.iter_mut() {
                    *a = a.mul_add(0.999_999_9, 1e-7);
                }
            }
            (iters as f64 * 12.0 * 2.0, acc.iter().sum())
        }
    };
    (flops / t.elapsed().as_secs_f64() / 1e9, sink)
}

/// GFLOP/s of `threads` threads running the FMA loop at once (sum over threads), best of 3.
pub fn fma_peak(threads: usize) -> f64 {
    let isa = Isa::detect();
    let iters = 50_000_000u64;
    let mut best = 0.0f64;
    for _ in 0..3 {
        let total: f64 = std::thread::scope(|s| {
            let hs: Vec<_> = (0..threads).map(|_| s.spawn(|| one_thread(isa, iters))).collect();
            hs.into_iter()
                .map(|h| {
                    let (g, sink) = h.join().expect("peak thread");
                    std::hint::black_box(sink);
                    g
                })
                .sum()
        });
        best = best.max(total);
    }
    best
}

/// AVX-512 VNNI: 16 independent `vpdpbusd` chains (64 multiply-adds each, counted as 128 int8
/// operations), one copy per thread.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn vnni_loop(iters: u64) -> i32 {
    use std::arch::x86_64::*;
    let mut acc = [_mm512_setzero_si512(); 16];
    let a = _mm512_set1_epi8(3);
    let b = _mm512_set1_epi8(-2);
    for _ in 0..iters {
        for r in acc.iter_mut() {
            *r = _mm512_dpbusd_epi32(*r, a, b);
        }
    }
    acc.iter().fold(0i32, |s, r| s.wrapping_add(_mm512_reduce_add_epi32(*r)))
}

/// Giga int8 operations per second (a multiply-add counts 2) of `threads` threads running
/// `vpdpbusd` chains at once, best of 3; None without AVX-512 VNNI (or with the engine's
/// switches off it).
pub fn vnni_peak(threads: usize) -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        if !(std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512vnni")
            && homnet_core::kernels::simd::vnni_available())
        {
            return None;
        }
        let iters = 50_000_000u64;
        let mut best = 0.0f64;
        for _ in 0..3 {
            let total: f64 = std::thread::scope(|s| {
                let hs: Vec<_> = (0..threads)
                    .map(|_| {
                        s.spawn(|| {
                            let t = Instant::now();
                            // SAFETY: the features were detected above.
                            let sink = unsafe { vnni_loop(iters) };
                            std::hint::black_box(sink);
                            iters as f64 * 16.0 * 128.0 / t.elapsed().as_secs_f64() / 1e9
                        })
                    })
                    .collect();
                hs.into_iter().map(|h| h.join().expect("peak thread")).sum()
            });
            best = best.max(total);
        }
        Some(best)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = threads;
        None
    }
}

/// Bytes the paper preset's FC1 weights take in int8 (32,768 inputs x 1,024 outputs), the
/// buffer [`read_rate`] is quoted for by `homnet bench peak`; four times it in f32.
pub const PAPER_FC1_INT8_BYTES: usize = 32_768 * 1_024;

/// Sums one thread's share of the buffer in eight independent chains (so the loads, not the
/// adds, bound it).
fn read_share(words: &[u64]) -> u64 {
    let mut acc = [0u64; 8];
    let chunks = words.chunks_exact(8);
    let tail = chunks.remainder().iter().fold(0u64, |s, &w| s.wrapping_add(w));
    for c in chunks {
        for (a, &w) in acc.iter_mut().zip(c) {
            *a = a.wrapping_add(w);
        }
    }
    acc.iter().fold(tail, |s, &a| s.wrapping_add(a))
}

/// GB/s (1e9 bytes) of `threads` threads reading one buffer of `bytes` bytes together, each a
/// contiguous share, the whole buffer read once per pass; the best of 7 passes after one
/// untimed pass. The buffer is read again and again, as an inference reads its FC weights
/// once per pair: what of it the last-level cache keeps between passes counts, as it does for
/// the network.
pub fn read_rate(bytes: usize, threads: usize) -> f64 {
    let words: Vec<u64> = (0..bytes.div_ceil(8).max(8)).map(|i| i as u64).collect();
    let per = words.len().div_ceil(threads.max(1)).next_multiple_of(8);
    let pass = || {
        std::thread::scope(|s| {
            let hs: Vec<_> = words.chunks(per).map(|c| s.spawn(move || read_share(c))).collect();
            hs.into_iter().fold(0u64, |a, h| a.wrapping_add(h.join().expect("read thread")))
        })
    };
    std::hint::black_box(pass());
    let mut best = f64::INFINITY;
    for _ in 0..7 {
        let t = Instant::now();
        std::hint::black_box(pass());
        best = best.min(t.elapsed().as_secs_f64());
    }
    (words.len() * 8) as f64 / best / 1e9
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_share_sums_every_word_of_its_slice() {
        let words: Vec<u64> = (1..=20).collect();
        assert_eq!(read_share(&words[..16]), (1..=16).sum::<u64>());
        // A tail shorter than a chunk counts too.
        assert_eq!(read_share(&words), (1..=20).sum::<u64>());
        assert_eq!(read_share(&words[..3]), 6);
        assert_eq!(read_share(&[]), 0);
    }

    #[test]
    fn the_read_rate_is_finite_and_positive_on_one_and_two_threads() {
        for t in [1, 2] {
            let r = read_rate(1 << 20, t);
            assert!(r.is_finite() && r > 0.0, "{t} threads: {r}");
        }
    }
}
