//! Fast 2x2 stride-2 max pooling, parallel over planes. Same contract as
//! `reference::maxpool2_forward` / `maxpool2_backward`: `argmax[o]` is the window position
//! (0..4, row-major: 2*dy + dx) of the chosen input; ties go to the first.

use super::GradOut;
use crate::kernels::par;

/// Planes per parallel task.
const PLANES_PER_TASK: usize = 8;

/// 2x2 max pool, stride 2, over `planes` planes of h x w (even): y gets the maxima, `argmax` which of the 4 inputs (0..4, row-major) won; ties go to the first.
pub fn maxpool2_forward(planes: usize, h: usize, w: usize, x: &[f32], y: &mut [f32], argmax: &mut [u8]) {
    let (oh, ow) = (h / 2, w / 2);
    assert!(x.len() == planes * h * w && y.len() == planes * oh * ow && argmax.len() == y.len());
    let olen = oh * ow;
    par::for_each_chunk_pair_mut(y, PLANES_PER_TASK * olen, argmax, PLANES_PER_TASK * olen, |t, yc, ac| {
        for (j, (yp, ap)) in yc.chunks_exact_mut(olen).zip(ac.chunks_exact_mut(olen)).enumerate() {
            let pl = t * PLANES_PER_TASK + j;
            let xp = &x[pl * h * w..(pl + 1) * h * w];
            for oy in 0..oh {
                let r0 = &xp[2 * oy * w..2 * oy * w + w];
                let r1 = &xp[(2 * oy + 1) * w..(2 * oy + 1) * w + w];
                for ox in 0..ow {
                    // Branch-free selects (the winning position is data-dependent and random, so branches
                    // mispredict); strict `>` keeps the first of equal values.
                    let (a, b, c, d) = (r0[2 * ox], r0[2 * ox + 1], r1[2 * ox], r1[2 * ox + 1]);
                    let (top, top_i) = if b > a { (b, 1u8) } else { (a, 0u8) };
                    let (bot, bot_i) = if d > c { (d, 3u8) } else { (c, 2u8) };
                    let (v, i) = if bot > top { (bot, bot_i) } else { (top, top_i) };
                    yp[oy * ow + ox] = v;
                    ap[oy * ow + ox] = i;
                }
            }
        }
    });
}

/// dx += dy routed to each window's chosen input (or, with `GradOut::Overwrite`, dx = that
/// routing with zeros everywhere else, written in one pass).
pub fn maxpool2_backward(planes: usize, h: usize, w: usize, argmax: &[u8], dy: &[f32], dx: GradOut<&mut [f32]>) {
    let overwrite = dx.is_overwrite();
    let dx = dx.into_inner();
    let (oh, ow) = (h / 2, w / 2);
    assert!(dx.len() == planes * h * w && dy.len() == planes * oh * ow && argmax.len() == dy.len());
    let olen = oh * ow;
    par::for_each_chunk_mut(dx, PLANES_PER_TASK * h * w, |t, dxc| {
        for (j, dxp) in dxc.chunks_exact_mut(h * w).enumerate() {
            let pl = t * PLANES_PER_TASK + j;
            let (ap, gp) = (&argmax[pl * olen..(pl + 1) * olen], &dy[pl * olen..(pl + 1) * olen]);
            if overwrite {
                dxp.fill(0.0);
            }
            for oy in 0..oh {
                for ox in 0..ow {
                    let a = ap[oy * ow + ox] as usize;
                    dxp[(2 * oy + a / 2) * w + 2 * ox + a % 2] += gp[oy * ow + ox];
                }
            }
        }
    });
}
