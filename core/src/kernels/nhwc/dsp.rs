//! The Arm DSP-extension instructions the int8 kernels for Cortex-M4/M7-class cores use
//! (`SXTB16`, `SMLAD`, `SMLABB`, `SMLATT`, and a row of three `LDR`s), as inline assembly where
//! the `arm-dsp` feature says the core has them, else as plain Rust with the same results, so
//! that the kernels built on them ([`super::quads_int8`], [`super::depthwise_int8`]) run, and
//! are tested, on any host.

#[cfg(all(target_arch = "arm", feature = "arm-dsp"))]
mod ops {
    use core::arch::asm;

    /// Bytes 0 and 2 of `v`, sign-extended to the two halfwords (`SXTB16`).
    #[inline(always)]
    pub fn even(v: u32) -> u32 {
        let r: u32;
        // SAFETY: a register-only DSP instruction (the `arm-dsp` feature promises the extension).
        unsafe { asm!("sxtb16 {r}, {v}", r = lateout(reg) r, v = in(reg) v, options(pure, nomem, nostack)) };
        r
    }

    /// Bytes 1 and 3 of `v`, sign-extended to the two halfwords (`SXTB16`, rotated by 8).
    #[inline(always)]
    pub fn odd(v: u32) -> u32 {
        let r: u32;
        // SAFETY: as above.
        unsafe { asm!("sxtb16 {r}, {v}, ror #8", r = lateout(reg) r, v = in(reg) v, options(pure, nomem, nostack)) };
        r
    }

    /// acc + a.lo * b.lo + a.hi * b.hi, signed halfwords (`SMLAD`; it only sets the Q flag on
    /// overflow, which the kernels' sums never reach).
    #[inline(always)]
    pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        let r: i32;
        // SAFETY: as above.
        unsafe {
            asm!("smlad {r}, {a}, {b}, {c}", r = lateout(reg) r, a = in(reg) a, b = in(reg) b, c = in(reg) acc,
                 options(pure, nomem, nostack))
        };
        r
    }

    /// acc + a.lo * b.lo, signed halfwords (`SMLABB`).
    #[inline(always)]
    pub fn smlabb(a: u32, b: u32, acc: i32) -> i32 {
        let r: i32;
        // SAFETY: as above.
        unsafe {
            asm!("smlabb {r}, {a}, {b}, {c}", r = lateout(reg) r, a = in(reg) a, b = in(reg) b, c = in(reg) acc,
                 options(pure, nomem, nostack))
        };
        r
    }

    /// acc + a.hi * b.hi, signed halfwords (`SMLATT`).
    #[inline(always)]
    pub fn smlatt(a: u32, b: u32, acc: i32) -> i32 {
        let r: i32;
        // SAFETY: as above.
        unsafe {
            asm!("smlatt {r}, {a}, {b}, {c}", r = lateout(reg) r, a = in(reg) a, b = in(reg) b, c = in(reg) acc,
                 options(pure, nomem, nostack))
        };
        r
    }

    /// The words at `p`, `p + c` and `p + 2 c` (three `LDR`s off one base and one offset
    /// register, so the compiler keeps one pointer per row of taps instead of one per tap).
    ///
    /// # Safety
    /// The three 4-byte reads are inside one allocation; `p + c` and `p + 2 c` are 4-byte
    /// aligned or the core allows unaligned `LDR` (the Cortex-M4/M7 do).
    #[inline(always)]
    pub unsafe fn load3(p: *const i8, c: usize) -> (u32, u32, u32) {
        let (a, b, d): (u32, u32, u32);
        // SAFETY: the caller's promise.
        unsafe {
            asm!("ldr {a}, [{p}]", "ldr {b}, [{p}, {c}]", "ldr {d}, [{p}, {c}, lsl #1]",
                 a = out(reg) a, b = out(reg) b, d = out(reg) d, p = in(reg) p, c = in(reg) c,
                 options(pure, readonly, nostack, preserves_flags))
        };
        (a, b, d)
    }
}

/// The same instructions in plain Rust.
#[cfg(not(all(target_arch = "arm", feature = "arm-dsp")))]
mod ops {
    /// The signed halfwords of `v`: (low, high).
    #[inline(always)]
    fn halves(v: u32) -> (i32, i32) {
        (v as u16 as i16 as i32, (v >> 16) as u16 as i16 as i32)
    }

    /// Bytes 0 and 2 of `v`, sign-extended to the two halfwords.
    #[inline(always)]
    pub fn even(v: u32) -> u32 {
        let lo = v as u8 as i8 as i16 as u16 as u32;
        let hi = (v >> 16) as u8 as i8 as i16 as u16 as u32;
        lo | hi << 16
    }

    /// Bytes 1 and 3 of `v`, sign-extended to the two halfwords.
    #[inline(always)]
    pub fn odd(v: u32) -> u32 {
        even(v >> 8)
    }

    /// acc + a.lo * b.lo + a.hi * b.hi, signed halfwords.
    #[inline(always)]
    pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        let ((a0, a1), (b0, b1)) = (halves(a), halves(b));
        acc.wrapping_add(a0 * b0).wrapping_add(a1 * b1)
    }

    /// acc + a.lo * b.lo, signed halfwords.
    #[inline(always)]
    pub fn smlabb(a: u32, b: u32, acc: i32) -> i32 {
        acc.wrapping_add(halves(a).0 * halves(b).0)
    }

    /// acc + a.hi * b.hi, signed halfwords.
    #[inline(always)]
    pub fn smlatt(a: u32, b: u32, acc: i32) -> i32 {
        acc.wrapping_add(halves(a).1 * halves(b).1)
    }

    /// The words at `p`, `p + c` and `p + 2 c`, read unaligned.
    ///
    /// # Safety
    /// The three 4-byte reads are inside one allocation.
    #[inline(always)]
    pub unsafe fn load3(p: *const i8, c: usize) -> (u32, u32, u32) {
        // SAFETY: the caller's promise.
        unsafe {
            (
                (p as *const u32).read_unaligned(),
                (p.add(c) as *const u32).read_unaligned(),
                (p.add(2 * c) as *const u32).read_unaligned(),
            )
        }
    }
}

pub use ops::{even, load3, odd, smlabb, smlad, smlatt};
