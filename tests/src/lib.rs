//! Shared helpers for homnet's cross-crate tests: random tensors, closeness checks.

use homnet_core::Rng;

/// `n` values uniform in [-1, 1).
pub fn rand_vec(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.range(-1.0, 1.0)).collect()
}

/// Asserts |fast - reference| <= atol + rtol * |reference| element-wise, naming the first
/// offender.
pub fn assert_close(what: &str, fast: &[f32], reference: &[f32], atol: f32, rtol: f32) {
    assert_eq!(fast.len(), reference.len(), "{what}: lengths differ");
    for (i, (&a, &b)) in fast.iter().zip(reference).enumerate() {
        let ok = (a - b).abs() <= atol + rtol * b.abs();
        assert!(ok && a.is_finite(), "{what}: element {i}: fast {a} vs reference {b}");
    }
}

/// Asserts bit equality, naming the first differing element.
pub fn assert_bits_eq(what: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert_eq!(x.to_bits(), y.to_bits(), "{what}: element {i}: {x} vs {y}");
    }
}

/// Proptest settings for this crate: a fixed seed (CI runs are reproducible; set
/// `PROPTEST_RNG_SEED` to explore others) and no regression files written into the tree.
pub fn prop_config(cases: u32) -> proptest::test_runner::Config {
    let seed = std::env::var("PROPTEST_RNG_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0x686f_6d6e_6574);
    proptest::test_runner::Config {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(seed),
        failure_persistence: None,
        ..proptest::test_runner::Config::default()
    }
}

/// Central finite differences of `f` at `x` for every coordinate, in f64, with step `h`.
pub fn finite_diff(x: &[f64], h: f64, f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    let mut p = x.to_vec();
    (0..x.len())
        .map(|i| {
            let orig = p[i];
            p[i] = orig + h;
            let up = f(&p);
            p[i] = orig - h;
            let down = f(&p);
            p[i] = orig;
            (up - down) / (2.0 * h)
        })
        .collect()
}

/// Asserts that an analytical gradient (f32, from the tape) matches finite differences (f64):
/// |a - fd| <= rtol * (|fd| + mean |fd|) + atol, and that the gradient is not trivially zero.
pub fn assert_grad(what: &str, analytical: &[f32], fd: &[f64], rtol: f64, atol: f64) {
    assert_eq!(analytical.len(), fd.len(), "{what}: lengths differ");
    let scale = fd.iter().map(|v| v.abs()).sum::<f64>() / fd.len().max(1) as f64;
    assert!(scale > 1e-9, "{what}: finite-difference gradient is identically zero; the test would prove nothing");
    for (i, (&a, &n)) in analytical.iter().zip(fd).enumerate() {
        let err = (a as f64 - n).abs();
        assert!(
            err <= rtol * (n.abs() + scale) + atol,
            "{what}: element {i}: analytical {a} vs finite difference {n} (scale {scale})"
        );
    }
}

pub fn to_f64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Like `assert_grad`, but where the finite differences are all zero (a dropout mask that cut
/// every path, on a tiny shape) the analytical gradient must be exactly zero too.
pub fn assert_grad_or_zero(what: &str, analytical: &[f32], fd: &[f64], rtol: f64, atol: f64) {
    if fd.iter().all(|v| v.abs() <= 1e-12) {
        assert!(
            analytical.iter().all(|&a| a == 0.0),
            "{what}: finite differences are zero but the analytical gradient is not"
        );
    } else {
        assert_grad(what, analytical, fd, rtol, atol);
    }
}
