//! Fast depthwise convolution (one filter per channel), parallel over planes (forward, input
//! gradient) or channels (weight gradient). Same contract as `reference::depthwise_forward` /
//! `depthwise_backward`: w is [C, 1, KH, KW], `s.m == s.c`.
//!
//! Each input plane is first copied into a zero-padded scratch plane whose rows are split into
//! `stride` phases (column `c` of a padded row in phase `c % stride`, at `c / stride`), so that
//! tap (ky, kx) of output columns `ox..ox + n` reads one contiguous run: row `oy * stride + ky`,
//! phase `kx % stride`, from `ox + kx / stride`. No tap is tested against the border (the
//! padding's zeros are multiplied in) and a stride of 2 costs no strided access in the loops.
//!
//! - forward: 8 outputs of a row at a time, their sums in registers over the taps (bias, then
//!   the taps row by row);
//! - input gradient, stride 1 and square taps: the forward loop again, over `dy` padded by
//!   k - 1 - pad with the taps turned by 180 degrees; otherwise each tap adds its weight times a
//!   row of `dy` into the padded scratch row it came from, and the scratch's interior is added
//!   to (or written into) `dx`;
//! - weight gradient: one pass over a channel's planes for all the taps at once, each tap's
//!   products in 8 partial sums (output column `ox` in lane `ox % 8`), summed in a fixed order
//!   at the end.
//!
//! Sums run in a fixed order, so the bits depend neither on the thread count nor on the CPU:
//! where AVX2 or AVX-512F is available the same code runs compiled for it (no fused
//! multiply-adds), for wider registers only (a test compares the builds' bits).
//!
//! Measured training the board network at batch 32 on real-photograph pairs
//! (docs/bench/train-mobile-depthwise-*): with these loops in place of tap-by-tap row loops
//! (and the pair generator's blur and JPEG steps vectorised), 1.37x (1 thread) and 1.53x
//! (2 threads) as many samples per second.

use super::{ConvShape, GradOut};
use crate::kernels::par;
use std::prelude::v1::*;

/// Lanes of the weight gradient's partial sums and the forward's outputs per step.
const LANES: usize = 8;

/// The zero-padded, phase-split copy of one input plane (module docs).
struct Phased {
    /// `hp * stride` rows (padded row, then phase) of `pw` values.
    data: Vec<f32>,
    /// Whether anything but [`Phased::fill`] wrote `data` (the input gradient's scatter), so
    /// that the padding may not be zero.
    dirty: bool,
    /// Values per phase row: ceil((w + 2 pad) / stride).
    pw: usize,
    stride: usize,
}

impl Phased {
    fn new(s: &ConvShape) -> Phased {
        let pw = (s.w + 2 * s.pad).div_ceil(s.stride);
        Phased { data: vec![0.0; (s.h + 2 * s.pad) * s.stride * pw], pw, stride: s.stride, dirty: false }
    }

    /// Where padded row `r`, phase `q` starts.
    #[inline(always)]
    fn row(&self, r: usize, q: usize) -> usize {
        (r * self.stride + q) * self.pw
    }

    /// Copies plane `x` [h][w] in, the padding zero (zeroed again only if something else wrote
    /// the scratch: every fill writes the same interior places).
    fn fill(&mut self, s: &ConvShape, x: &[f32]) {
        if self.dirty {
            self.data.fill(0.0);
            self.dirty = false;
        }
        for (iy, xr) in x.chunks_exact(s.w).enumerate() {
            let r = iy + s.pad;
            if s.stride == 2 {
                // Input columns 2j and 2j + 1 land in the two phases at j + pad / 2 and
                // j + (pad + 1) / 2: one loop over the pairs, two contiguous runs.
                let (pw, at) = (self.pw, self.row(r, 0));
                let (p0, p1) = self.data[at..at + 2 * pw].split_at_mut(pw);
                let (even, odd) = if s.pad.is_multiple_of(2) { (p0, p1) } else { (p1, p0) };
                let (even, odd) = (&mut even[s.pad / 2..], &mut odd[s.pad.div_ceil(2)..]);
                let pairs = xr.chunks_exact(2);
                if let [last] = pairs.remainder() {
                    even[s.w / 2] = *last;
                }
                for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(pairs) {
                    (*e, *o) = (pair[0], pair[1]);
                }
                continue;
            }
            for q in 0..s.stride {
                // Padded columns q, q + stride, ...: input columns from the first at or after
                // the padding, `stride` apart.
                let (first, skip) = self.phase_start(s, q);
                let o = self.row(r, q) + first;
                for (d, &v) in self.data[o..].iter_mut().zip(xr.iter().skip(skip).step_by(s.stride)) {
                    *d = v;
                }
            }
        }
    }

    /// Phase `q`'s first entry holding an input column, and that column: padded column
    /// `first * stride + q` = input column `skip`.
    #[inline(always)]
    fn phase_start(&self, s: &ConvShape, q: usize) -> (usize, usize) {
        let first = s.pad.saturating_sub(q).div_ceil(s.stride);
        (first, first * s.stride + q - s.pad)
    }

    /// Adds (or, `overwrite`, writes) the interior back into plane `dx` [h][w].
    fn drain(&self, s: &ConvShape, dx: &mut [f32], overwrite: bool) {
        for (iy, dr) in dx.chunks_exact_mut(s.w).enumerate() {
            let r = iy + s.pad;
            if s.stride == 2 {
                // As in `fill`: columns 2j and 2j + 1 from the two phases' contiguous runs.
                let at = self.row(r, 0);
                let (p0, p1) = self.data[at..at + 2 * self.pw].split_at(self.pw);
                let (even, odd) = if s.pad.is_multiple_of(2) { (p0, p1) } else { (p1, p0) };
                let (even, odd) = (&even[s.pad / 2..], &odd[s.pad.div_ceil(2)..]);
                let mut pairs = dr.chunks_exact_mut(2);
                for ((pair, &e), &o) in (&mut pairs).zip(even).zip(odd) {
                    if overwrite {
                        (pair[0], pair[1]) = (e, o);
                    } else {
                        (pair[0], pair[1]) = (pair[0] + e, pair[1] + o);
                    }
                }
                if let [last] = pairs.into_remainder() {
                    let v = even[s.w / 2];
                    *last = if overwrite { v } else { *last + v };
                }
                continue;
            }
            for q in 0..s.stride {
                let (first, skip) = self.phase_start(s, q);
                let src = &self.data[self.row(r, q) + first..];
                for (d, &v) in dr.iter_mut().skip(skip).step_by(s.stride).zip(src) {
                    *d = if overwrite { v } else { *d + v };
                }
            }
        }
    }
}

/// Where each tap reads, relative to output (oy, ox) = (0, 0) of the scratch plane: tap k =
/// ky * kw + kx at row ky, phase kx % stride, offset kx / stride. Output row oy adds
/// `oy * row_step(ph)`, column ox adds ox.
fn tap_offsets(s: &ConvShape, ph: &Phased, off: &mut [usize]) {
    for (k, o) in off.iter_mut().enumerate() {
        let (ky, kx) = (k / s.kw, k % s.kw);
        *o = ph.row(ky, kx % s.stride) + kx / s.stride;
    }
}

/// The scratch distance between two output rows (`stride` padded rows).
#[inline(always)]
fn row_step(ph: &Phased) -> usize {
    ph.stride * ph.stride * ph.pw
}

/// Panics unless every tap of every output of `s` reads inside the scratch plane `ph`, so
/// that the plane loops below read it without bounds checks.
#[inline(always)]
fn check_reach(s: &ConvShape, ph: &Phased, off: &[usize]) {
    let last = off.iter().copied().max().unwrap_or(0);
    assert!(s.oh >= 1 && s.ow >= 1 && (s.oh - 1) * row_step(ph) + last + s.ow <= ph.data.len());
}

/// `LANES` values at `p` (unaligned).
///
/// # Safety
/// `p .. p + LANES` is readable.
#[inline(always)]
unsafe fn lanes(p: *const f32) -> [f32; LANES] {
    // SAFETY: the caller's promise.
    unsafe { (p as *const [f32; LANES]).read_unaligned() }
}

/// Output plane `y` [oh][ow] of one channel: `w` its taps, `b` its bias, `off` the taps'
/// offsets ([`tap_offsets`]; as many as `w`); `add`: added into `y` instead of written.
#[inline(always)]
fn forward_plane(s: &ConvShape, ph: &Phased, off: &[usize], w: &[f32], b: f32, y: &mut [f32], add: bool) {
    check_reach(s, ph, off);
    let (step, d) = (row_step(ph), ph.data.as_ptr());
    let w = &w[..off.len()];
    for (oy, yr) in y.chunks_exact_mut(s.ow).enumerate() {
        let base = oy * step;
        let mut ox = 0;
        while ox + LANES <= s.ow {
            let mut acc = [b; LANES];
            for (&o, &wk) in off.iter().zip(w) {
                // SAFETY: base + o + ox + LANES <= (oh - 1) step + max(off) + ow, inside the
                // plane (`check_reach`).
                let src = unsafe { lanes(d.add(base + o + ox)) };
                for i in 0..LANES {
                    acc[i] += wk * src[i];
                }
            }
            let out: &mut [f32; LANES] = (&mut yr[ox..ox + LANES]).try_into().unwrap();
            if add {
                for i in 0..LANES {
                    out[i] += acc[i];
                }
            } else {
                *out = acc;
            }
            ox += LANES;
        }
        for (o, v) in yr.iter_mut().enumerate().skip(ox) {
            let mut a = b;
            for (&t, &wk) in off.iter().zip(w) {
                a += wk * ph.data[base + t + o];
            }
            *v = if add { *v + a } else { a };
        }
    }
}

/// The padded scratch gradient of one plane: each tap's weight times `dy` [oh][ow] added into
/// the scratch it reads in the forward (`ph` zeroed first).
#[inline(always)]
fn input_grad_plane(s: &ConvShape, ph: &mut Phased, off: &[usize], w: &[f32], dy: &[f32]) {
    ph.data.fill(0.0);
    ph.dirty = true;
    check_reach(s, ph, off);
    let step = row_step(ph);
    let w = &w[..off.len()];
    for (oy, gr) in dy.chunks_exact(s.ow).enumerate() {
        let base = oy * step;
        for (&o, &wk) in off.iter().zip(w) {
            for (d, &g) in ph.data[base + o..][..s.ow].iter_mut().zip(gr) {
                *d += wk * g;
            }
        }
    }
}

/// acc[k][ox % LANES] += dy[oy][ox] x (tap k's input) over one plane.
#[inline(always)]
fn weight_grad_plane(s: &ConvShape, ph: &Phased, off: &[usize], dy: &[f32], acc: &mut [[f32; LANES]]) {
    check_reach(s, ph, off);
    let (step, d) = (row_step(ph), ph.data.as_ptr());
    let acc = &mut acc[..off.len()];
    for (oy, gr) in dy.chunks_exact(s.ow).enumerate() {
        let base = oy * step;
        let mut ox = 0;
        while ox + LANES <= s.ow {
            let g: &[f32; LANES] = gr[ox..ox + LANES].try_into().unwrap();
            for (&o, a) in off.iter().zip(acc.iter_mut()) {
                // SAFETY: as in `forward_plane`.
                let src = unsafe { lanes(d.add(base + o + ox)) };
                for i in 0..LANES {
                    a[i] += g[i] * src[i];
                }
            }
            ox += LANES;
        }
        for (&o, a) in off.iter().zip(acc.iter_mut()) {
            for (j, &g) in gr.iter().enumerate().skip(ox) {
                a[j % LANES] += g * ph.data[base + o + j];
            }
        }
    }
}

/// The lanes summed in a fixed order.
#[inline]
fn reduce(acc: &[f32; LANES]) -> f32 {
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// One channel's weight gradient over the batch: `dwc` += its taps' sums; `off` and `acc` as
/// many as the taps, `acc` zero.
#[inline(always)]
fn weight_grad_channel(
    s: &ConvShape,
    ph: &mut Phased,
    off: &mut [usize],
    acc: &mut [[f32; LANES]],
    (c, x, dy): (usize, &[f32], &[f32]),
    dwc: &mut [f32],
) {
    let (plane_in, plane_out) = (s.h * s.w, s.oh * s.ow);
    tap_offsets(s, ph, off);
    for n in 0..s.n {
        let p = n * s.c + c;
        ph.fill(s, &x[p * plane_in..(p + 1) * plane_in]);
        weight_grad_plane(s, ph, off, &dy[p * plane_out..(p + 1) * plane_out], acc);
    }
    for (d, a) in dwc.iter_mut().zip(acc.iter()) {
        *d += reduce(a);
    }
}

/// Runs `$body` with `$off` (and `$acc`) fixed-size arrays of `$taps` entries for the usual
/// kernels (1x1, 2x2, 3x3, 4x4, 5x5: the loops unroll), vectors otherwise.
macro_rules! with_taps {
    ($taps:expr, |$off:ident| $body:expr) => {
        match $taps {
            1 => {
                let mut $off = [0usize; 1];
                $body
            }
            4 => {
                let mut $off = [0usize; 4];
                $body
            }
            9 => {
                let mut $off = [0usize; 9];
                $body
            }
            16 => {
                let mut $off = [0usize; 16];
                $body
            }
            25 => {
                let mut $off = [0usize; 25];
                $body
            }
            t => {
                let mut $off = vec![0usize; t];
                $body
            }
        }
    };
    ($taps:expr, |$off:ident, $acc:ident| $body:expr) => {
        match $taps {
            1 => {
                let (mut $off, mut $acc) = ([0usize; 1], [[0.0f32; LANES]; 1]);
                $body
            }
            4 => {
                let (mut $off, mut $acc) = ([0usize; 4], [[0.0f32; LANES]; 4]);
                $body
            }
            9 => {
                let (mut $off, mut $acc) = ([0usize; 9], [[0.0f32; LANES]; 9]);
                $body
            }
            16 => {
                let (mut $off, mut $acc) = ([0usize; 16], [[0.0f32; LANES]; 16]);
                $body
            }
            25 => {
                let (mut $off, mut $acc) = ([0usize; 25], [[0.0f32; LANES]; 25]);
                $body
            }
            t => {
                let (mut $off, mut $acc) = (vec![0usize; t], vec![[0.0f32; LANES]; t]);
                $body
            }
        }
    };
}

/// Which build of the plane loops runs: the same code for wider registers (module docs).
#[derive(Clone, Copy)]
enum Build {
    Plain,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

fn build() -> Build {
    #[cfg(target_arch = "x86_64")]
    {
        use crate::kernels::simd::{available, Isa};
        if available(Isa::Avx512) {
            return Build::Avx512;
        }
        if available(Isa::Avx2) {
            return Build::Avx2;
        }
    }
    Build::Plain
}

/// The per-plane and per-channel loops, one set per build.
macro_rules! builds {
    ($($name:ident: $($feature:literal)?;)*) => {
        $(
            mod $name {
                use super::*;

                /// A plane's forward ([`forward_plane`]).
                $(#[target_feature(enable = $feature)])?
                pub(super) unsafe fn forward(s: &ConvShape, ph: &Phased, w: &[f32], b: f32, y: &mut [f32], add: bool) {
                    with_taps!(w.len(), |off| {
                        tap_offsets(s, ph, &mut off);
                        forward_plane(s, ph, &off, w, b, y, add)
                    })
                }

                /// A plane's input gradient into the scratch ([`input_grad_plane`]).
                $(#[target_feature(enable = $feature)])?
                pub(super) unsafe fn input_grad(s: &ConvShape, ph: &mut Phased, w: &[f32], dy: &[f32]) {
                    with_taps!(w.len(), |off| {
                        tap_offsets(s, ph, &mut off);
                        input_grad_plane(s, ph, &off, w, dy)
                    })
                }

                /// A channel's weight gradient ([`weight_grad_channel`]).
                $(#[target_feature(enable = $feature)])?
                pub(super) unsafe fn weight_grad(s: &ConvShape, ph: &mut Phased, c: usize, x: &[f32], dy: &[f32], dwc: &mut [f32]) {
                    with_taps!(dwc.len(), |off, acc| weight_grad_channel(s, ph, &mut off, &mut acc, (c, x, dy), dwc))
                }
            }
        )*
    };
}
builds! {
    plain: ;
}
#[cfg(target_arch = "x86_64")]
builds! {
    avx2: "avx2";
    avx512: "avx512f";
}

/// Dispatches one loop to the build for this CPU.
macro_rules! on_build {
    ($b:expr, $f:ident($($arg:expr),*)) => {
        // SAFETY: `build()` chose a build whose features this CPU has (or the plain one).
        unsafe {
            match $b {
                Build::Plain => plain::$f($($arg),*),
                #[cfg(target_arch = "x86_64")]
                Build::Avx2 => avx2::$f($($arg),*),
                #[cfg(target_arch = "x86_64")]
                Build::Avx512 => avx512::$f($($arg),*),
            }
        }
    };
}

/// y = depthwise(x, w) + b (module docs).
pub fn depthwise_forward(s: &ConvShape, x: &[f32], w: &[f32], b: Option<&[f32]>, y: &mut [f32]) {
    assert!(s.m == s.c, "depthwise: one output channel per input channel");
    let (plane_in, plane_out, taps) = (s.h * s.w, s.oh * s.ow, s.kh * s.kw);
    assert!(x.len() == s.n * s.c * plane_in && y.len() == s.n * s.c * plane_out && w.len() == s.c * taps);
    let isa = build();
    par::for_each_chunk_mut_init(
        y,
        plane_out,
        || Phased::new(s),
        |ph, p, yp| {
            let c = p % s.c;
            ph.fill(s, &x[p * plane_in..(p + 1) * plane_in]);
            let bias = b.map_or(0.0, |b| b[c]);
            on_build!(isa, forward(s, ph, &w[c * taps..(c + 1) * taps], bias, yp, false));
        },
    );
}

/// Gradients of `depthwise_forward`: dx (if given) += or = dL/dx, dw += dL/dw, db (if given)
/// += dL/db.
pub fn depthwise_backward(
    s: &ConvShape,
    x: &[f32],
    w: &[f32],
    dy: &[f32],
    dx: Option<GradOut<&mut [f32]>>,
    dw: &mut [f32],
    db: Option<&mut [f32]>,
) {
    assert!(s.m == s.c, "depthwise: one output channel per input channel");
    let (plane_in, plane_out, taps) = (s.h * s.w, s.oh * s.ow, s.kh * s.kw);
    assert!(x.len() == s.n * s.c * plane_in && dy.len() == s.n * s.c * plane_out);
    assert!(w.len() == s.c * taps && dw.len() == s.c * taps);
    let isa = build();
    if let Some(db) = db {
        assert!(db.len() == s.c);
        par::for_each_chunk_mut(db, 1, |c, d| {
            let mut acc = 0.0f32;
            for n in 0..s.n {
                acc += dy[(n * s.c + c) * plane_out..(n * s.c + c + 1) * plane_out].iter().sum::<f32>();
            }
            d[0] += acc;
        });
    }
    par::for_each_chunk_mut_init(
        dw,
        taps,
        || Phased::new(s),
        |ph, c, dwc| {
            on_build!(isa, weight_grad(s, ph, c, x, dy, dwc));
        },
    );
    if let Some(dx) = dx {
        let overwrite = dx.is_overwrite();
        let dx = dx.into_inner();
        assert!(dx.len() == x.len());
        if let Some(ts) = transposed(s) {
            // Stride 1, square taps: dx is dy padded by k - 1 - pad, correlated with the taps
            // turned by 180 degrees (a forward pass, its sums in registers).
            par::for_each_chunk_mut_init(
                dx,
                plane_in,
                || (Phased::new(&ts), vec![0.0f32; taps]),
                |(ph, wf), p, dxp| {
                    let c = p % s.c;
                    for (f, &v) in wf.iter_mut().zip(w[c * taps..(c + 1) * taps].iter().rev()) {
                        *f = v;
                    }
                    ph.fill(&ts, &dy[p * plane_out..(p + 1) * plane_out]);
                    on_build!(isa, forward(&ts, ph, wf, 0.0, dxp, !overwrite));
                },
            );
            return;
        }
        par::for_each_chunk_mut_init(
            dx,
            plane_in,
            || Phased::new(s),
            |ph, p, dxp| {
                let c = p % s.c;
                on_build!(
                    isa,
                    input_grad(s, ph, &w[c * taps..(c + 1) * taps], &dy[p * plane_out..(p + 1) * plane_out])
                );
                ph.drain(s, dxp, overwrite);
            },
        );
    }
}

/// For stride 1 and square taps with pad < k: the one-plane shape whose forward over the
/// output gradient (padded by k - 1 - pad) with the taps turned by 180 degrees is the input
/// gradient (`h` x `w` outputs).
fn transposed(s: &ConvShape) -> Option<ConvShape> {
    if s.stride != 1 || s.kh != s.kw || s.pad >= s.kh {
        return None;
    }
    let t = ConvShape::new(1, 1, s.oh, s.ow, 1, s.kh, s.kw, 1, s.kh - 1 - s.pad).ok()?;
    (t.oh == s.h && t.ow == s.w).then_some(t)
}

#[cfg(all(test, target_arch = "x86_64"))]
mod build_tests {
    use super::*;
    use crate::kernels::simd::{available, Isa};
    use crate::rng::Rng;

    /// Every build this CPU runs gives the plain build's bits, on the shapes the mobile preset
    /// uses and on odd ones (tails of the 8-lane steps, stride 2 on odd sides, 5x5 and 2x2 taps).
    #[test]
    fn wider_builds_give_the_plain_bits() {
        let mut rng = Rng::new(5);
        for &(h, w, k, stride, pad) in
            &[(64, 64, 3, 1, 1), (33, 19, 3, 2, 1), (9, 13, 5, 1, 2), (7, 8, 2, 2, 0), (5, 21, 4, 1, 1)]
        {
            let s = ConvShape::new(1, 1, h, w, 1, k, k, stride, pad).unwrap();
            let x: Vec<f32> = (0..h * w).map(|_| rng.range(-1.0, 1.0)).collect();
            let wt: Vec<f32> = (0..k * k).map(|_| rng.range(-1.0, 1.0)).collect();
            let dy: Vec<f32> = (0..s.oh * s.ow).map(|_| rng.range(-1.0, 1.0)).collect();
            let run = |b: Build| {
                let mut ph = Phased::new(&s);
                ph.fill(&s, &x);
                let mut y = vec![0.0f32; s.oh * s.ow];
                on_build!(b, forward(&s, &ph, &wt, 0.25, &mut y, false));
                let mut dw = vec![0.0f32; k * k];
                on_build!(b, weight_grad(&s, &mut ph, 0, &x, &dy, &mut dw));
                on_build!(b, input_grad(&s, &mut ph, &wt, &dy));
                let mut dx = vec![0.0f32; h * w];
                ph.drain(&s, &mut dx, true);
                // The scratch reused after the scatter wrote its padding: the same forward.
                ph.fill(&s, &x);
                let mut again = vec![0.0f32; s.oh * s.ow];
                on_build!(b, forward(&s, &ph, &wt, 0.25, &mut again, false));
                assert_eq!(again, y, "forward after the input gradient at {h}x{w} k {k}");
                (y, dw, dx)
            };
            let want = run(Build::Plain);
            let mut builds = Vec::new();
            if available(Isa::Avx2) {
                builds.push(Build::Avx2);
            }
            if available(Isa::Avx512) {
                builds.push(Build::Avx512);
            }
            for b in builds {
                let got = run(b);
                for (name, g, r) in [("y", &got.0, &want.0), ("dw", &got.1, &want.1), ("dx", &got.2, &want.2)] {
                    let (gb, wb): (Vec<u32>, Vec<u32>) =
                        (g.iter().map(|v| v.to_bits()).collect(), r.iter().map(|v| v.to_bits()).collect());
                    assert_eq!(gb, wb, "{name} at {h}x{w} k {k} stride {stride} pad {pad}");
                }
            }
        }
    }
}
