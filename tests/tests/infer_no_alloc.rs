//! The forward pass allocates nothing: a counting global allocator watches this thread while
//! the f32 and int8 engines run (after the model is loaded and the arena handed in).

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::int8::{Int8Model, Kernels};
use homnet_core::infer::{f32 as engine_f32, int8, Plan, Precision};
use homnet_core::model::NetConfig;
use homnet_core::quant::quantize::{calibrate, quantize};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static WATCHING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if WATCHING.with(|w| w.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn watched<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    WATCHING.with(|w| w.set(true));
    let r = f();
    WATCHING.with(|w| w.set(false));
    (r, ALLOCATIONS.load(Ordering::SeqCst) - before)
}

#[test]
fn forward_passes_allocate_nothing() {
    let cfg =
        NetConfig { input: 32, convs: vec![8, 8, 16, 16], pool_after: vec![1, 3], fc: 24, outputs: 8, dropout: 0.5 };
    let bytes = homnet_train::bench::random_weights(&cfg, 1).unwrap();
    let fm = engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let inputs = homnet_train::bench::synthetic_inputs(32, 4, 2);
    let q = quantize(&fm, &calibrate(&fm, &inputs).unwrap(), &[]).unwrap();
    let qf = SafeTensors::parse(&q).unwrap();
    let qm = Int8Model::from_file(&qf).unwrap();
    let (pf, pq) = (Plan::new(&cfg, Precision::F32).unwrap(), Plan::new(&cfg, Precision::Int8).unwrap());
    let (mut af, mut aq) = (vec![0u8; pf.arena_bytes], vec![0u8; pq.arena_bytes]);
    let mut out = [0.0f32; 8];
    // Warm up (the kernels' CPU-feature cache is filled once per process).
    int8::forward(&qm, &pq, &inputs[0], &mut aq, &mut out, Kernels::Fast).unwrap();
    let (r, n) = watched(|| engine_f32::forward(&fm, &pf, &inputs[1], &mut af, &mut out, None));
    r.unwrap();
    assert_eq!(n, 0, "the f32 forward pass allocated {n} times");
    for k in [Kernels::Fast, Kernels::Reference] {
        let (r, n) = watched(|| int8::forward(&qm, &pq, &inputs[1], &mut aq, &mut out, k));
        r.unwrap();
        assert_eq!(n, 0, "the int8 forward pass ({k:?}) allocated {n} times");
    }
    // The counter works: a Vec counts.
    let (_, n) = watched(|| vec![1u8; 10]);
    assert_eq!(n, 1);
}
