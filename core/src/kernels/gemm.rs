//! Single-precision GEMM: C[m,n] (+)= A[m,k] * B[k,n], A and B with arbitrary row/column
//! strides (so transposes are free), C row-major with row stride `rsc`.
//!
//! Backends, chosen by [`backend`]:
//! - `Avx512`: our packed AVX-512 kernel (`simd::avx512`), when the CPU has AVX-512F at run time
//!   (std builds; `HOMNET_NO_AVX512=1` turns it off) or the target enables it (no_std);
//! - `Portable`: `matrixmultiply` (its own runtime-detected kernels on std builds, compile-time
//!   selection on no_std).
//!
//! Both compute each C element from the same inputs in an order fixed by `k` alone, never by
//! where the element's tile sits, so splitting M or N between threads does not change any bit on
//! a given machine. The two backends may differ from each other in the last bits; both are
//! tested against `reference::gemm`.

use super::par;

/// Which GEMM implementation runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Portable,
    Avx512,
}

/// The fastest backend this CPU supports.
pub fn backend() -> Backend {
    if super::simd::avx512_available() {
        Backend::Avx512
    } else {
        Backend::Portable
    }
}

/// Checks that every index the GEMM will touch lies inside the slices (a failed check is a bug in
/// the caller, so it panics).
#[allow(clippy::too_many_arguments)]
fn check_extents(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    c: &[f32],
    rsc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    if k > 0 {
        assert!((m - 1) * rsa + (k - 1) * csa < a.len(), "gemm: A too short");
        assert!((k - 1) * rsb + (n - 1) * csb < b.len(), "gemm: B too short");
    }
    assert!(
        rsc >= n && (m - 1) * rsc + n <= c.len(),
        "gemm: C too short"
    );
}

/// C (+)= A * B with the best available backend. See the module docs for the layout.
#[allow(clippy::too_many_arguments)]
pub fn sgemm(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    c: &mut [f32],
    rsc: usize,
    accumulate: bool,
) {
    sgemm_with(
        backend(),
        m,
        n,
        k,
        a,
        rsa,
        csa,
        b,
        rsb,
        csb,
        c,
        rsc,
        accumulate,
    )
}

/// C (+)= A * B with an explicitly chosen backend (`Avx512` falls back to `Portable` on a CPU
/// without it).
#[allow(clippy::too_many_arguments)]
pub fn sgemm_with(
    backend: Backend,
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    c: &mut [f32],
    rsc: usize,
    accumulate: bool,
) {
    check_extents(m, n, k, a, rsa, csa, b, rsb, csb, c, rsc);
    // SAFETY: extents checked just above.
    unsafe {
        sgemm_raw(
            backend,
            m,
            n,
            k,
            a.as_ptr(),
            rsa,
            csa,
            b.as_ptr(),
            rsb,
            csb,
            c.as_mut_ptr(),
            rsc,
            accumulate,
        )
    }
}

/// # Safety
/// Every index touched (as in `check_extents`) lies inside the buffers, and no other thread
/// writes the C elements this call writes.
#[allow(clippy::too_many_arguments)]
unsafe fn sgemm_raw(
    backend: Backend,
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
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                // SAFETY: row i of C lies inside the buffer.
                unsafe { core::slice::from_raw_parts_mut(c.add(i * rsc), n) }.fill(0.0);
            }
        }
        return;
    }
    if backend == Backend::Avx512 && super::simd::avx512_available() {
        // SAFETY: forwarded; AVX-512F presence checked at run time.
        unsafe { super::simd::sgemm_avx512(m, n, k, a, rsa, csa, b, rsb, csb, c, rsc, accumulate) };
        return;
    }
    let beta = if accumulate { 1.0 } else { 0.0 };
    // SAFETY: forwarded. With beta = 0 matrixmultiply does not read C.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a,
            rsa as isize,
            csa as isize,
            b,
            rsb as isize,
            csb as isize,
            beta,
            c,
            rsc as isize,
            1,
        )
    }
}

/// C (+)= A * B with the rows of C split into fixed blocks of `rows_per_task` that run in
/// parallel. Each block is an independent GEMM on its rows: the same bits as one call, whatever
/// the thread count. C is contiguous ([m, n]).
#[allow(clippy::too_many_arguments)]
pub fn sgemm_par_rows(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    c: &mut [f32],
    accumulate: bool,
    rows_per_task: usize,
) {
    check_extents(m, n, k, a, rsa, csa, b, rsb, csb, c, n);
    if m == 0 || n == 0 {
        return;
    }
    let rows_per_task = rows_per_task.max(1);
    par::for_each_chunk_mut(&mut c[..m * n], rows_per_task * n, |t, cc| {
        let i0 = t * rows_per_task;
        let rows = cc.len() / n;
        sgemm(
            rows,
            n,
            k,
            &a[i0 * rsa..],
            rsa,
            csa,
            b,
            rsb,
            csb,
            cc,
            n,
            accumulate,
        );
    });
}

/// A pointer that may cross threads; used only for writes to disjoint column blocks of C.
#[derive(Clone, Copy)]
struct SharedMut(*mut f32);
// SAFETY: every task writes a disjoint set of C elements (its own column block).
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

/// C (+)= A * B with the columns of C split into fixed blocks of `cols_per_task` that run in
/// parallel (for a small M, where splitting rows would repack B per task). Same bits as one
/// call, whatever the thread count.
#[allow(clippy::too_many_arguments)]
pub fn sgemm_par_cols(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    c: &mut [f32],
    rsc: usize,
    accumulate: bool,
    cols_per_task: usize,
) {
    check_extents(m, n, k, a, rsa, csa, b, rsb, csb, c, rsc);
    if m == 0 || n == 0 {
        return;
    }
    let cols_per_task = cols_per_task.max(1);
    let tasks = n.div_ceil(cols_per_task);
    let (ap, bp) = (a.as_ptr() as usize, b.as_ptr() as usize);
    let cp = SharedMut(c.as_mut_ptr());
    let backend = backend();
    par::map_range(tasks, |t| {
        let cp = cp;
        let j0 = t * cols_per_task;
        let nb = (n - j0).min(cols_per_task);
        // SAFETY: the whole problem's extents were checked; this task's columns j0..j0+nb are a
        // sub-problem of it, and no other task writes them.
        unsafe {
            sgemm_raw(
                backend,
                m,
                nb,
                k,
                ap as *const f32,
                rsa,
                csa,
                (bp as *const f32).add(j0 * csb),
                rsb,
                csb,
                cp.0.add(j0),
                rsc,
                accumulate,
            )
        }
    });
}
