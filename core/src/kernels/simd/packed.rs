//! The packed GEMM driver: C\[m,n\] (+)= A\[m,k\] * B\[k,n\], A dense with strides, B from any
//! [`PackB`] source, C row-major at row stride `rsc`.
//!
//! Loops, outermost first: N in blocks of `NC`, K in blocks of `KC` (the B block is packed into
//! NR-wide panels, zero-padded), M in blocks of `MC` (A packed into MR-tall panels, zero-padded),
//! then the MR x NR register tiles. Full tiles go straight to C; edge tiles are computed into a
//! local tile and the valid part copied, so no element outside C is touched.
//!
//! Every C element is the sum over k in KC-blocks of increasing k, whatever the position of its
//! tile: splitting M or N between threads never changes a bit.

use std::prelude::v1::*;

use super::Isa;

/// K block: one B micro-panel (KC x NR floats) stays in L1 while the A panels stream by.
pub const KC: usize = 256;
/// M block (rows of A packed at once).
pub const MC: usize = 128;

/// A source of B that packs itself: writes rows `p0..p0+kc` and columns `j0..j0+cols` of B into
/// `dst` laid out as `dst[p * nr + jj]` (p relative to p0, jj relative to j0), for `cols <= nr`,
/// and zeros in the columns `cols..nr`.
pub trait PackB: Sync {
    /// Writes the block described above into `dst`.
    fn pack(&self, p0: usize, kc: usize, j0: usize, cols: usize, nr: usize, dst: &mut [f32]);
}

/// A dense B with row stride `rs` and column stride `cs`.
pub struct DenseB<'a> {
    /// The elements.
    pub data: &'a [f32],
    /// Distance between rows.
    pub rs: usize,
    /// Distance between columns.
    pub cs: usize,
}

impl PackB for DenseB<'_> {
    fn pack(&self, p0: usize, kc: usize, j0: usize, cols: usize, nr: usize, dst: &mut [f32]) {
        if self.cs == 1 {
            for p in 0..kc {
                let row = &self.data[(p0 + p) * self.rs + j0..][..cols];
                let d = &mut dst[p * nr..(p + 1) * nr];
                d[..cols].copy_from_slice(row);
                d[cols..].fill(0.0);
            }
        } else {
            // Column by column: contiguous reads when rs == 1 (a transposed operand).
            for jj in 0..nr {
                if jj < cols {
                    let base = (j0 + jj) * self.cs + p0 * self.rs;
                    for p in 0..kc {
                        dst[p * nr + jj] = self.data[base + p * self.rs];
                    }
                } else {
                    for p in 0..kc {
                        dst[p * nr + jj] = 0.0;
                    }
                }
            }
        }
    }
}

/// Register tile sizes of a micro-kernel.
#[derive(Clone, Copy)]
struct Tile {
    mr: usize,
    nr: usize,
}

fn tile(isa: Isa) -> Tile {
    match isa {
        Isa::Avx2 => Tile { mr: 6, nr: 16 },
        Isa::Avx512 => Tile { mr: 8, nr: 48 },
    }
}

/// Columns per N block for `isa` (a multiple of its NR; the packed B block is KC x NC).
fn nc(isa: Isa) -> usize {
    tile(isa).nr * 64
}

/// Packs A[i0..i0+mc, p0..p0+kc] into MR-row panels: `out[q*kc*mr + p*mr + r]`, zero past m.
#[allow(clippy::too_many_arguments)]
fn pack_a(a: &[f32], rsa: usize, csa: usize, i0: usize, mc: usize, p0: usize, kc: usize, mr: usize, out: &mut [f32]) {
    for q in 0..mc.div_ceil(mr) {
        let dst = &mut out[q * kc * mr..(q + 1) * kc * mr];
        let rows = (mc - q * mr).min(mr);
        for r in 0..mr {
            if r < rows {
                let base = (i0 + q * mr + r) * rsa + p0 * csa;
                for p in 0..kc {
                    dst[p * mr + r] = a[base + p * csa];
                }
            } else {
                for p in 0..kc {
                    dst[p * mr + r] = 0.0;
                }
            }
        }
    }
}

#[cfg(feature = "std")]
std::thread_local! {
    static BUFFERS: core::cell::RefCell<(Vec<f32>, Vec<f32>)> = const { core::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// Runs `f` with packing buffers of at least the given lengths (thread-local and reused on std
/// builds, so the hot loop never page-faults a fresh allocation).
fn with_buffers<R>(na: usize, nb: usize, f: impl FnOnce(&mut [f32], &mut [f32]) -> R) -> R {
    #[cfg(feature = "std")]
    {
        BUFFERS.with(|cell| match cell.try_borrow_mut() {
            Ok(mut bufs) => {
                let (pa, pb) = &mut *bufs;
                if pa.len() < na {
                    pa.resize(na, 0.0);
                }
                if pb.len() < nb {
                    pb.resize(nb, 0.0);
                }
                f(&mut pa[..na], &mut pb[..nb])
            }
            // Re-entered from inside `f` (cannot happen today): use fresh buffers.
            Err(_) => f(&mut vec![0.0; na], &mut vec![0.0; nb]),
        })
    }
    #[cfg(not(feature = "std"))]
    {
        f(&mut vec![0.0; na], &mut vec![0.0; nb])
    }
}

/// Runs the micro-kernel of `isa` on one tile.
///
/// # Safety
/// `isa` is available; `ap` holds kc*mr and `bp` kc*nr floats; `c` is valid for an mr x nr
/// tile at row stride `rsc`.
#[allow(clippy::too_many_arguments)]
unsafe fn micro(isa: Isa, kc: usize, ap: *const f32, bp: *const f32, c: *mut f32, rsc: usize, load_c: bool) {
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: forwarded.
        Isa::Avx2 => unsafe { super::avx2::kernel_6x16(kc, ap, bp, c, rsc, load_c) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: forwarded.
        Isa::Avx512 => unsafe { super::avx512::kernel_8x48(kc, ap, bp, c, rsc, load_c) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => {
            let _ = (kc, ap, bp, c, rsc, load_c);
            unreachable!("no SIMD micro-kernel on this architecture")
        }
    }
}

/// C (+)= A * B with `isa`'s micro-kernel.
///
/// # Safety
/// `isa` is available; A's strided extents lie inside `a`; `b` can pack rows 0..k and columns
/// 0..n; `c` is valid for m rows of n elements at stride `rsc`; no other thread writes those.
#[allow(clippy::too_many_arguments)]
pub unsafe fn gemm(
    isa: Isa,
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &dyn PackB,
    c: *mut f32,
    rsc: usize,
    accumulate: bool,
) {
    if m == 0 || n == 0 {
        return;
    }
    let Tile { mr, nr } = tile(isa);
    let nc_max = nc(isa);
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                // SAFETY: row i of C is valid (caller).
                unsafe { core::slice::from_raw_parts_mut(c.add(i * rsc), n) }.fill(0.0);
            }
        }
        return;
    }
    let kc_max = k.min(KC);
    let mc_max = m.min(MC).div_ceil(mr) * mr;
    let nb_max = n.min(nc_max).div_ceil(nr) * nr;
    with_buffers(mc_max * kc_max, nb_max * kc_max, |pa, pb| {
        let mut edge = [0.0f32; 8 * 48];
        for j0 in (0..n).step_by(nc_max) {
            let ncur = (n - j0).min(nc_max);
            let panels_b = ncur.div_ceil(nr);
            for p0 in (0..k).step_by(KC) {
                let kc = (k - p0).min(KC);
                for q in 0..panels_b {
                    let cols = (ncur - q * nr).min(nr);
                    b.pack(p0, kc, j0 + q * nr, cols, nr, &mut pb[q * kc * nr..(q + 1) * kc * nr]);
                }
                let load_c = accumulate || p0 > 0;
                for i0 in (0..m).step_by(MC) {
                    let mc = (m - i0).min(MC);
                    pack_a(a, rsa, csa, i0, mc, p0, kc, mr, pa);
                    for q in 0..panels_b {
                        let cols = (ncur - q * nr).min(nr);
                        let bp = pb[q * kc * nr..].as_ptr();
                        for r in 0..mc.div_ceil(mr) {
                            let rows = (mc - r * mr).min(mr);
                            let ap = pa[r * kc * mr..].as_ptr();
                            // SAFETY: (i0 + r*mr, j0 + q*nr) is inside C; full tiles are written
                            // in place, edge tiles through `edge` and copied within rows x cols.
                            unsafe {
                                let ct = c.add((i0 + r * mr) * rsc + j0 + q * nr);
                                if rows == mr && cols == nr {
                                    micro(isa, kc, ap, bp, ct, rsc, load_c);
                                } else {
                                    micro(isa, kc, ap, bp, edge.as_mut_ptr(), nr, false);
                                    for rr in 0..rows {
                                        let crow = core::slice::from_raw_parts_mut(ct.add(rr * rsc), cols);
                                        let erow = &edge[rr * nr..rr * nr + cols];
                                        if load_c {
                                            for (d, s) in crow.iter_mut().zip(erow) {
                                                *d += *s;
                                            }
                                        } else {
                                            crow.copy_from_slice(erow);
                                        }
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    })
}
