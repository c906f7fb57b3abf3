//! HomographyNet (compact or mobile preset, int8; one network or a cascade) on a Cortex-M7: the
//! models and pairs in flash, the
//! engine's arena a static array, and no heap at all: the model is read in place
//! (`Load::InPlace`) and the global allocator refuses every request, counting them (a run that
//! asked for memory would fail, and print how often it asked).
//! Prints each pair's offsets over semihosting, the arena size, and the SysTick ticks per
//! inference (under `qemu -icount shift=0` one instruction is 1 ns of virtual time and SysTick
//! runs at the MPS2 board's 25 MHz, so instructions = ticks x 40).

#![no_std]
#![no_main]

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicU32, Ordering};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::{entry, exception};
use cortex_m_semihosting::{debug, hprintln};

include!(concat!(env!("OUT_DIR"), "/budget.rs"));

/// The stages: u32 count, u32 length per stage, each stage from a multiple of 8 (build.rs).
static MODELS: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/models.bin"));
static PAIRS: &[u8] = include_bytes!(env!("HOMNET_PAIRS"));

#[repr(C, align(64))]
struct Arena(UnsafeCell<[u8; ARENA_BYTES]>);
// SAFETY: single core, used by `main` only.
unsafe impl Sync for Arena {}
static ARENA: Arena = Arena(UnsafeCell::new([0; ARENA_BYTES]));

#[repr(C, align(8))]
struct Input(UnsafeCell<[f32; INPUT_FLOATS]>);
// SAFETY: single core, used by `main` only.
unsafe impl Sync for Input {}
static INPUT: Input = Input(UnsafeCell::new([0.0; INPUT_FLOATS]));

#[repr(C, align(8))]
struct Patch(UnsafeCell<[f32; PATCH_FLOATS]>);
// SAFETY: single core, used by `main` only.
unsafe impl Sync for Patch {}
static PATCH: Patch = Patch(UnsafeCell::new([0.0; PATCH_FLOATS]));

/// The stages in the blob (at most `MAX_STAGES`; build.rs checked the count).
fn stages() -> ([&'static [u8]; homnet_firmware_sim::MAX_STAGES], usize) {
    let word = |i: usize| u32::from_le_bytes([MODELS[i], MODELS[i + 1], MODELS[i + 2], MODELS[i + 3]]) as usize;
    let n = word(0).min(homnet_firmware_sim::MAX_STAGES);
    let mut out: [&[u8]; homnet_firmware_sim::MAX_STAGES] = [&[]; homnet_firmware_sim::MAX_STAGES];
    let mut at = 4 + 4 * word(0);
    for (k, slot) in out.iter_mut().enumerate().take(n) {
        at = at.next_multiple_of(8);
        let len = word(4 + 4 * k);
        *slot = &MODELS[at..at + len];
        at += len;
    }
    (out, n)
}

/// The allocator of a program that must not allocate: every request is refused and counted.
struct Refuse;
static REFUSED: AtomicU32 = AtomicU32::new(0);

// SAFETY: returning null is the documented way to refuse a request; dealloc is never reached.
unsafe impl core::alloc::GlobalAlloc for Refuse {
    unsafe fn alloc(&self, _: core::alloc::Layout) -> *mut u8 {
        REFUSED.fetch_add(1, Ordering::Relaxed);
        core::ptr::null_mut()
    }
    unsafe fn dealloc(&self, _: *mut u8, _: core::alloc::Layout) {}
}

#[global_allocator]
static HEAP: Refuse = Refuse;

static WRAPS: AtomicU32 = AtomicU32::new(0);
const RELOAD: u32 = 0x00FF_FFFF;

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

fn ticks(syst: &cortex_m::peripheral::SYST) -> u64 {
    loop {
        let w = WRAPS.load(Ordering::Relaxed);
        let v = cortex_m::peripheral::SYST::get_current();
        if WRAPS.load(Ordering::Relaxed) == w {
            let _ = syst;
            return w as u64 * (RELOAD as u64 + 1) + (RELOAD - v) as u64;
        }
    }
}

#[entry]
fn main() -> ! {
    let mut cp = cortex_m::Peripherals::take().unwrap();
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(RELOAD);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();
    cp.SYST.enable_interrupt();
    let (models, n) = stages();
    let model_bytes: usize = models[..n].iter().map(|m| m.len()).sum();
    hprintln!(
        "homnet cortex-m7: {} stage(s), models {} bytes, pairs {} bytes in flash; arena {} bytes",
        n,
        model_bytes,
        PAIRS.len(),
        ARENA_BYTES
    );
    // SAFETY: the only references to ARENA, INPUT and PATCH, taken once.
    let (arena, input, patch) = unsafe { (&mut *ARENA.0.get(), &mut *INPUT.0.get(), &mut *PATCH.0.get()) };
    let syst = &cp.SYST;
    let mut read = || ticks(syst);
    let clock = Some(homnet_firmware_sim::Clock { name: "systick_ticks", read: &mut read });
    let r = if n == 1 {
        homnet_firmware_sim::run(
            models[0],
            PAIRS,
            arena,
            input,
            &mut |l| hprintln!("{}", l),
            clock,
            homnet_firmware_sim::Load::InPlace,
        )
    } else {
        homnet_firmware_sim::run_cascade(&models[..n], PAIRS, arena, patch, input, &mut |l| hprintln!("{}", l), clock)
    };
    hprintln!("heap_used 0 (no heap; allocation requests refused: {})", REFUSED.load(Ordering::Relaxed));
    match r {
        Ok(()) => debug::exit(debug::EXIT_SUCCESS),
        Err(e) => {
            hprintln!("error: {}", e);
            debug::exit(debug::EXIT_FAILURE)
        }
    }
    loop {}
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    hprintln!("panic: {} (allocation requests refused: {})", info, REFUSED.load(Ordering::Relaxed));
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}
