//! Packed AVX-512 SGEMM in the Goto/BLIS style.
//!
//! Loops, outermost first: N in blocks of NC, K in blocks of KC (B block packed into NR-wide
//! panels), M in blocks of MC (A block packed into MR-tall panels), then the NR x MR register
//! tiles. The micro-kernel keeps an 8 x 48 tile of C in 24 zmm registers: per k step it loads 3
//! vectors of B, broadcasts 8 scalars of A and issues 24 FMAs. Edges are handled by zero padding
//! in the packed panels and masked loads/stores of C, so no element outside C is touched.
//!
//! Each C element is a sum over k in blocks of KC, in increasing k, the same whatever the
//! M/N position of its tile: splitting M or N between threads does not change any bit.

use core::arch::x86_64::*;
use std::prelude::v1::*;

const MR: usize = 8;
const NR: usize = 48;
const KC: usize = 256;
const MC: usize = 128;
const NC: usize = 48 * 40;

/// Packs A[i0..i0+mc, p0..p0+kc] into MR-row panels: panel q holds, for each k, MR consecutive
/// rows (zero past m).
#[allow(clippy::too_many_arguments)]
unsafe fn pack_a(
    a: *const f32,
    rsa: usize,
    csa: usize,
    i0: usize,
    mc: usize,
    p0: usize,
    kc: usize,
    out: &mut [f32],
) {
    let panels = mc.div_ceil(MR);
    for q in 0..panels {
        let dst = &mut out[q * kc * MR..(q + 1) * kc * MR];
        let rows = (mc - q * MR).min(MR);
        for r in 0..MR {
            if r < rows {
                let base = (i0 + q * MR + r) * rsa + p0 * csa;
                for p in 0..kc {
                    // SAFETY: inside A by the caller's extent check.
                    dst[p * MR + r] = unsafe { *a.add(base + p * csa) };
                }
            } else {
                for p in 0..kc {
                    dst[p * MR + r] = 0.0;
                }
            }
        }
    }
}

/// Packs B[p0..p0+kc, j0..j0+nc] into NR-column panels: panel q holds, for each k, NR
/// consecutive columns (zero past n).
#[allow(clippy::too_many_arguments)]
unsafe fn pack_b(
    b: *const f32,
    rsb: usize,
    csb: usize,
    p0: usize,
    kc: usize,
    j0: usize,
    nc: usize,
    out: &mut [f32],
) {
    let panels = nc.div_ceil(NR);
    for q in 0..panels {
        let dst = &mut out[q * kc * NR..(q + 1) * kc * NR];
        let cols = (nc - q * NR).min(NR);
        let jb = j0 + q * NR;
        if csb == 1 {
            for p in 0..kc {
                // SAFETY: inside B by the caller's extent check.
                let src = unsafe { core::slice::from_raw_parts(b.add((p0 + p) * rsb + jb), cols) };
                let d = &mut dst[p * NR..(p + 1) * NR];
                d[..cols].copy_from_slice(src);
                d[cols..].fill(0.0);
            }
        } else {
            // Transposing gather: walk each column along k (contiguous when rsb == 1).
            for jj in 0..NR {
                if jj < cols {
                    let base = (jb + jj) * csb + p0 * rsb;
                    for p in 0..kc {
                        // SAFETY: inside B by the caller's extent check.
                        dst[p * NR + jj] = unsafe { *b.add(base + p * rsb) };
                    }
                } else {
                    for p in 0..kc {
                        dst[p * NR + jj] = 0.0;
                    }
                }
            }
        }
    }
}

/// Column masks for the three 16-lane vectors of a tile with `cols` valid columns.
#[inline(always)]
fn col_masks(cols: usize) -> [__mmask16; 3] {
    let m = |lo: usize| -> __mmask16 {
        if cols >= lo + 16 {
            0xFFFF
        } else if cols <= lo {
            0
        } else {
            ((1u32 << (cols - lo)) - 1) as __mmask16
        }
    };
    [m(0), m(16), m(32)]
}

/// The 8 x 48 micro-kernel. `ap`: kc x MR packed, `bp`: kc x NR packed, `c`: pointer to the
/// tile's top-left element, `rows`/`cols`: the valid part of the tile. If `load_c`, the tile's
/// current values are added.
///
/// # Safety
/// AVX-512F present; `ap`/`bp` hold kc*MR / kc*NR floats; C valid for rows x cols at stride rsc.
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn kernel_8x48(
    kc: usize,
    ap: *const f32,
    bp: *const f32,
    c: *mut f32,
    rsc: usize,
    rows: usize,
    cols: usize,
    load_c: bool,
) {
    let mut acc = [[_mm512_setzero_ps(); 3]; MR];
    let mut a = ap;
    let mut b = bp;
    // SAFETY (whole body): pointer arithmetic stays inside the packed panels and the C tile, as
    // documented above.
    unsafe {
        for _ in 0..kc {
            let b0 = _mm512_loadu_ps(b);
            let b1 = _mm512_loadu_ps(b.add(16));
            let b2 = _mm512_loadu_ps(b.add(32));
            for (r, row) in acc.iter_mut().enumerate() {
                let av = _mm512_set1_ps(*a.add(r));
                row[0] = _mm512_fmadd_ps(av, b0, row[0]);
                row[1] = _mm512_fmadd_ps(av, b1, row[1]);
                row[2] = _mm512_fmadd_ps(av, b2, row[2]);
            }
            a = a.add(MR);
            b = b.add(NR);
        }
        let masks = col_masks(cols);
        for (r, row) in acc.iter().enumerate().take(rows) {
            let cr = c.add(r * rsc);
            for v in 0..3 {
                let mut x = row[v];
                if load_c {
                    x = _mm512_add_ps(x, _mm512_maskz_loadu_ps(masks[v], cr.add(16 * v)));
                }
                _mm512_mask_storeu_ps(cr.add(16 * v), masks[v], x);
            }
        }
    }
}

#[cfg(feature = "std")]
std::thread_local! {
    static PACK: core::cell::RefCell<(Vec<f32>, Vec<f32>)> = const { core::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// Runs `f` with packing buffers of at least the given sizes (thread-local and reused on std
/// builds, so the hot loop does not page-fault fresh allocations).
fn with_buffers<R>(na: usize, nb: usize, f: impl FnOnce(&mut [f32], &mut [f32]) -> R) -> R {
    #[cfg(feature = "std")]
    {
        PACK.with(|cell| {
            let mut bufs = cell.borrow_mut();
            let (pa, pb) = &mut *bufs;
            if pa.len() < na {
                pa.resize(na, 0.0);
            }
            if pb.len() < nb {
                pb.resize(nb, 0.0);
            }
            f(&mut pa[..na], &mut pb[..nb])
        })
    }
    #[cfg(not(feature = "std"))]
    {
        let mut pa = vec![0.0f32; na];
        let mut pb = vec![0.0f32; nb];
        f(&mut pa, &mut pb)
    }
}

/// C (+)= A * B. See `super::sgemm_avx512` for the contract.
///
/// # Safety
/// Extents checked by the caller; AVX-512F present.
#[allow(clippy::too_many_arguments)]
pub unsafe fn sgemm(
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
    let kc_max = k.min(KC);
    let mc_max = m.min(MC).div_ceil(MR) * MR;
    let nc_max = n.min(NC).div_ceil(NR) * NR;
    with_buffers(mc_max * kc_max, nc_max * kc_max, |pa, pb| {
        let cp = c;
        for j0 in (0..n).step_by(NC) {
            let nc = (n - j0).min(NC);
            for p0 in (0..k).step_by(KC) {
                let kc = (k - p0).min(KC);
                // SAFETY: extents checked by the caller.
                unsafe { pack_b(b, rsb, csb, p0, kc, j0, nc, pb) };
                let load_c = accumulate || p0 > 0;
                for i0 in (0..m).step_by(MC) {
                    let mc = (m - i0).min(MC);
                    // SAFETY: extents checked by the caller.
                    unsafe { pack_a(a, rsa, csa, i0, mc, p0, kc, pa) };
                    for jq in 0..nc.div_ceil(NR) {
                        let cols = (nc - jq * NR).min(NR);
                        for iq in 0..mc.div_ceil(MR) {
                            let rows = (mc - iq * MR).min(MR);
                            // SAFETY: the tile lies inside C (rows/cols clipped to m/n; extents
                            // checked by the caller); panels hold kc*MR / kc*NR floats.
                            unsafe {
                                kernel_8x48(
                                    kc,
                                    pa.as_ptr().add(iq * kc * MR),
                                    pb.as_ptr().add(jq * kc * NR),
                                    cp.add((i0 + iq * MR) * rsc + j0 + jq * NR),
                                    rsc,
                                    rows,
                                    cols,
                                    load_c,
                                );
                            }
                        }
                    }
                }
            }
        }
    })
}
