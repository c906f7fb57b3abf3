//! The x86-vnni board profile: a bare-metal x86_64 program (no OS) run under Bochs' Tiger Lake
//! CPU model, which has AVX-512 VNNI (this project's own machines do not). It runs homnet-core's
//! int8 kernel checks with the VNNI kernel compiled in and selected, prints the results on
//! Bochs' port 0xE9 console, and powers off through Bochs' shutdown port.
//!
//! Printed lines (compared by `firmware-sim/run-bochs.sh`):
//! - `vnni_selected yes|no`: whether the no_std build selects the VNNI kernel;
//! - `kernel_check ok`: `kernels::int8::self_check` (fast dot kernels == portable, 5 shapes,
//!   signed and non-negative inputs, the extremes often);
//! - `vnni_dots ok <cases>`: random shapes (rows 1-19, columns 1-9, k_pad 32-1152) with
//!   non-negative inputs, every result equal to `dots_reference`.

#![no_std]
#![no_main]

use core::fmt::Write;
use homnet_core::kernels::int8::{dots, dots_reference, self_check};
use homnet_core::kernels::simd::vnni_available;

core::arch::global_asm!(
    ".section .text.start, \"ax\"",
    ".globl _start",
    "_start:",
    "lea rdi, [rip + __bss_start]",
    "lea rcx, [rip + __bss_end]",
    "sub rcx, rdi",
    "xor eax, eax",
    "cld",
    "rep stosb",
    "and rsp, -16",
    "call {main}",
    "ud2",
    main = sym board_main,
);

fn outb(port: u16, v: u8) {
    // SAFETY: port I/O to Bochs' debug console (0xE9) and shutdown port (0x8900).
    unsafe { core::arch::asm!("out dx, al", in("dx") port, in("al") v, options(nomem, nostack, preserves_flags)) };
}

struct Console;
impl Write for Console {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        s.bytes().for_each(|b| outb(0xE9, b));
        Ok(())
    }
}

fn power_off() -> ! {
    b"Shutdown".iter().for_each(|&b| outb(0x8900, b));
    loop {
        // SAFETY: halting the only CPU; nothing follows.
        unsafe { core::arch::asm!("cli; hlt", options(nomem, nostack)) };
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    let _ = writeln!(Console, "panic: {info}");
    power_off()
}

/// The allocator homnet-core's `alloc` needs linked; nothing here allocates.
struct NoHeap;
// SAFETY: alloc always fails (returns null), which the GlobalAlloc contract allows.
unsafe impl core::alloc::GlobalAlloc for NoHeap {
    unsafe fn alloc(&self, _: core::alloc::Layout) -> *mut u8 {
        core::ptr::null_mut()
    }
    unsafe fn dealloc(&self, _: *mut u8, _: core::alloc::Layout) {}
}
#[global_allocator]
static HEAP: NoHeap = NoHeap;

// The C memory functions the compiler calls (no libc here); string instructions, so the
// compiler cannot turn them back into calls to themselves.
#[unsafe(no_mangle)]
unsafe extern "C" fn memset(dst: *mut u8, v: i32, n: usize) -> *mut u8 {
    // SAFETY: the caller passes n writable bytes at dst.
    unsafe {
        core::arch::asm!("rep stosb", inout("rdi") dst => _, inout("rcx") n => _, in("al") v as u8, options(nostack))
    };
    dst
}

#[unsafe(no_mangle)]
unsafe extern "C" fn memcpy(dst: *mut u8, src: *const u8, n: usize) -> *mut u8 {
    // SAFETY: the caller passes n readable bytes at src and n writable, non-overlapping at dst.
    unsafe {
        core::arch::asm!("rep movsb", inout("rdi") dst => _, inout("rsi") src => _, inout("rcx") n => _, options(nostack))
    };
    dst
}

#[unsafe(no_mangle)]
unsafe extern "C" fn memmove(dst: *mut u8, src: *const u8, n: usize) -> *mut u8 {
    if (dst as usize) <= (src as usize) || (dst as usize) >= (src as usize) + n {
        // SAFETY: forward copy is safe when dst does not start inside src.
        return unsafe { memcpy(dst, src, n) };
    }
    // SAFETY: backwards from the last byte, direction flag restored.
    unsafe {
        core::arch::asm!("std", "rep movsb", "cld", inout("rdi") dst.add(n - 1) => _, inout("rsi") src.add(n - 1) => _,
                         inout("rcx") n => _, options(nostack))
    };
    dst
}

#[unsafe(no_mangle)]
unsafe extern "C" fn memcmp(a: *const u8, b: *const u8, n: usize) -> i32 {
    for i in 0..n {
        // SAFETY: the caller passes n readable bytes at a and b; volatile keeps this a loop.
        let (x, y) = unsafe { (a.add(i).read_volatile(), b.add(i).read_volatile()) };
        if x != y {
            return x as i32 - y as i32;
        }
    }
    0
}

#[unsafe(no_mangle)]
unsafe extern "C" fn bcmp(a: *const u8, b: *const u8, n: usize) -> i32 {
    // SAFETY: as memcmp.
    unsafe { memcmp(a, b, n) }
}

const MAX_ROWS: usize = 19;
const MAX_COLS: usize = 9;
const MAX_K: usize = 1152;
static mut W: [i8; MAX_ROWS * MAX_K] = [0; MAX_ROWS * MAX_K];
static mut X: [i8; MAX_COLS * MAX_K] = [0; MAX_COLS * MAX_K];
static mut A: [i32; MAX_ROWS * MAX_COLS] = [0; MAX_ROWS * MAX_COLS];
static mut B: [i32; MAX_ROWS * MAX_COLS] = [0; MAX_ROWS * MAX_COLS];

extern "C" fn board_main() -> ! {
    let mut con = Console;
    let _ = writeln!(con, "vnni_selected {}", if vnni_available() { "yes" } else { "no" });
    match self_check() {
        Ok(()) => {
            let _ = writeln!(con, "kernel_check ok");
        }
        Err((r, c, k)) => {
            let _ = writeln!(con, "kernel_check FAILED rows {r} cols {c} k_pad {k}");
        }
    }
    // SAFETY: single-threaded program; these statics are only used here.
    let (w, x, a, b) = unsafe {
        (
            &mut *core::ptr::addr_of_mut!(W),
            &mut *core::ptr::addr_of_mut!(X),
            &mut *core::ptr::addr_of_mut!(A),
            &mut *core::ptr::addr_of_mut!(B),
        )
    };
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let cases = 120;
    for case in 0..cases {
        let rows = 1 + (next() % MAX_ROWS as u64) as usize;
        let cols = 1 + (next() % MAX_COLS as u64) as usize;
        let k_pad = 32 * (1 + (next() % (MAX_K as u64 / 32)) as usize);
        for v in w[..rows * k_pad].iter_mut() {
            *v = match next() % 8 {
                0 => 127,
                1 => -128,
                _ => next() as i8,
            };
        }
        for v in x[..cols * k_pad].iter_mut() {
            *v = if next() % 8 == 0 { 127 } else { (next() % 128) as i8 };
        }
        dots_reference(w, rows, x, cols, k_pad, a);
        dots(w, rows, x, cols, k_pad, b);
        if a[..rows * cols] != b[..rows * cols] {
            let _ = writeln!(con, "vnni_dots FAILED case {case}: rows {rows} cols {cols} k_pad {k_pad}");
            power_off();
        }
    }
    let _ = writeln!(con, "vnni_dots ok {cases}");
    power_off()
}
