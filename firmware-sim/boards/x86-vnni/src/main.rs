//! The x86-vnni board profile: a bare-metal x86_64 program (no OS) run under Bochs' Tiger Lake
//! CPU model, which has AVX-512 VNNI (this project's own machines do not). With the VNNI kernel
//! compiled in and selected it checks the int8 kernels, then reads an int8 model and test pairs
//! from the disk (ATA PIO; `run-bochs.sh` writes them after the program) and runs them through
//! the engine, printing on Bochs' port 0xE9 console, and powers off through Bochs' shutdown port.
//!
//! Printed lines (checked by `firmware-sim/run-bochs.sh`):
//! - `vnni_selected yes|no`: whether the no_std build selects the VNNI kernel;
//! - `vnni_dots ok <cases>`: random shapes (rows 1-19, columns 1-9, k_pad 32-1152) with
//!   non-negative inputs, every result equal to `dots_reference`;
//! - then `homnet_firmware_sim::run`'s lines, compared with the host's int8 engine bit for bit:
//!   `kernel_check ok` (`kernels::nhwc::dots_int8::self_check`), one `pair` line per pair, `arena_bytes`.

#![no_std]
#![no_main]

use core::fmt::Write;
use homnet_core::kernels::nhwc::dots_int8::{dots, dots_reference};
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

#[global_allocator]
static HEAP: homnet_firmware_sim::BumpHeap<{ 1 << 20 }> = homnet_firmware_sim::BumpHeap::new();

fn inb(port: u16) -> u8 {
    let v: u8;
    // SAFETY: port I/O to the emulated ATA controller.
    unsafe { core::arch::asm!("in al, dx", out("al") v, in("dx") port, options(nomem, nostack, preserves_flags)) };
    v
}

fn inw(port: u16) -> u16 {
    let v: u16;
    // SAFETY: as inb.
    unsafe { core::arch::asm!("in ax, dx", out("ax") v, in("dx") port, options(nomem, nostack, preserves_flags)) };
    v
}

/// Reads `dst.len() / 512` sectors from LBA `lba` of the primary ATA disk (28-bit PIO).
fn ata_read(lba: u32, dst: &mut [u8]) -> Result<(), &'static str> {
    let sectors = dst.len() / 512;
    let mut done = 0;
    while done < sectors {
        let n = (sectors - done).min(255);
        let l = lba + done as u32;
        while inb(0x1F7) & 0x80 != 0 {}
        outb(0x1F6, 0xE0 | ((l >> 24) & 0x0F) as u8);
        outb(0x1F2, n as u8);
        outb(0x1F3, l as u8);
        outb(0x1F4, (l >> 8) as u8);
        outb(0x1F5, (l >> 16) as u8);
        outb(0x1F7, 0x20);
        for s in 0..n {
            loop {
                let st = inb(0x1F7);
                if st & 0x01 != 0 {
                    return Err("the disk reported an error");
                }
                if st & 0x80 == 0 && st & 0x08 != 0 {
                    break;
                }
            }
            for w in dst[(done + s) * 512..][..512].chunks_exact_mut(2) {
                w.copy_from_slice(&inw(0x1F0).to_le_bytes());
            }
        }
        done += n;
    }
    Ok(())
}

/// Where the data blob goes (identity-mapped by boot.S; Bochs is given 64 MiB).
const DATA_AT: usize = 0x100_0000;
const DATA_MAX: usize = 32 << 20;
/// The blob's first sector: after the boot sector and the 1024 sectors of this program.
const DATA_LBA: u32 = 1025;

/// The blob: a 512-byte header (`HNDATA01`, model bytes, pairs bytes as u32 LE), the model, the
/// pairs (each part starting on a sector).
fn load_data() -> Result<(&'static [u8], &'static [u8]), &'static str> {
    let mut head = [0u8; 512];
    ata_read(DATA_LBA, &mut head)?;
    if &head[..8] != b"HNDATA01" {
        return Err("no data blob after the program on the disk");
    }
    let word = |i: usize| u32::from_le_bytes([head[i], head[i + 1], head[i + 2], head[i + 3]]) as usize;
    let (model_len, pairs_len) = (word(8), word(12));
    let (ms, ps) = (model_len.div_ceil(512), pairs_len.div_ceil(512));
    if (ms + ps) * 512 > DATA_MAX {
        return Err("the data blob is larger than its window");
    }
    // SAFETY: DATA_AT .. DATA_AT + DATA_MAX is RAM nothing else uses (above the stack at 8 MiB).
    let buf = unsafe { core::slice::from_raw_parts_mut(DATA_AT as *mut u8, (ms + ps) * 512) };
    ata_read(DATA_LBA + 1, buf)?;
    let buf: &'static [u8] = buf;
    Ok((&buf[..model_len], &buf[ms * 512..ms * 512 + pairs_len]))
}

const ARENA_BYTES: usize = 1 << 18;
const INPUT_FLOATS: usize = 2 * 128 * 128;

#[repr(C, align(64))]
struct Buf<const N: usize>(core::cell::UnsafeCell<[u8; N]>);
// SAFETY: one CPU, used once by `board_main`.
unsafe impl<const N: usize> Sync for Buf<N> {}
static ARENA: Buf<ARENA_BYTES> = Buf(core::cell::UnsafeCell::new([0; ARENA_BYTES]));
static INPUT: Buf<{ INPUT_FLOATS * 4 }> = Buf(core::cell::UnsafeCell::new([0; INPUT_FLOATS * 4]));

// The C memory functions the compiler calls (no libc here). memcpy and memset move 64 bytes
// per AVX-512 instruction, the tail under a byte mask (masked-out bytes are never touched, so
// nothing past the buffers is read), as a libc's vector memcpy would; a `rep movsb` loop, which
// this file used before, counts one instruction per byte under Bochs. Intrinsics, not plain
// loops, so the compiler cannot turn them back into calls to themselves.
#[unsafe(no_mangle)]
unsafe extern "C" fn memset(dst: *mut u8, v: i32, n: usize) -> *mut u8 {
    use core::arch::x86_64::*;
    // SAFETY: the caller passes n writable bytes at dst; AVX-512 F/BW are enabled for the whole
    // image (.cargo/config.toml) and the boot sector enables their state.
    unsafe {
        let fill = _mm512_set1_epi8(v as i8);
        let mut i = 0;
        while i + 64 <= n {
            _mm512_storeu_si512(dst.add(i) as *mut _, fill);
            i += 64;
        }
        if i < n {
            _mm512_mask_storeu_epi8(dst.add(i) as *mut _, u64::MAX >> (64 - (n - i)), fill);
        }
    }
    dst
}

#[unsafe(no_mangle)]
unsafe extern "C" fn memcpy(dst: *mut u8, src: *const u8, n: usize) -> *mut u8 {
    use core::arch::x86_64::*;
    // SAFETY: the caller passes n readable bytes at src and n writable, non-overlapping at dst;
    // the features as in memset.
    unsafe {
        let mut i = 0;
        while i + 64 <= n {
            _mm512_storeu_si512(dst.add(i) as *mut _, _mm512_loadu_si512(src.add(i) as *const _));
            i += 64;
        }
        if i < n {
            let m = u64::MAX >> (64 - (n - i));
            _mm512_mask_storeu_epi8(dst.add(i) as *mut _, m, _mm512_maskz_loadu_epi8(m, src.add(i) as *const _));
        }
    }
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
    let (model, pairs) = match load_data() {
        Ok(d) => d,
        Err(e) => {
            let _ = writeln!(con, "error: {e}");
            power_off()
        }
    };
    // SAFETY: the only references to the arena and input buffers; INPUT is 64-byte aligned and
    // INPUT_FLOATS * 4 bytes long, and any bit pattern is a valid f32.
    let (arena, input) =
        unsafe { (&mut *ARENA.0.get(), core::slice::from_raw_parts_mut(INPUT.0.get() as *mut f32, INPUT_FLOATS)) };
    // Bochs advances the time-stamp counter by one per instruction (checked: the counter read
    // just before power-off is within a few hundred of Bochs' own instruction count), so the
    // difference is one inference's instruction count.
    // SAFETY: rdtsc has no side effects.
    let mut read = || unsafe { core::arch::x86_64::_rdtsc() };
    let r = homnet_firmware_sim::run(
        model,
        pairs,
        arena,
        input,
        &mut |l| {
            let _ = writeln!(Console, "{l}");
        },
        Some(homnet_firmware_sim::Clock { name: "tsc_ticks", read: &mut read }),
        homnet_firmware_sim::Load::Full,
    );
    let _ = writeln!(con, "heap_used {}", HEAP.used());
    // SAFETY: rdtsc has no side effects.
    let _ = writeln!(con, "tsc_end {}", unsafe { core::arch::x86_64::_rdtsc() });
    if let Err(e) = r {
        let _ = writeln!(con, "error: {e}");
    }
    power_off()
}
