//! The AVX-512F micro-kernel: an 8 x 48 tile of C in 24 zmm accumulators. Per k step: 3 loads
//! of B, 8 broadcasts of A, 24 FMAs. Same contract as the AVX2 kernel (the driver handles edges).

use core::arch::x86_64::*;

const MR: usize = 8;
const NR: usize = 48;

/// C[8 x 48] (+)= A panel (kc x 8) * B panel (kc x 48).
///
/// # Safety
/// AVX-512F present; `ap` holds kc*8 and `bp` kc*48 floats; `c` is valid for an 8 x 48 tile
/// at row stride `rsc`.
#[target_feature(enable = "avx512f")]
pub unsafe fn kernel_8x48(kc: usize, ap: *const f32, bp: *const f32, c: *mut f32, rsc: usize, load_c: bool) {
    let mut acc = [[_mm512_setzero_ps(); 3]; MR];
    // SAFETY (whole body): offsets stay inside the panels and the tile, as documented.
    unsafe {
        let (mut a, mut b) = (ap, bp);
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
        for (r, row) in acc.iter().enumerate() {
            let cr = c.add(r * rsc);
            for (v, &x) in row.iter().enumerate() {
                let p = cr.add(16 * v);
                let y = if load_c { _mm512_add_ps(x, _mm512_loadu_ps(p)) } else { x };
                _mm512_storeu_ps(p, y);
            }
        }
    }
}
