//! HomographyNet (paper preset, int8) bare metal on a Cortex-A53 (QEMU virt, EL1, MMU off; the
//! target's strict alignment keeps every access legal on Device memory). Output and exit over
//! AArch64 semihosting (`hlt #0xf000`). Inference time from the generic timer: under
//! `qemu -icount shift=0` one instruction is 1 ns and CNTVCT runs at 62.5 MHz, so
//! instructions = ticks x 16.

#![no_std]
#![no_main]

use core::cell::UnsafeCell;

include!(concat!(env!("OUT_DIR"), "/budget.rs"));

static MODEL: &[u8] = include_bytes!(env!("HOMNET_MODEL"));
static PAIRS: &[u8] = include_bytes!(env!("HOMNET_PAIRS"));

core::arch::global_asm!(
    ".section .text.boot, \"ax\"",
    ".global _start",
    "_start:",
    "    ldr x0, =__stack_top",
    "    mov sp, x0",
    // FP/SIMD on at EL1 (CPACR_EL1.FPEN = 0b11).
    "    mrs x0, cpacr_el1",
    "    orr x0, x0, #(3 << 20)",
    "    msr cpacr_el1, x0",
    "    isb",
    // Zero .bss.
    "    ldr x0, =__bss_start",
    "    ldr x1, =__bss_end",
    "1:  cmp x0, x1",
    "    b.hs 2f",
    "    str xzr, [x0], #8",
    "    b 1b",
    "2:  bl rust_main",
    "3:  wfe",
    "    b 3b",
);

fn semihost(op: u64, arg: u64) -> u64 {
    let r: u64;
    // SAFETY: the semihosting call reads only the memory `arg` points to.
    unsafe { core::arch::asm!("hlt #0xf000", inout("x0") op => r, in("x1") arg, options(nostack)) };
    r
}

fn print(s: &str) {
    let mut buf = [0u8; 512];
    for chunk in s.as_bytes().chunks(510) {
        buf[..chunk.len()].copy_from_slice(chunk);
        buf[chunk.len()] = 0;
        semihost(0x04, buf.as_ptr() as u64); // SYS_WRITE0
    }
}

fn println(s: &str) {
    print(s);
    print("\n");
}

fn exit(code: u64) -> ! {
    let block = [0x20026u64, code]; // ADP_Stopped_ApplicationExit, exit status
    semihost(0x18, block.as_ptr() as u64); // SYS_EXIT
    loop {}
}

fn ticks() -> u64 {
    let t: u64;
    // SAFETY: reading the virtual counter has no side effects.
    unsafe { core::arch::asm!("isb", "mrs {}, cntvct_el0", out(reg) t) };
    t
}

#[repr(C, align(64))]
struct Buf<const N: usize>(UnsafeCell<[u8; N]>);
// SAFETY: single core, used once by `rust_main`.
unsafe impl<const N: usize> Sync for Buf<N> {}
static ARENA: Buf<ARENA_BYTES> = Buf(UnsafeCell::new([0; ARENA_BYTES]));
static INPUT: Buf<{ INPUT_FLOATS * 4 }> = Buf(UnsafeCell::new([0; INPUT_FLOATS * 4]));

#[global_allocator]
static HEAP: homnet_firmware_sim::BumpHeap<HEAP_BYTES> = homnet_firmware_sim::BumpHeap::new();

struct Line([u8; 256], usize);
impl core::fmt::Write for Line {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        let n = s.len().min(self.0.len() - self.1);
        self.0[self.1..self.1 + n].copy_from_slice(&s.as_bytes()[..n]);
        self.1 += n;
        Ok(())
    }
}

fn say(args: core::fmt::Arguments) {
    use core::fmt::Write;
    let mut l = Line([0; 256], 0);
    let _ = l.write_fmt(args);
    println(core::str::from_utf8(&l.0[..l.1]).unwrap_or("?"));
}

#[unsafe(no_mangle)]
extern "C" fn rust_main() -> ! {
    say(format_args!(
        "homnet cortex-a53: model {} bytes, pairs {} bytes; arena {} bytes",
        MODEL.len(),
        PAIRS.len(),
        ARENA_BYTES
    ));
    // SAFETY: the only references to the arena and input buffers; INPUT is 64-byte aligned and
    // INPUT_FLOATS * 4 bytes long, and any bit pattern is a valid f32.
    let (arena, input) =
        unsafe { (&mut *ARENA.0.get(), core::slice::from_raw_parts_mut(INPUT.0.get() as *mut f32, INPUT_FLOATS)) };
    let mut read = ticks;
    let r = homnet_firmware_sim::run(
        MODEL,
        PAIRS,
        arena,
        input,
        &mut |l| println(l),
        Some(homnet_firmware_sim::Clock { name: "timer_ticks", read: &mut read }),
        homnet_firmware_sim::Load::Full,
    );
    say(format_args!("heap_used {}", HEAP.used()));
    match r {
        Ok(()) => exit(0),
        Err(e) => {
            println("error:");
            println(&e);
            exit(1)
        }
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    say(format_args!("panic: {info}"));
    exit(1)
}
