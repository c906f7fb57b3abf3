//! Runs a convolution through homnet-core's fast path and its reference without std, prints
//! the largest difference, and exits 0 if they agree. x86_64 Linux only (raw syscalls).

#![no_std]
#![no_main]

extern crate alloc;

use alloc::vec;
use core::alloc::{GlobalAlloc, Layout};
use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicUsize, Ordering};
use homnet_core::kernels::nchw::ConvShape;
use homnet_core::kernels::reference;
use homnet_core::{Rng, Tensor};

core::arch::global_asm!(
    ".globl _start",
    "_start:",
    "xor ebp, ebp",
    "and rsp, -16",
    "call {main}",
    "ud2",
    main = sym rust_main,
);

fn sys_write(fd: usize, buf: &[u8]) {
    // SAFETY: write(2) with a valid buffer.
    unsafe {
        core::arch::asm!("syscall", inlateout("rax") 1usize => _, in("rdi") fd, in("rsi") buf.as_ptr(), in("rdx") buf.len(),
                         lateout("rcx") _, lateout("r11") _, options(nostack));
    }
}

fn sys_exit(code: usize) -> ! {
    // SAFETY: exit_group(2) does not return.
    unsafe {
        core::arch::asm!("syscall", in("rax") 231usize, in("rdi") code, options(noreturn, nostack));
    }
}

struct Out;
impl core::fmt::Write for Out {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        sys_write(1, s.as_bytes());
        Ok(())
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    let _ = core::fmt::write(&mut Out, format_args!("probe panicked: {info}\n"));
    sys_exit(101)
}

const HEAP: usize = 64 << 20;
#[repr(C, align(64))]
struct Arena(UnsafeCell<[u8; HEAP]>);
// SAFETY: the bump allocator hands out disjoint ranges via an atomic offset.
unsafe impl Sync for Arena {}
static ARENA: Arena = Arena(UnsafeCell::new([0; HEAP]));
static NEXT: AtomicUsize = AtomicUsize::new(0);

struct Bump;
// SAFETY: returns aligned, disjoint, in-bounds ranges or null.
unsafe impl GlobalAlloc for Bump {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let mut cur = NEXT.load(Ordering::Relaxed);
        loop {
            let start = (cur + l.align() - 1) & !(l.align() - 1);
            let end = start + l.size();
            if end > HEAP {
                return core::ptr::null_mut();
            }
            match NEXT.compare_exchange(cur, end, Ordering::Relaxed, Ordering::Relaxed) {
                Ok(_) => return unsafe { (ARENA.0.get() as *mut u8).add(start) },
                Err(c) => cur = c,
            }
        }
    }
    unsafe fn dealloc(&self, _: *mut u8, _: Layout) {}
}

#[global_allocator]
static A: Bump = Bump;

#[no_mangle]
pub unsafe extern "C" fn memcpy(d: *mut u8, s: *const u8, n: usize) -> *mut u8 {
    unsafe { core::arch::asm!("rep movsb", inout("rcx") n => _, inout("rdi") d => _, inout("rsi") s => _, options(nostack)) };
    d
}

#[no_mangle]
pub unsafe extern "C" fn memmove(d: *mut u8, s: *const u8, n: usize) -> *mut u8 {
    if (d as usize) <= (s as usize) || (d as usize) >= (s as usize + n) {
        return unsafe { memcpy(d, s, n) };
    }
    for i in (0..n).rev() {
        unsafe { core::ptr::write_volatile(d.add(i), core::ptr::read_volatile(s.add(i))) };
    }
    d
}

#[no_mangle]
pub unsafe extern "C" fn memset(d: *mut u8, c: i32, n: usize) -> *mut u8 {
    unsafe { core::arch::asm!("rep stosb", inout("rcx") n => _, inout("rdi") d => _, in("al") c as u8, options(nostack)) };
    d
}

#[no_mangle]
pub unsafe extern "C" fn memcmp(a: *const u8, b: *const u8, n: usize) -> i32 {
    for i in 0..n {
        let (x, y) = unsafe { (core::ptr::read_volatile(a.add(i)), core::ptr::read_volatile(b.add(i))) };
        if x != y {
            return x as i32 - y as i32;
        }
    }
    0
}

#[no_mangle]
pub unsafe extern "C" fn bcmp(a: *const u8, b: *const u8, n: usize) -> i32 {
    unsafe { memcmp(a, b, n) }
}

#[no_mangle]
pub extern "C" fn rust_eh_personality() {}

extern "C" fn rust_main() -> ! {
    let mut rng = Rng::new(7);
    let (n, c, h, w, m) = (2, 3, 9, 7, 5);
    let x = Tensor::from_fn(&[n, c, h, w], |_| rng.range(-1.0, 1.0)).unwrap();
    let wt = Tensor::from_fn(&[m, c, 3, 3], |_| rng.range(-1.0, 1.0)).unwrap();
    let fast = homnet_core::ops::conv2d::forward(&x, &wt, None, 1, 1).unwrap();
    let s = ConvShape::new(n, c, h, w, m, 3, 3, 1, 1).unwrap();
    let mut slow = vec![0.0f32; fast.numel()];
    reference::conv2d_forward(&s, x.data(), wt.data(), None, &mut slow);
    let diff = fast.data().iter().zip(&slow).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    let _ = core::fmt::write(&mut Out, format_args!("homnet-core without std: conv fast vs reference max |diff| = {diff:e}\n"));
    sys_exit(if diff < 1e-4 { 0 } else { 1 })
}
