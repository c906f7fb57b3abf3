//! Single-precision GEMM: C\[m,n\] (+)= A\[m,k\] * B\[k,n\], A and B with arbitrary row/column
//! strides (so transposes are free), C row-major with row stride `rsc`.
//!
//! Backends, chosen by [`backend`]:
//! - `Avx512` / `Avx2`: our packed driver (`simd::packed`) with an 8x48 AVX-512F or 6x16
//!   AVX2+FMA micro-kernel, when the CPU has it at run time (std builds; `HOMNET_NO_SIMD=1`
//!   turns them off) or the target enables it (no_std);
//! - `Portable`: `matrixmultiply` (its own runtime-detected kernels on std builds, compile-time
//!   selection on no_std).
//!
//! Both compute each C element from the same inputs in an order fixed by `k` alone, never by
//! where the element's tile sits, so splitting M or N between threads does not change any bit on
//! a given machine. The two backends may differ from each other in the last bits; both are
//! tested against `reference::gemm`.

use crate::kernels::par;
use crate::kernels::simd::{self, packed, Isa};

/// Which GEMM implementation runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    /// matrixmultiply's kernels (any CPU).
    Portable,
    /// homnet's AVX2 + FMA micro-kernel.
    Avx2,
    /// homnet's AVX-512F micro-kernel.
    Avx512,
}

impl Backend {
    /// Every backend, portable first.
    pub const ALL: [Backend; 3] = [Backend::Portable, Backend::Avx2, Backend::Avx512];

    fn isa(self) -> Option<Isa> {
        match self {
            Backend::Portable => None,
            Backend::Avx2 => Some(Isa::Avx2),
            Backend::Avx512 => Some(Isa::Avx512),
        }
    }

    /// True if this CPU can run the backend.
    pub fn available(self) -> bool {
        self.isa().is_none_or(simd::available)
    }
}

/// The fastest backend this CPU supports.
pub fn backend() -> Backend {
    match simd::best() {
        Some(Isa::Avx512) => Backend::Avx512,
        Some(Isa::Avx2) => Backend::Avx2,
        None => Backend::Portable,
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
    assert!(rsc >= n && (m - 1) * rsc + n <= c.len(), "gemm: C too short");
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
    sgemm_with(backend(), m, n, k, a, rsa, csa, b, rsb, csb, c, rsc, accumulate)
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
    unsafe { sgemm_raw(backend, m, n, k, a.as_ptr(), rsa, csa, b.as_ptr(), rsb, csb, c.as_mut_ptr(), rsc, accumulate) }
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
    if let Some(isa) = backend.isa().filter(|&i| simd::available(i)) {
        // SAFETY: the caller guarantees these extents lie inside the buffers.
        let (a, b) = unsafe {
            (
                core::slice::from_raw_parts(a, (m - 1) * rsa + (k - 1) * csa + 1),
                core::slice::from_raw_parts(b, (k - 1) * rsb + (n - 1) * csb + 1),
            )
        };
        let src = packed::DenseB { data: b, rs: rsb, cs: csb };
        // SAFETY: forwarded; the ISA is available.
        unsafe { packed::gemm(isa, m, n, k, a, rsa, csa, &src, c, rsc, accumulate) };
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
    let (ap, bp) = (a.as_ptr() as usize, b.as_ptr() as usize);
    let backend = backend();
    for_each_col_block(n, cols_per_task, c, |j0, nb, cp| {
        // SAFETY: the whole problem's extents were checked; this block's columns j0..j0+nb are a
        // sub-problem of it, and no other block writes them.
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
                cp,
                rsc,
                accumulate,
            )
        }
    });
}

/// Runs `f(j0, nb, c_ptr_at_column_j0)` for fixed column blocks of `cols_per_task`, in
/// parallel. Each call owns the C columns j0..j0+nb (of every row) exclusively.
fn for_each_col_block(n: usize, cols_per_task: usize, c: &mut [f32], f: impl Fn(usize, usize, *mut f32) + Sync + Send) {
    let cols_per_task = cols_per_task.max(1);
    let tasks = n.div_ceil(cols_per_task);
    let cp = SharedMut(c.as_mut_ptr());
    par::map_range(tasks, |t| {
        // Rebound so the closure captures the Send wrapper, not its raw pointer field.
        #[allow(clippy::redundant_locals)]
        let cp = cp;
        let j0 = t * cols_per_task;
        // SAFETY: j0 < n <= row length, so the offset stays inside C.
        f(j0, (n - j0).min(cols_per_task), unsafe { cp.0.add(j0) })
    });
}

/// C (+)= A * B for a B that packs itself (`simd::packed::PackB`: e.g. im2col fused into
/// packing), on the best SIMD micro-kernel; columns split over threads in fixed blocks of
/// `cols_per_task` (use `usize::MAX` for one block). Returns false, doing nothing, if this CPU
/// has no SIMD kernel: the caller then materialises B and calls `sgemm`.
///
/// The source must be able to pack rows 0..k and columns 0..n.
#[allow(clippy::too_many_arguments)]
pub fn sgemm_packed(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &dyn packed::PackB,
    c: &mut [f32],
    rsc: usize,
    accumulate: bool,
    cols_per_task: usize,
) -> bool {
    let Some(isa) = simd::best() else {
        return false;
    };
    if m == 0 || n == 0 {
        return true;
    }
    if k > 0 {
        assert!((m - 1) * rsa + (k - 1) * csa < a.len(), "gemm: A too short");
    }
    assert!(rsc >= n && (m - 1) * rsc + n <= c.len(), "gemm: C too short");
    if cols_per_task >= n {
        // SAFETY: extents checked above; the ISA is available; C is borrowed exclusively.
        unsafe { packed::gemm(isa, m, n, k, a, rsa, csa, b, c.as_mut_ptr(), rsc, accumulate) };
        return true;
    }
    for_each_col_block(n, cols_per_task, c, |j0, nb, cp| {
        let shifted = ShiftedB { inner: b, j0 };
        // SAFETY: as above; this block's columns are written by this call only.
        unsafe { packed::gemm(isa, m, nb, k, a, rsa, csa, &shifted, cp, rsc, accumulate) };
    });
    true
}

/// Columns j0.. of another source.
struct ShiftedB<'a> {
    inner: &'a dyn packed::PackB,
    j0: usize,
}

impl packed::PackB for ShiftedB<'_> {
    fn pack(&self, p0: usize, kc: usize, j0: usize, cols: usize, nr: usize, dst: &mut [f32]) {
        self.inner.pack(p0, kc, self.j0 + j0, cols, nr, dst)
    }
}

/// y\[o\] (+)= sum_i W[o, i] * x\[i\] for a row-major W [rows, cols]: the matrix-vector product
/// (a GEMM with one column would pad its register tile with zeros). Rows run in parallel in
/// fixed blocks; each dot product uses 16 f32 lanes summed in a fixed order, so the bits do not
/// depend on the thread count.
pub fn sgemv(rows: usize, cols: usize, w: &[f32], x: &[f32], y: &mut [f32], accumulate: bool) {
    assert!(w.len() == rows * cols && x.len() == cols && y.len() == rows, "gemv: sizes");
    par::for_each_chunk_mut(y, 16, |t, yc| {
        for (j, out) in yc.iter_mut().enumerate() {
            let row = &w[(t * 16 + j) * cols..(t * 16 + j + 1) * cols];
            let d = dot(row, x);
            *out = if accumulate { *out + d } else { d };
        }
    });
}

/// Dot product with 16 independent lanes (vectorisable, fixed summation order).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 16];
    let mut ia = a.chunks_exact(16);
    let mut ib = b.chunks_exact(16);
    for (ca, cb) in (&mut ia).zip(&mut ib) {
        for l in 0..16 {
            lanes[l] += ca[l] * cb[l];
        }
    }
    let mut tail = 0.0f32;
    for (x, y) in ia.remainder().iter().zip(ib.remainder()) {
        tail += x * y;
    }
    // Pairwise tree over the lanes: fixed order.
    let mut width = 16;
    while width > 1 {
        width /= 2;
        for l in 0..width {
            lanes[l] += lanes[l + width];
        }
    }
    lanes[0] + tail
}
