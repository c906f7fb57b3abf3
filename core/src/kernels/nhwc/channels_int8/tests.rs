//! The channel kernel against the portable dot products, bit for bit.

use super::*;
use crate::kernels::nhwc::dots_int8::dots_reference;
use crate::kernels::nhwc::padded;
use crate::rng::Rng;

#[test]
fn equals_the_reference_exactly() {
    if crate::kernels::skipped("equals_the_reference_exactly", available(), "AVX-512 VNNI") {
        return;
    }
    let mut rng = Rng::new(11);
    // Rows: one and two registers, several blocks; columns: every tile width and remainder.
    for &(rows, cols, k) in &[(16, 1, 18), (32, 3, 18), (48, 13, 288), (64, 32, 576), (128, 29, 1152), (16, 37, 9)] {
        let k_pad = padded(k);
        let mut w = vec![0i8; rows * k_pad];
        let mut x = vec![0i8; cols * k_pad];
        for r in 0..rows {
            for i in 0..k {
                w[r * k_pad + i] = (rng.below(255) as i32 - 127) as i8;
            }
        }
        for c in 0..cols {
            for i in 0..k {
                x[c * k_pad + i] = (rng.below(256) as i32 - 128) as i8;
            }
        }
        let wl = Weights::new(&w, rows, k_pad);
        for nonneg in [false, true] {
            if nonneg {
                x.iter_mut().for_each(|v| *v = (*v as i32).unsigned_abs().min(127) as i8);
            }
            let (mut a, mut b) = (vec![i32::MIN; rows * cols], vec![i32::MAX; rows * cols]);
            dots_reference(&w, rows, &x, cols, k_pad, &mut a);
            dots(&wl, &x, cols, &mut b);
            assert_eq!(a, b, "{rows}x{cols}x{k} nonneg {nonneg}");
            assert_eq!(wl.k_used, k.div_ceil(4) * 4, "{rows}x{k}: the padding is skipped");
            if nonneg {
                b.fill(7);
                dots_after_relu(&wl, &x, cols, &mut b);
                assert_eq!(a, b, "{rows}x{cols}x{k} after relu");
            }
            b.fill(9);
            dots_any_sign(&wl, &x, cols, &mut b);
            assert_eq!(a, b, "{rows}x{cols}x{k} any sign, nonneg {nonneg}");
        }
    }
    // Extremes: the offset path at -128 and the largest products.
    let (rows, k) = (16, 4096);
    let (w, x) = (vec![-127i8; rows * k], vec![-128i8; k]);
    let mut o = vec![0i32; rows];
    dots(&Weights::new(&w, rows, k), &x, 1, &mut o);
    assert!(o.iter().all(|&v| v == 127 * 128 * k as i32));
}

/// The direct kernel against the reference on im2col rows: every pixel range (row parts,
/// whole rows, the border columns, single pixels), each specialised input width, one and two
/// channel registers.
#[test]
fn the_direct_kernel_equals_the_reference_on_im2col_rows() {
    if crate::kernels::skipped("the_direct_kernel_equals_the_reference_on_im2col_rows", available(), "AVX-512 VNNI") {
        return;
    }
    let mut rng = Rng::new(3);
    for &(side, cin, rows) in &[(5, 32, 16), (14, 64, 32), (3, 96, 48), (17, 128, 16), (4, 192, 32), (1, 32, 16)] {
        let k = 9 * cin;
        let src: Vec<i8> = (0..side * side * cin).map(|_| rng.below(128) as i8).collect();
        let w: Vec<i8> = (0..rows * k).map(|_| (rng.below(255) as i32 - 127) as i8).collect();
        let wl = Weights::new(&w, rows, k);
        // im2col of every pixel
        let mut cols = vec![0i8; side * side * k];
        for y in 0..side {
            for x in 0..side {
                for t in 0..9 {
                    let (sy, sx) = (y as isize + (t / 3) as isize - 1, x as isize + (t % 3) as isize - 1);
                    if sy >= 0 && sx >= 0 && (sy as usize) < side && (sx as usize) < side {
                        cols[(y * side + x) * k + t * cin..][..cin]
                            .copy_from_slice(&src[(sy as usize * side + sx as usize) * cin..][..cin]);
                    }
                }
            }
        }
        let mut want = vec![0i32; side * side * rows];
        dots_reference(&w, rows, &cols, side * side, k, &mut want);
        let n = side * side;
        for (first, count) in [(0, n), (0, side), (1, side.min(n - 1)), (side / 2, n - side / 2), (n - 1, 1), (0, 1)] {
            if count == 0 {
                continue;
            }
            let mut got = vec![i32::MIN; count * rows];
            conv_pixels_direct(&wl, &src, side, cin, first, count, &mut got);
            assert_eq!(
                got,
                want[first * rows..(first + count) * rows],
                "side {side} cin {cin} rows {rows} pixels {first}+{count}"
            );
        }
    }
    assert!(direct_eligible(64, 64, 576) && !direct_eligible(2, 64, 32) && !direct_eligible(48, 64, 448));
}

/// The first layer's direct kernel against the reference on im2col rows of inputs of both
/// signs (-128 included): every pixel range, the border rows and columns, tiny images, one
/// and two channel registers.
#[test]
fn the_first_layer_kernel_equals_the_reference_on_im2col_rows() {
    if crate::kernels::skipped(
        "the_first_layer_kernel_equals_the_reference_on_im2col_rows",
        available(),
        "AVX-512 VNNI",
    ) {
        return;
    }
    let mut rng = Rng::new(5);
    for &(side, rows) in &[(16, 64), (29, 32), (3, 16), (2, 48), (1, 16), (40, 16)] {
        let (k, kp) = (18, 32);
        let src: Vec<i8> = (0..side * side * 2).map(|_| (rng.below(256) as i32 - 128) as i8).collect();
        let mut w = vec![0i8; rows * kp];
        for r in 0..rows {
            for i in 0..k {
                w[r * kp + i] = (rng.below(255) as i32 - 127) as i8;
            }
        }
        let wl = Weights::for_conv(&w, 2, rows, kp);
        let mut cols = vec![0i8; side * side * kp];
        for y in 0..side {
            for x in 0..side {
                for t in 0..9 {
                    let (sy, sx) = (y as isize + (t / 3) as isize - 1, x as isize + (t % 3) as isize - 1);
                    if sy >= 0 && sx >= 0 && (sy as usize) < side && (sx as usize) < side {
                        cols[(y * side + x) * kp + t * 2..][..2]
                            .copy_from_slice(&src[(sy as usize * side + sx as usize) * 2..][..2]);
                    }
                }
            }
        }
        let n = side * side;
        let mut want = vec![0i32; n * rows];
        dots_reference(&w, rows, &cols, n, kp, &mut want);
        for (first, count) in [
            (0, n),
            (0, side),
            (side + 1, n.saturating_sub(side + 1).min(2 * side)),
            (n / 2, n - n / 2),
            (n - 1, 1),
            (0, 1),
            (side, side.min(n - side)),
        ] {
            if count == 0 || first + count > n {
                continue;
            }
            let mut got = vec![i32::MIN; count * rows];
            conv_first_direct(&wl, &src, side, first, count, &mut got);
            assert_eq!(
                got,
                want[first * rows..(first + count) * rows],
                "side {side} rows {rows} pixels {first}+{count}"
            );
        }
    }
    assert!(first_direct_eligible(2, 64, 32) && !first_direct_eligible(3, 64, 32) && !first_direct_eligible(2, 8, 32));
    assert!(Weights::for_conv(&[0; 64 * 576], 64, 64, 576).first_taps.is_empty());
}

#[test]
fn eligibility() {
    assert!(eligible(16, 32) && eligible(128, 1152));
    assert!(!eligible(8, 32) && !eligible(24, 32) && !eligible(0, 32) && !eligible(16, 30));
}
