//! The int8 pointwise kernel for cores with a dual 16-bit multiply-accumulate (Arm `SMLAD`, the
//! Cortex-M4/M7 DSP extension): four pixels at a time against one weight row.
//!
//! `SMLAD` multiplies two pairs of signed halfwords and adds both products to an accumulator, so
//! int8 values must first be sign-extended to halfwords. `SXTB16` does that for bytes 0 and 2
//! of a word (`even`), or, rotated by 8, bytes 1 and 3 (`odd`); the products of a weight word
//! and an input word are then `smlad(even(w), even(x), smlad(odd(w), odd(x), acc))`. The dot
//! kernel ([`super::dots_int8::dots`]) extends both sides for every product pair, and with four
//! pointers and four sums live it runs out of the core's registers (the compiled loop spills:
//! about 2.4 instructions per multiply-add, measured on the Cortex-M7 profile).
//!
//! Here the inputs are extended once per row of pixels ([`expand`]) into a scratch laid out for
//! the kernel: per group of 4 pixels and per 4 inputs, one 8-byte entry per pixel, its `even`
//! word and its `odd` word. [`sums`] then reads one weight word (4 inputs of one output
//! channel), extends it (2 instructions), and runs it against the group's 4 pixels with 4
//! double-word loads and 8 `SMLAD`s: 15 instructions for 16 multiply-adds by design; two such
//! steps per loop turn. As compiled for the Cortex-M7 profile (its disassembly, 2026-12-21) a
//! turn is 38 instructions for 32 multiply-adds: 6 of its 8 entries loaded by `LDRD`, the
//! other 2 by two `LDR`s each, and one sum spilled and reloaded. The inputs are read only to
//! `k` rounded up to 4, not to the padded width (a 16-channel layer's weights are padded to 32
//! columns), and the missing pixels of a last group, and the inputs past `k`, are zeros.
//!
//! Integer sums are exact in any order, so the results are [`super::dots_int8::dots_reference`]'s
//! bits (tests/tests/kernels_vs_reference.rs on the host, where the instructions are emulated in
//! plain Rust, the same code otherwise; [`self_check`] and the Cortex-M7 profile's bit-for-bit
//! run on the board).

/// Entries of scratch [`expand`] writes for `n` pixels of `k` inputs (8 bytes each).
pub fn scratch_len(n: usize, k: usize) -> usize {
    n.div_ceil(4) * k.next_multiple_of(4)
}

use super::dsp::{even, odd, smlad};

/// Four bytes as one little-endian word (`c` is a chunk of exactly 4).
#[inline(always)]
fn word(c: &[i8]) -> u32 {
    u32::from_le_bytes([c[0] as u8, c[1] as u8, c[2] as u8, c[3] as u8])
}

/// Pixel p's `even` and `odd` words of 4 inputs as one entry (`even` in the low half), so the
/// kernel loads both with one `LDRD`.
#[inline(always)]
fn pair(v: u32) -> u64 {
    even(v) as u64 | (odd(v) as u64) << 32
}

/// Lays out `n` pixels for [`sums`]: pixel j's `k` inputs are `x[j * stride..j * stride + k]`.
/// Writes [`scratch_len`]`(n, k)` entries of `s`: per group of 4 pixels, per 4 inputs, one
/// entry per pixel.
///
/// # Panics
/// If `x` or `s` is too short, or `stride < k`.
pub fn expand(x: &[i8], stride: usize, k: usize, n: usize, s: &mut [u64]) {
    assert!(stride >= k && (n == 0 || x.len() >= (n - 1) * stride + k));
    let quads = k.div_ceil(4);
    let whole = k / 4;
    let s = &mut s[..scratch_len(n, k)];
    for (g, group) in s.chunks_exact_mut(4 * quads).enumerate() {
        for p in 0..4 {
            let j = 4 * g + p;
            if j >= n {
                group.chunks_exact_mut(4).for_each(|q| q[p] = 0);
                continue;
            }
            let px = &x[j * stride..j * stride + k];
            for (q, c) in group.chunks_exact_mut(4).zip(px.chunks_exact(4)) {
                q[p] = pair(word(c));
            }
            if whole < quads {
                let mut tail = [0i8; 4];
                tail[..k - 4 * whole].copy_from_slice(&px[4 * whole..]);
                group[4 * whole + p] = pair(word(&tail));
            }
        }
    }
}

/// acc + the products of a weight word (extended: `ve`, `vo`) with a pixel entry's 4 inputs.
#[inline(always)]
fn step(ve: u32, vo: u32, e: u64, acc: i32) -> i32 {
    smlad(ve, e as u32, smlad(vo, (e >> 32) as u32, acc))
}

/// One weight word of [`dsp_turns`]: loaded, extended (even into `we`, odd in place), then
/// against the 4 pixel entries (even word `lo`, odd word `hi`) into the 4 sums.
#[cfg(all(target_arch = "arm", feature = "arm-dsp"))]
macro_rules! word_step {
    () => {
        concat!(
            "ldr {w}, [{pw}], #4\n",
            "sxtb16 {we}, {w}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "ldrd {lo}, {hi}, [{pq}], #8\n",
            "smlad {a0}, {we}, {lo}, {a0}\n",
            "smlad {a0}, {w}, {hi}, {a0}\n",
            "ldrd {lo}, {hi}, [{pq}], #8\n",
            "smlad {a1}, {we}, {lo}, {a1}\n",
            "smlad {a1}, {w}, {hi}, {a1}\n",
            "ldrd {lo}, {hi}, [{pq}], #8\n",
            "smlad {a2}, {we}, {lo}, {a2}\n",
            "smlad {a2}, {w}, {hi}, {a2}\n",
            "ldrd {lo}, {hi}, [{pq}], #8\n",
            "smlad {a3}, {we}, {lo}, {a3}\n",
            "smlad {a3}, {w}, {hi}, {a3}\n",
        )
    };
}

/// `turns` loop turns of [`sums`] (2 weight words of a row against a group's 8 entries each)
/// from zero sums, in assembly: the compiled Rust loop took 46 instructions a turn on the
/// Cortex-M7 profile (register moves, two sums spilled, entries loaded by pairs of `LDR`s), this
/// one 32 (per weight word a load, two `SXTB16`s, four post-indexed `LDRD`s of entries and
/// eight `SMLAD`s; the sums wrap as the Rust `step`'s do, and integer sums are exact in any
/// order, so the bits are the same; the board's `self_check` and its bit-for-bit runs hold it
/// to the reference).
///
/// # Safety
/// `w` holds `8 turns` readable bytes and `q` `8 turns` readable, 4-byte aligned entries.
#[cfg(all(target_arch = "arm", feature = "arm-dsp"))]
#[inline(always)]
unsafe fn dsp_turns(w: *const i8, q: *const u64, turns: usize) -> [i32; 4] {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    if turns == 0 {
        return [a0, a1, a2, a3];
    }
    // SAFETY: the caller's promise on the reads; registers only otherwise.
    unsafe {
        core::arch::asm!(
            "2:",
            word_step!(),
            word_step!(),
            "subs {n}, {n}, #1",
            "bne 2b",
            w = out(reg) _,
            we = out(reg) _,
            lo = out(reg) _,
            hi = out(reg) _,
            pw = inout(reg) w => _,
            pq = inout(reg) q => _,
            n = inout(reg) turns => _,
            a0 = inout(reg) a0,
            a1 = inout(reg) a1,
            a2 = inout(reg) a2,
            a3 = inout(reg) a3,
            options(nostack, readonly),
        );
    }
    [a0, a1, a2, a3]
}

/// `out[j * rows + r] = sum over i < k of w[r * k_pad + i] * x_j[i]` for the `n` pixels
/// [`expand`] laid out in `s` (with the same `k`); weight columns from `k` rounded up to 4
/// are not read (any in `k..` meet zeros). Two steps of 4 inputs per loop turn.
///
/// # Panics
/// If a slice is too short or `k > k_pad`.
pub fn sums(w: &[i8], rows: usize, k_pad: usize, k: usize, s: &[u64], n: usize, out: &mut [i32]) {
    let k4 = k.next_multiple_of(4);
    assert!(k4 <= k_pad && w.len() >= rows * k_pad && out.len() >= n * rows);
    let s = &s[..scratch_len(n, k)];
    for (g, group) in s.chunks_exact(k4).enumerate() {
        let live = (n - 4 * g).min(4);
        for r in 0..rows {
            // SAFETY: r < rows and k4 <= k_pad, so the row lies inside w (w.len() >= rows k_pad,
            // asserted above); unchecked, as the bounds check cost the board per row and group.
            let wr = unsafe { w.get_unchecked(r * k_pad..r * k_pad + k4) };
            // On the DSP cores the whole turns in assembly (`dsp_turns`), the remainder below.
            #[cfg(all(target_arch = "arm", feature = "arm-dsp"))]
            let (done, [mut a0, mut a1, mut a2, mut a3]) = {
                let turns = wr.len() / 8;
                // SAFETY: `turns` turns read 8 turns bytes of the row and 8 turns entries of
                // the group (group.len() = wr.len() = k4), the entries 8-byte aligned.
                (8 * turns, unsafe { dsp_turns(wr.as_ptr(), group.as_ptr(), turns) })
            };
            #[cfg(not(all(target_arch = "arm", feature = "arm-dsp")))]
            let (done, [mut a0, mut a1, mut a2, mut a3]) = (0, [0i32; 4]);
            let (mut wq, mut gq) = (wr[done..].chunks_exact(8), group[done..].chunks_exact(8));
            for (c, q) in (&mut wq).zip(&mut gq) {
                let v = word(&c[..4]);
                let (ve, vo) = (even(v), odd(v));
                a0 = step(ve, vo, q[0], a0);
                a1 = step(ve, vo, q[1], a1);
                a2 = step(ve, vo, q[2], a2);
                a3 = step(ve, vo, q[3], a3);
                let v = word(&c[4..]);
                let (ve, vo) = (even(v), odd(v));
                a0 = step(ve, vo, q[4], a0);
                a1 = step(ve, vo, q[5], a1);
                a2 = step(ve, vo, q[6], a2);
                a3 = step(ve, vo, q[7], a3);
            }
            if let ([c0, c1, c2, c3], [e0, e1, e2, e3]) = (wq.remainder(), gq.remainder()) {
                let v = u32::from_le_bytes([*c0 as u8, *c1 as u8, *c2 as u8, *c3 as u8]);
                let (ve, vo) = (even(v), odd(v));
                a0 = step(ve, vo, *e0, a0);
                a1 = step(ve, vo, *e1, a1);
                a2 = step(ve, vo, *e2, a2);
                a3 = step(ve, vo, *e3, a3);
            }
            let base = 4 * g * rows + r;
            if live == 4 {
                // SAFETY: 4 g + 4 <= n, so base + 3 rows = (4 g + 3) rows + r < n rows <=
                // out.len() (asserted above). The four checked stores cost about 20 instructions
                // per 4 sums on the Cortex-M7 profile.
                unsafe {
                    *out.get_unchecked_mut(base) = a0;
                    *out.get_unchecked_mut(base + rows) = a1;
                    *out.get_unchecked_mut(base + 2 * rows) = a2;
                    *out.get_unchecked_mut(base + 3 * rows) = a3;
                }
            } else {
                for (p, a) in [a0, a1, a2, a3].into_iter().enumerate().take(live) {
                    out[base + p * rows] = a;
                }
            }
        }
    }
}

/// Compares [`expand`] + [`sums`] with [`super::dots_int8::dots_reference`] on pseudo-random
/// data of several shapes, pixel counts and `k` that are not multiples of 4 (the boards run
/// this at start). Returns the first mismatching (rows, pixels, k).
pub fn self_check() -> Result<(), (usize, usize, usize)> {
    let mut state = 0x9E37_79B9u32;
    const KP: usize = 64;
    let mut w = [0i8; 5 * KP];
    let mut x = [0i8; 8 * KP];
    let mut padded = [0i8; 8 * KP];
    let mut s = [0u64; 2 * KP];
    let (mut a, mut b) = ([0i32; 35], [0i32; 35]);
    for &(rows, n, k) in &[(1, 1, 4), (3, 4, 16), (5, 7, 18), (2, 5, 64), (4, 8, 33)] {
        super::dots_int8::check_bytes(&mut state, &mut w);
        super::dots_int8::check_bytes(&mut state, &mut x);
        // The reference on the same pixels zero-padded to KP columns, the weights' padding
        // left non-zero past k (it must meet zeros).
        padded.fill(0);
        for j in 0..n {
            padded[j * KP..j * KP + k].copy_from_slice(&x[j * k..j * k + k]);
        }
        let mut wz = w;
        for r in 0..rows {
            wz[r * KP + k..(r + 1) * KP].fill(0);
        }
        super::dots_int8::dots_reference(&wz, rows, &padded, n, KP, &mut a);
        expand(&x, k, k, n, &mut s);
        sums(&w, rows, KP, k, &s, n, &mut b);
        if a[..rows * n] != b[..rows * n] {
            return Err((rows, n, k));
        }
    }
    Ok(())
}
