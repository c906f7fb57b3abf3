//! Lowering convolution to GEMM. For one sample x [C, H, W], `im2col` writes the matrix
//! col [K = C*KH*KW, P = OH*OW] with col[(c, ky, kx), (oy, ox)] = x[c, oy*s+ky-p, ox*s+kx-p]
//! (0 in the padding), so that y = W[M, K] * col. `col2im` is its adjoint: dx += col^T-scatter.

use super::ConvShape;

/// The range of output coordinates o in 0..out for which o*stride + tap - pad lies in 0..size.
#[inline]
fn valid_range(out: usize, size: usize, stride: usize, tap: usize, pad: usize) -> (usize, usize) {
    // o*stride + tap >= pad  <=>  o >= ceil((pad - tap) / stride)
    let lo = if tap >= pad {
        0
    } else {
        (pad - tap).div_ceil(stride)
    };
    // o*stride + tap - pad <= size - 1  <=>  o <= (size - 1 + pad - tap) / stride
    let hi = if size + pad > tap {
        ((size - 1 + pad - tap) / stride + 1).min(out)
    } else {
        0
    };
    (lo.min(hi), hi)
}

/// Fills `col` ([K, P], row-major) from one sample `x` ([C, H, W]).
pub fn im2col(s: &ConvShape, x: &[f32], col: &mut [f32]) {
    let p = s.pixels();
    debug_assert!(x.len() >= s.c * s.h * s.w && col.len() >= s.k() * p);
    for c in 0..s.c {
        let plane = &x[c * s.h * s.w..(c + 1) * s.h * s.w];
        for ky in 0..s.kh {
            let (y0, y1) = valid_range(s.oh, s.h, s.stride, ky, s.pad);
            for kx in 0..s.kw {
                let (x0, x1) = valid_range(s.ow, s.w, s.stride, kx, s.pad);
                let row = &mut col[((c * s.kh + ky) * s.kw + kx) * p..][..p];
                row[..y0 * s.ow].fill(0.0);
                row[y1 * s.ow..].fill(0.0);
                for oy in y0..y1 {
                    let iy = oy * s.stride + ky - s.pad;
                    let dst = &mut row[oy * s.ow..(oy + 1) * s.ow];
                    dst[..x0].fill(0.0);
                    dst[x1..].fill(0.0);
                    let src = &plane[iy * s.w..(iy + 1) * s.w];
                    if s.stride == 1 {
                        let ix0 = x0 + kx - s.pad;
                        dst[x0..x1].copy_from_slice(&src[ix0..ix0 + (x1 - x0)]);
                    } else {
                        for ox in x0..x1 {
                            dst[ox] = src[ox * s.stride + kx - s.pad];
                        }
                    }
                }
            }
        }
    }
}

/// dx ([C, H, W], one sample) += the scatter of `col` ([K, P]): the adjoint of `im2col`.
pub fn col2im(s: &ConvShape, col: &[f32], dx: &mut [f32]) {
    let p = s.pixels();
    debug_assert!(dx.len() >= s.c * s.h * s.w && col.len() >= s.k() * p);
    for c in 0..s.c {
        let plane = &mut dx[c * s.h * s.w..(c + 1) * s.h * s.w];
        for ky in 0..s.kh {
            let (y0, y1) = valid_range(s.oh, s.h, s.stride, ky, s.pad);
            for kx in 0..s.kw {
                let (x0, x1) = valid_range(s.ow, s.w, s.stride, kx, s.pad);
                let row = &col[((c * s.kh + ky) * s.kw + kx) * p..][..p];
                for oy in y0..y1 {
                    let iy = oy * s.stride + ky - s.pad;
                    let src = &row[oy * s.ow..(oy + 1) * s.ow];
                    let dst = &mut plane[iy * s.w..(iy + 1) * s.w];
                    for ox in x0..x1 {
                        dst[ox * s.stride + kx - s.pad] += src[ox];
                    }
                }
            }
        }
    }
}
