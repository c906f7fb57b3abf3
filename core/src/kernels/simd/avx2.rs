//! The AVX2 + FMA micro-kernel: a 6 x 16 tile of C in 12 ymm accumulators. Per k step: 2 loads
//! of B, 6 broadcasts of A, 12 FMAs: 15 of the 16 ymm registers, so nothing spills (a 4 x 24
//! tile needs all 16 and LLVM spills an accumulator).

use core::arch::x86_64::*;

const MR: usize = 6;
const NR: usize = 16;

/// C[6 x 16] (+)= A panel (kc x 6) * B panel (kc x 16).
///
/// # Safety
/// AVX2 and FMA present; `ap` holds kc*6 and `bp` kc*16 floats; `c` is valid for a 6 x 16
/// tile at row stride `rsc`.
#[target_feature(enable = "avx2,fma")]
pub unsafe fn kernel_6x16(kc: usize, ap: *const f32, bp: *const f32, c: *mut f32, rsc: usize, load_c: bool) {
    let mut acc = [[_mm256_setzero_ps(); 2]; MR];
    // SAFETY (whole body): offsets stay inside the panels and the tile, as documented.
    unsafe {
        let (mut a, mut b) = (ap, bp);
        for _ in 0..kc {
            let b0 = _mm256_loadu_ps(b);
            let b1 = _mm256_loadu_ps(b.add(8));
            for (r, row) in acc.iter_mut().enumerate() {
                let av = _mm256_broadcast_ss(&*a.add(r));
                row[0] = _mm256_fmadd_ps(av, b0, row[0]);
                row[1] = _mm256_fmadd_ps(av, b1, row[1]);
            }
            a = a.add(MR);
            b = b.add(NR);
        }
        for (r, row) in acc.iter().enumerate() {
            let cr = c.add(r * rsc);
            for (v, &x) in row.iter().enumerate() {
                let p = cr.add(8 * v);
                let y = if load_c { _mm256_add_ps(x, _mm256_loadu_ps(p)) } else { x };
                _mm256_storeu_ps(p, y);
            }
        }
    }
}
