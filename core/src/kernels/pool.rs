//! Fast 2x2 stride-2 max pooling, parallel over planes. Same contract as
//! `reference::maxpool2_forward` / `maxpool2_backward`: `argmax[o]` is the window position
//! (0..4, row-major: 2*dy + dx) of the chosen input; ties go to the first.

use super::par;

/// Planes per parallel task.
const PLANES_PER_TASK: usize = 8;

pub fn maxpool2_forward(
    planes: usize,
    h: usize,
    w: usize,
    x: &[f32],
    y: &mut [f32],
    argmax: &mut [u8],
) {
    let (oh, ow) = (h / 2, w / 2);
    assert!(x.len() == planes * h * w && y.len() == planes * oh * ow && argmax.len() == y.len());
    let olen = oh * ow;
    par::for_each_chunk_pair_mut(
        y,
        PLANES_PER_TASK * olen,
        argmax,
        PLANES_PER_TASK * olen,
        |t, yc, ac| {
            for (j, (yp, ap)) in yc
                .chunks_exact_mut(olen)
                .zip(ac.chunks_exact_mut(olen))
                .enumerate()
            {
                let pl = t * PLANES_PER_TASK + j;
                let xp = &x[pl * h * w..(pl + 1) * h * w];
                for oy in 0..oh {
                    let r0 = &xp[2 * oy * w..2 * oy * w + w];
                    let r1 = &xp[(2 * oy + 1) * w..(2 * oy + 1) * w + w];
                    for ox in 0..ow {
                        let c = [r0[2 * ox], r0[2 * ox + 1], r1[2 * ox], r1[2 * ox + 1]];
                        let mut best = 0usize;
                        for i in 1..4 {
                            if c[i] > c[best] {
                                best = i;
                            }
                        }
                        yp[oy * ow + ox] = c[best];
                        ap[oy * ow + ox] = best as u8;
                    }
                }
            }
        },
    );
}

/// dx += dy routed to each window's chosen input.
pub fn maxpool2_backward(
    planes: usize,
    h: usize,
    w: usize,
    argmax: &[u8],
    dy: &[f32],
    dx: &mut [f32],
) {
    let (oh, ow) = (h / 2, w / 2);
    assert!(dx.len() == planes * h * w && dy.len() == planes * oh * ow && argmax.len() == dy.len());
    let olen = oh * ow;
    par::for_each_chunk_mut(dx, PLANES_PER_TASK * h * w, |t, dxc| {
        for (j, dxp) in dxc.chunks_exact_mut(h * w).enumerate() {
            let pl = t * PLANES_PER_TASK + j;
            let (ap, gp) = (
                &argmax[pl * olen..(pl + 1) * olen],
                &dy[pl * olen..(pl + 1) * olen],
            );
            for oy in 0..oh {
                for ox in 0..ow {
                    let a = ap[oy * ow + ox] as usize;
                    dxp[(2 * oy + a / 2) * w + 2 * ox + a % 2] += gp[oy * ow + ox];
                }
            }
        }
    });
}
