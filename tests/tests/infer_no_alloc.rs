//! The forward pass allocates nothing: a counting global allocator watches every thread while
//! the f32 and int8 engines run, after the model is loaded and the arena handed in (this file
//! holds one test, so nothing else runs in the window). Called from outside a rayon pool, as on
//! a board, both kinds of kernels run on the calling thread. Inside a pool the fast kernels
//! spread over its workers and the engine still asks for no memory, but rayon's scheduler
//! itself allocated a little bookkeeping now and then (2 allocations in some of 20 runs when
//! tried), so that case is not claimed here.

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::int8::{Int8Model, Kernels};
use homnet_core::infer::{f32 as engine_f32, int8, Plan, Precision};
use homnet_core::model::config::Widths;
use homnet_core::model::NetConfig;
use homnet_core::quant::quantize::{calibrate, quantize};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
static WATCHING: AtomicBool = AtomicBool::new(false);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if WATCHING.load(Ordering::SeqCst) {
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
    WATCHING.store(true, Ordering::SeqCst);
    let r = f();
    WATCHING.store(false, Ordering::SeqCst);
    (r, ALLOCATIONS.load(Ordering::SeqCst) - before)
}

#[test]
fn forward_passes_allocate_nothing() {
    let cfg = NetConfig {
        arch: homnet_core::model::config::Arch::Plain,
        input: 32,
        convs: Widths::of(&[8, 8, 16, 16]),
        pool_after: Widths::of(&[1, 3]),
        fc: 24,
        outputs: 8,
        dropout: 0.5,
    };
    let bytes = homnet_train::bench::random_weights(&cfg, 1).unwrap();
    let fm = engine_f32::F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let inputs = homnet_train::bench::synthetic_inputs(32, 4, 2);
    let q = quantize(&fm, &calibrate(&fm, &inputs).unwrap(), &[]).unwrap();
    let qf = SafeTensors::parse(&q).unwrap();
    // Loading times the int8 kernels on rayon's global pool (`infer::int8::tune`), which starts
    // its workers; a job run on every worker waits until each has started (a worker starting
    // up allocates), so none of that falls in the watched windows below.
    let qm = Int8Model::from_file(&qf).unwrap();
    rayon::broadcast(|_| ());
    let (pf, pq) = (Plan::new(&cfg, Precision::F32).unwrap(), Plan::new(&cfg, Precision::Int8).unwrap());
    let (mut af, mut aq) = (vec![0u8; pf.arena_bytes], vec![0u8; pq.arena_bytes]);
    let mut out = [0.0f32; 8];
    // Warm up (the kernels' CPU-feature cache and rayon's pool are set up once per process).
    int8::forward(&qm, &pq, &inputs[0], &mut aq, &mut out, Kernels::Fast).unwrap();
    engine_f32::forward(&fm, &pf, &inputs[0], &mut af, &mut out, None, Kernels::Fast).unwrap();
    for k in [Kernels::Fast, Kernels::Reference] {
        let (r, n) = watched(|| engine_f32::forward(&fm, &pf, &inputs[1], &mut af, &mut out, None, k));
        r.unwrap();
        assert_eq!(n, 0, "the f32 forward pass ({k:?}) allocated {n} times");
        let (r, n) = watched(|| int8::forward(&qm, &pq, &inputs[1], &mut aq, &mut out, k));
        r.unwrap();
        assert_eq!(n, 0, "the int8 forward pass ({k:?}) allocated {n} times");
    }
    // Loading without allocating: the bundled model and the random one, read in place and
    // planned; the same outputs, bit for bit, as the model loaded by the full reader.
    let bundled =
        std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../models/compact-regression.int8.safetensors")).unwrap();
    for bytes in [&q, &bundled] {
        let full = Int8Model::from_file(&SafeTensors::parse(bytes).unwrap()).unwrap();
        let ((m, plan), n) = watched(|| {
            let m = Int8Model::from_bytes(bytes).unwrap();
            let plan = Plan::new(&m.config, Precision::Int8).unwrap();
            (m, plan)
        });
        assert_eq!(n, 0, "loading and planning without the full reader allocated {n} times");
        assert_eq!(m.config, full.config);
        let x = homnet_train::bench::synthetic_inputs(m.config.input, 1, 9).remove(0);
        let mut arena = vec![0u8; plan.arena_bytes];
        let (mut a, mut b) = (vec![0.0f32; m.config.outputs], vec![0.0f32; m.config.outputs]);
        let (r, n) = watched(|| int8::forward(&m, &plan, &x, &mut arena, &mut a, Kernels::Fast));
        r.unwrap();
        assert_eq!(n, 0);
        int8::forward(&full, &Plan::new(&full.config, Precision::Int8).unwrap(), &x, &mut arena, &mut b, Kernels::Fast)
            .unwrap();
        assert_eq!(
            a.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        // A corrupt copy is refused, also without allocating.
        let mut bad = bytes.clone();
        let at = bad.len() - 3;
        bad[at] ^= 1;
        let (e, n) = watched(|| Int8Model::from_bytes(&bad).err());
        assert_eq!(n, 0);
        assert_eq!(e.unwrap().kind, homnet_core::infer::int8::LoadErrorKind::Checksum);
    }
    // The counter works: a Vec counts.
    let (_, n) = watched(|| vec![1u8; 10]);
    assert_eq!(n, 1);
}
