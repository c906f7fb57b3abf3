//! The packed GEMM driver: C\[m,n\] (+)= A\[m,k\] * B\[k,n\], A dense with strides, B from any
//! [`PackB`] source, C row-major at row stride `rsc`.
//!
//! Loops, outermost first: N in blocks of `NC`, K in blocks of `KC` (the B block is packed into
//! NR-wide panels, zero-padded), M in blocks of `MC` (A packed into MR-tall panels, zero-padded),
//! then the MR x NR register tiles. For m <= `MC` (every HomographyNet layer) A is packed once
//! and each B panel right before its tiles instead (`gemm_small_m`). Full tiles go straight to
//! C; edge tiles are computed into a local tile and the valid part copied, so no element outside
//! C is touched.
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
            // A transposed operand (rs == 1, each column contiguous) in whole 16 x 16 blocks by
            // register transposes where the CPU has AVX-512F; the rest below, column by column.
            #[cfg(target_arch = "x86_64")]
            let (kc0, cols0) = if self.rs == 1 && nr.is_multiple_of(16) && super::available(Isa::Avx512) {
                let (kc0, cols0) = (kc - kc % 16, cols - cols % 16);
                let src = &self.data[j0 * self.cs + p0..];
                // SAFETY: AVX-512F is available; columns j0.. hold rows p0..p0+kc0 (the source
                // covers rows 0..k of columns 0..n), dst kc rows of nr.
                unsafe { super::avx512::pack_transposed(src, self.cs, kc0, cols0, nr, dst) };
                (kc0, cols0)
            } else {
                (0, 0)
            };
            #[cfg(not(target_arch = "x86_64"))]
            let (kc0, cols0) = (0, 0);
            for jj in 0..nr {
                if jj < cols {
                    // Rows kc0.. of the columns the transposes packed, every row of the others.
                    let first = if jj < cols0 { kc0 } else { 0 };
                    let base = (j0 + jj) * self.cs + p0 * self.rs;
                    for p in first..kc {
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

/// Floats of slack a packing buffer carries so that its used part can start on a 64-byte line.
const ALIGN_SLACK: usize = 16;

/// The part of `buf` (of at least `len + ALIGN_SLACK` floats) that starts on a 64-byte boundary:
/// a 512-bit panel load that straddles two cache lines costs two loads.
fn aligned(buf: &mut [f32], len: usize) -> &mut [f32] {
    let skip = buf.as_ptr().align_offset(64).min(ALIGN_SLACK);
    &mut buf[skip..skip + len]
}

/// Runs `f` with packing buffers of at least the given lengths, each starting on a 64-byte line
/// (thread-local and reused on std builds, so the hot loop never page-faults a fresh allocation).
fn with_buffers<R>(na: usize, nb: usize, f: impl FnOnce(&mut [f32], &mut [f32]) -> R) -> R {
    let (ta, tb) = (na + ALIGN_SLACK, nb + ALIGN_SLACK);
    #[cfg(feature = "std")]
    {
        BUFFERS.with(|cell| match cell.try_borrow_mut() {
            Ok(mut bufs) => {
                let (pa, pb) = &mut *bufs;
                if pa.len() < ta {
                    pa.resize(ta, 0.0);
                }
                if pb.len() < tb {
                    pb.resize(tb, 0.0);
                }
                f(aligned(pa, na), aligned(pb, nb))
            }
            // Re-entered from inside `f` (cannot happen today): use fresh buffers.
            Err(_) => f(aligned(&mut vec![0.0; ta], na), aligned(&mut vec![0.0; tb], nb)),
        })
    }
    #[cfg(not(feature = "std"))]
    {
        f(aligned(&mut vec![0.0; ta], na), aligned(&mut vec![0.0; tb], nb))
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
    if m <= MC {
        // SAFETY: forwarded.
        unsafe { gemm_small_m(isa, m, n, k, a, rsa, csa, b, c, rsc, accumulate) };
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
                        // SAFETY: the panel's columns j0 + q*nr .. + cols are inside C.
                        unsafe {
                            column_panel(
                                isa,
                                mc,
                                kc,
                                pa,
                                bp,
                                c.add(i0 * rsc + j0 + q * nr),
                                rsc,
                                cols,
                                load_c,
                                &mut edge,
                            )
                        };
                    }
                }
            }
        }
    })
}

/// The packed A bytes up to which [`gemm_small_m`] keeps all of A packed at once (half of the
/// smallest L2 the kernels are tuned for: 512 KB on Zen 1, 2 MB on Sapphire Rapids).
const RESIDENT_A_BYTES: usize = 256 * 1024;

/// The driver for m <= MC (every convolution and FC layer of HomographyNet): A packed once per K
/// block (or once in all, if it fits in [`RESIDENT_A_BYTES`]), and each NR-wide B panel packed
/// right before the tiles that use it, so it is still in L1; no KC x NC block of B is ever
/// packed (at NC = 3,072 columns it is 3 MB, more than L2). Same sums in the same order as the
/// general driver: KC blocks of increasing k, accumulated in C.
///
/// # Safety
/// As [`gemm`], with 0 < m <= MC and k > 0.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_small_m(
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
    let Tile { mr, nr } = tile(isa);
    let kc_max = k.min(KC);
    let m_pad = m.div_ceil(mr) * mr;
    let blocks = k.div_ceil(KC);
    let resident = m_pad * k * 4 <= RESIDENT_A_BYTES;
    let a_len = if resident { m_pad * k } else { m_pad * kc_max };
    with_buffers(a_len, nr * kc_max, |pa, pb| {
        let mut edge = [0.0f32; 8 * 48];
        if resident {
            // pa holds block t at t * m_pad * KC (panels of that block, kc-long each).
            for t in 0..blocks {
                let (p0, kc) = (t * KC, (k - t * KC).min(KC));
                pack_a(a, rsa, csa, 0, m, p0, kc, mr, &mut pa[t * m_pad * KC..]);
            }
            for j0 in (0..n).step_by(nr) {
                let cols = (n - j0).min(nr);
                for t in 0..blocks {
                    let (p0, kc) = (t * KC, (k - t * KC).min(KC));
                    b.pack(p0, kc, j0, cols, nr, &mut pb[..kc * nr]);
                    // SAFETY: columns j0..j0+cols are inside C.
                    unsafe {
                        column_panel(
                            isa,
                            m,
                            kc,
                            &pa[t * m_pad * KC..],
                            pb.as_ptr(),
                            c.add(j0),
                            rsc,
                            cols,
                            accumulate || t > 0,
                            &mut edge,
                        )
                    };
                }
            }
        } else {
            for t in 0..blocks {
                let (p0, kc) = (t * KC, (k - t * KC).min(KC));
                pack_a(a, rsa, csa, 0, m, p0, kc, mr, pa);
                for j0 in (0..n).step_by(nr) {
                    let cols = (n - j0).min(nr);
                    b.pack(p0, kc, j0, cols, nr, &mut pb[..kc * nr]);
                    // SAFETY: columns j0..j0+cols are inside C.
                    unsafe {
                        column_panel(isa, m, kc, pa, pb.as_ptr(), c.add(j0), rsc, cols, accumulate || t > 0, &mut edge)
                    };
                }
            }
        }
    })
}

/// The NR (register tile width, columns of one B panel) of `isa`'s micro-kernel: the width of
/// the panels [`gemm_panels`] takes.
pub fn panel_width(isa: Isa) -> usize {
    tile(isa).nr
}

/// An A matrix packed once, in the layout the small-m driver keeps resident (K block t at
/// `t * m_pad * KC`, MR-row panels of that block's kc each), for a caller that multiplies the
/// same A by many B (the 16 transformed matrices of a Winograd convolution, per tile block).
pub struct PackedA {
    isa: Isa,
    m: usize,
    k: usize,
    m_pad: usize,
    data: Vec<f32>,
}

impl PackedA {
    /// Packs A\[m, k\] (element (i, p) at `a[i * rsa + p * csa]`) for `isa`'s micro-kernel.
    ///
    /// # Panics
    /// If m or k is zero or A is too short for its strides.
    pub fn new(isa: Isa, m: usize, k: usize, a: &[f32], rsa: usize, csa: usize) -> PackedA {
        assert!(m > 0 && k > 0 && (m - 1) * rsa + (k - 1) * csa < a.len(), "PackedA: A too short");
        let mr = tile(isa).mr;
        let m_pad = m.div_ceil(mr) * mr;
        let mut data = vec![0.0f32; m_pad * k];
        for t in 0..k.div_ceil(KC) {
            let (p0, kc) = (t * KC, (k - t * KC).min(KC));
            pack_a(a, rsa, csa, 0, m, p0, kc, mr, &mut data[t * m_pad * KC..]);
        }
        PackedA { isa, m, k, m_pad, data }
    }
}

/// C\[m, n\] (+)= A * B for an A packed by [`PackedA`] and a B already in panel layout: the
/// panel of columns `q * nr .. q * nr + nr` (nr = [`panel_width`]) at `b[q * k * nr..]`, its row
/// p at `p * nr` (columns past n are read but their results dropped). The same sums in the same
/// order as [`gemm`] (KC blocks of increasing k, accumulated in C), with no packing at all.
///
/// # Safety
/// `pa`'s ISA is available; `b` holds `n.div_ceil(nr) * k * nr` floats; `c` is valid for m rows
/// of n elements at stride `rsc`; no other thread writes those.
pub unsafe fn gemm_panels(pa: &PackedA, n: usize, b: &[f32], c: *mut f32, rsc: usize, accumulate: bool) {
    let (isa, m, k) = (pa.isa, pa.m, pa.k);
    let Tile { nr, .. } = tile(isa);
    assert!(b.len() >= n.div_ceil(nr) * k * nr, "gemm_panels: B too short");
    let mut edge = [0.0f32; 8 * 48];
    for (q, j0) in (0..n).step_by(nr).enumerate() {
        let cols = (n - j0).min(nr);
        for t in 0..k.div_ceil(KC) {
            let (p0, kc) = (t * KC, (k - t * KC).min(KC));
            let bp = b[(q * k + p0) * nr..].as_ptr();
            // SAFETY: columns j0..j0+cols are inside C; the panel rows p0..p0+kc lie inside b.
            unsafe {
                column_panel(
                    isa,
                    m,
                    kc,
                    &pa.data[t * pa.m_pad * KC..],
                    bp,
                    c.add(j0),
                    rsc,
                    cols,
                    accumulate || t > 0,
                    &mut edge,
                )
            };
        }
    }
}

/// Runs the micro-kernel down one B panel: rows 0..mc of C (A packed in MR-row panels of kc at
/// `pa`) times the kc x NR panel at `bp`, into C at `ct` (columns 0..cols valid). Full tiles go
/// straight to C; edge tiles through `edge`.
///
/// # Safety
/// `isa` is available; `pa` holds the panels; `bp` kc*nr floats; C valid for mc rows x cols.
#[allow(clippy::too_many_arguments)]
unsafe fn column_panel(
    isa: Isa,
    mc: usize,
    kc: usize,
    pa: &[f32],
    bp: *const f32,
    ct: *mut f32,
    rsc: usize,
    cols: usize,
    load_c: bool,
    edge: &mut [f32; 8 * 48],
) {
    let Tile { mr, nr } = tile(isa);
    for r in 0..mc.div_ceil(mr) {
        let rows = (mc - r * mr).min(mr);
        let ap = pa[r * kc * mr..].as_ptr();
        // SAFETY: the tile's rows lie inside C (caller); edge tiles are copied within rows x cols.
        unsafe {
            let ct = ct.add(r * mr * rsc);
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A transposed B (columns contiguous) packs to the same panel as its plain copy (rows
    /// contiguous), element for element: whole 16 x 16 blocks (register transposes on AVX-512F)
    /// and the remainders.
    #[test]
    fn transposed_pack_equals_plain_pack() {
        let (k, n, nr) = (300, 110, 48);
        let bt: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.37).sin()).collect(); // column j at j * k
        let plain: Vec<f32> = (0..k * n).map(|i| bt[(i % n) * k + i / n]).collect(); // row p at p * n
        let (t, d) = (DenseB { data: &bt, rs: 1, cs: k }, DenseB { data: &plain, rs: n, cs: 1 });
        for &(p0, kc, j0, cols) in &[(0, 256, 0, 48), (256, 44, 48, 48), (3, 37, 96, 14), (16, 32, 5, 33)] {
            let (mut a, mut b) = (vec![f32::NAN; kc * nr], vec![f32::NAN; kc * nr]);
            t.pack(p0, kc, j0, cols, nr, &mut a);
            d.pack(p0, kc, j0, cols, nr, &mut b);
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "block {p0} {kc} {j0} {cols}");
        }
    }
}
