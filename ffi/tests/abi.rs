//! The C ABI from Rust: the bundled int8 models (one network and the three-stage cascade) give
//! the core engine's bits on the firmware's test pairs, the mobile preset's stages the host
//! cascade's; loading and estimating allocate
//! nothing; every bad input is its own status.

use homnet_core::format::safetensors::SafeTensors;
use homnet_core::infer::cascade::{self, Stage, StageNet};
use homnet_core::infer::int8::Int8Model;
use homnet_core::infer::{Kernels, Plan, Precision};
use homnet_core::model::heads::u8_to_unit;
use homnet_ffi::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);
static WATCH: Mutex<()> = Mutex::new(());

thread_local! {
    /// Whether this thread's allocations are counted ([`counted`] sets it around its call).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.try_with(Cell::get).unwrap_or(false) {
            ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        }
        // SAFETY: forwarded unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocations made by `f` on the calling thread, where the C ABI runs (tests that count hold
/// WATCH, so no other test counts meanwhile). Only this thread's: the test harness allocates on
/// its own thread when a test ends, which once showed up here as 5 allocations of a load
/// (tests/tests/infer_no_alloc.rs, a file of one test, watches every thread of the engine).
fn counted<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    COUNTING.with(|c| c.set(true));
    let r = f();
    COUNTING.with(|c| c.set(false));
    (r, ALLOCATIONS.load(Ordering::SeqCst) - before)
}

fn repo(rel: &str) -> Vec<u8> {
    std::fs::read(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)).unwrap()
}

fn stage_files() -> Vec<Vec<u8>> {
    ["", "-stage2", "-stage3"].iter().map(|s| repo(&format!("models/compact-regression{s}.int8.safetensors"))).collect()
}

fn empty_handle() -> Box<homnet_model> {
    Box::new(homnet_model { opaque: [0; HOMNET_MODEL_WORDS] })
}

fn load(bytes: &[u8]) -> (homnet_status, Box<homnet_model>) {
    let mut h = empty_handle();
    // SAFETY: valid buffers; the bytes outlive the handle in every test.
    let s = unsafe { homnet_model_load(bytes.as_ptr(), bytes.len(), &mut *h) };
    (s, h)
}

fn detail(bytes: &[u8]) -> (homnet_status, String) {
    let mut buf = [0 as core::ffi::c_char; 128];
    // SAFETY: valid buffers.
    let s = unsafe { homnet_model_load_detail(bytes.as_ptr(), bytes.len(), buf.as_mut_ptr(), buf.len()) };
    // SAFETY: always NUL-terminated.
    (s, unsafe { core::ffi::CStr::from_ptr(buf.as_ptr()) }.to_string_lossy().into_owned())
}

fn estimate(
    handles: &[&homnet_model],
    a: &[u8],
    b: &[u8],
    stride: usize,
    arena: &mut [u8],
) -> Result<homnet_estimate, homnet_status> {
    estimate_counted(handles, a, b, stride, arena).0
}

/// The estimate and the allocations made inside the C call.
fn estimate_counted(
    handles: &[&homnet_model],
    a: &[u8],
    b: &[u8],
    stride: usize,
    arena: &mut [u8],
) -> (Result<homnet_estimate, homnet_status>, usize) {
    let ptrs: Vec<*const homnet_model> = handles.iter().map(|h| *h as *const homnet_model).collect();
    let mut out = homnet_estimate { offsets: [f32::NAN; 8], a_to_b: [f64::NAN; 9] };
    // SAFETY: valid buffers of the sizes given.
    let (s, n) = counted(|| unsafe {
        homnet_estimate(
            ptrs.as_ptr(),
            ptrs.len(),
            a.as_ptr(),
            b.as_ptr(),
            stride,
            arena.as_mut_ptr(),
            arena.len(),
            &mut out,
        )
    });
    (if s == homnet_status::Ok { Ok(out) } else { Err(s) }, n)
}

/// The firmware's test pairs: (A, B) of 128 x 128 bytes each.
fn pairs() -> Vec<(Vec<u8>, Vec<u8>)> {
    let raw = repo("firmware-sim/assets/pairs.bin");
    let n = u32::from_le_bytes(raw[..4].try_into().unwrap()) as usize;
    let per = 128 * 128;
    (0..n)
        .map(|i| {
            let p = &raw[4 + i * 2 * per..];
            (p[..per].to_vec(), p[per..2 * per].to_vec())
        })
        .collect()
}

/// Each int8 file loaded into its own handle (no allocation), and the arena bytes one estimate
/// with them needs (their input side checked to be 128).
fn load_all(files: &[Vec<u8>]) -> (Vec<Box<homnet_model>>, usize) {
    let mut handles: Vec<Box<homnet_model>> = Vec::new();
    for f in files {
        let mut h = empty_handle();
        // SAFETY: valid buffers; the files outlive the handles.
        let (s, n) = counted(|| unsafe { homnet_model_load(f.as_ptr(), f.len(), &mut *h) });
        assert_eq!((s, n), (homnet_status::Ok, 0), "loading allocated {n} times");
        handles.push(h);
    }
    let (mut side, mut bytes) = (0, 0);
    // SAFETY: valid handles and outputs.
    unsafe {
        assert_eq!(homnet_input_side(&*handles[0], &mut side), homnet_status::Ok);
        assert_eq!(homnet_arena_bytes(&*handles[0], &mut bytes), homnet_status::Ok);
    }
    assert_eq!(side, 128);
    (handles, bytes)
}

/// homnet-core's cascade on one pair of [0, 1] patches: offsets and the A -> B matrix.
fn core_cascade(
    stages: &[Stage],
    plan: &Plan,
    a: &[f32],
    b: &[f32],
    scratch: &mut [f32],
    arena: &mut [u8],
) -> ([f32; 8], [f64; 9]) {
    let (d, h) = cascade::forward(stages, plan, cascade::Pair::Unit { a, b }, scratch, arena, Kernels::Fast).unwrap();
    (d, h.0)
}

/// Every firmware pair through the ABI with the first 1, 2 and 3 of `handles` as the cascade,
/// the arena one byte in on odd pairs (any alignment), checking that no estimate allocates and
/// that each equals `want(pair A, pair B as [0, 1] values, stages)` bit for bit.
fn each_estimate_equals(
    what: &str,
    handles: &[&homnet_model],
    arena: &mut [u8],
    bytes: usize,
    mut want: impl FnMut(&[f32], &[f32], usize) -> ([f32; 8], [f64; 9]),
) {
    for (i, (a, b)) in pairs().iter().enumerate() {
        let ua: Vec<f32> = a.iter().map(|&v| u8_to_unit(v)).collect();
        let ub: Vec<f32> = b.iter().map(|&v| u8_to_unit(v)).collect();
        for n in [1, 2, 3] {
            let off = i % 2;
            let (got, allocs) = estimate_counted(&handles[..n], a, b, 128, &mut arena[off..off + bytes]);
            assert_eq!(allocs, 0, "homnet_estimate allocated {allocs} times");
            let got = got.unwrap();
            let (d, h) = want(&ua, &ub, n);
            assert_eq!(got.offsets.map(f32::to_bits), d.map(f32::to_bits), "pair {i}, {n} {what}: offsets");
            assert_eq!(got.a_to_b.map(f64::to_bits), h.map(f64::to_bits), "pair {i}, {n} {what}: matrix");
        }
    }
}

#[test]
fn bundled_models_give_the_core_engines_bits_and_allocate_nothing() {
    let _one = WATCH.lock().unwrap_or_else(|e| e.into_inner());
    let files = stage_files();
    // The core engine with every kernel it would choose on this CPU (from_file), as the reference.
    let parsed: Vec<SafeTensors> = files.iter().map(|f| SafeTensors::parse(f).unwrap()).collect();
    let models: Vec<Int8Model> = parsed.iter().map(|f| Int8Model::from_file(f).unwrap()).collect();
    let stages: Vec<Stage> = models
        .iter()
        .zip(&parsed)
        .map(|(m, f)| Stage::from_metadata(StageNet::Int8(m), &|k| f.meta(k)).unwrap())
        .collect();
    let plan = Plan::new(&models[0].config, Precision::Int8).unwrap();
    let mut core_arena = vec![0u8; plan.arena_bytes];
    let mut scratch = vec![0.0f32; cascade::scratch_floats(128)];

    let (handles, bytes) = load_all(&files);
    let mut arena = vec![0xA5u8; bytes + 1];
    let refs: Vec<&homnet_model> = handles.iter().map(|h| &**h).collect();
    each_estimate_equals("stages", &refs, &mut arena, bytes, |ua, ub, n| {
        core_cascade(&stages[..n], &plan, ua, ub, &mut scratch, &mut core_arena)
    });
    // A row stride: the same pixels with 7 bytes of padding per row.
    let (a, b) = &pairs()[0];
    let pad = |img: &[u8]| -> Vec<u8> { img.chunks(128).flat_map(|r| r.iter().copied().chain([0xEE; 7])).collect() };
    let refs = [&*handles[0]];
    assert_eq!(
        estimate(&refs, &pad(a), &pad(b), 135, &mut arena[..bytes]).unwrap(),
        estimate(&refs, a, b, 128, &mut arena[..bytes]).unwrap()
    );
}

/// The bundled board cascade's int8 stages (the mobile preset) through the C ABI
/// give homnet-train's host cascade bit for bit (offsets and matrix) on the firmware's pairs;
/// loading and estimating allocate nothing; mobile and compact stages do not mix.
#[test]
fn mobile_int8_stages_give_the_host_cascades_bits_and_allocate_nothing() {
    let _one = WATCH.lock().unwrap_or_else(|e| e.into_inner());
    let rel = ["board-regression", "board-regression-stage2", "board-regression-stage3"]
        .map(|s| format!("models/{s}.int8.safetensors"));
    let files: Vec<Vec<u8>> = rel.iter().map(|r| repo(r)).collect();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let host = homnet_train::predict::cascade::Cascade::load(&rel.map(|r| root.join(r))).unwrap();
    let (handles, bytes) = load_all(&files);
    let mut arena = vec![0x5Au8; bytes + 1];
    let refs: Vec<&homnet_model> = handles.iter().map(|h| &**h).collect();
    each_estimate_equals("mobile stages", &refs, &mut arena, bytes, |ua, ub, n| {
        let passes: Vec<usize> = (0..n).collect();
        let d = host.predict(ua, ub, 1, &passes).unwrap()[0];
        let h = homnet_train::predict::cascade::predict_homographies(&host.stages, ua, ub, 1, &passes).unwrap()[0];
        (d, h.0)
    });
    // A mobile stage after a compact one (or before it) is refused as a cascade of other networks.
    let compact = stage_files();
    let (s, hc) = load(&compact[0]);
    assert_eq!(s, homnet_status::Ok);
    let mut big = vec![0u8; bytes.max(64 << 20)];
    let (a, b) = &pairs()[0];
    assert_eq!(estimate(&[&*hc, &*handles[1]], a, b, 128, &mut big), Err(homnet_status::Stages));
    assert_eq!(estimate(&[&*handles[0], &*hc], a, b, 128, &mut big), Err(homnet_status::Stages));
    // A truncated or corrupted mobile file is refused at load with its own status.
    assert_ne!(load(&files[0][..files[0].len() / 2]).0, homnet_status::Ok);
    let mut bad = files[0].clone();
    let last = bad.len() - 1;
    bad[last] ^= 0x40;
    assert_eq!(load(&bad).0, homnet_status::Checksum);
}

/// Loads an f32 weights file into fresh storage (`off` bytes into it: any alignment).
fn load_f32(bytes: &[u8], off: usize) -> (homnet_status, Box<homnet_model>, Vec<u8>) {
    let mut need = 0;
    // SAFETY: valid buffers.
    assert_eq!(unsafe { homnet_f32_storage_bytes(bytes.as_ptr(), bytes.len(), &mut need) }, homnet_status::Ok);
    let mut storage = vec![0u8; need + off];
    let mut h = empty_handle();
    // SAFETY: valid buffers; the bytes and the storage outlive the handle in every test.
    let s = unsafe { homnet_f32_model_load(bytes.as_ptr(), bytes.len(), storage[off..].as_mut_ptr(), need, &mut *h) };
    (s, h, storage)
}

/// The bundled f32 stages (one network and the cascades) through the C ABI give the f32
/// engine's exact-mode bits (its weights folded at load by F32Model, the reference) on the
/// firmware's pairs, loading into storage of any alignment and estimating allocate nothing, and
/// f32 and int8 stages do not mix.
#[test]
fn bundled_f32_models_give_the_f32_engines_bits_and_allocate_nothing() {
    let _one = WATCH.lock().unwrap_or_else(|e| e.into_inner());
    let files: Vec<Vec<u8>> =
        ["", "-stage2", "-stage3"].iter().map(|s| repo(&format!("models/compact-regression{s}.safetensors"))).collect();
    let parsed: Vec<SafeTensors> = files.iter().map(|f| SafeTensors::parse(f).unwrap()).collect();
    let models: Vec<homnet_core::infer::f32::F32Model> =
        parsed.iter().map(|f| homnet_core::infer::f32::F32Model::from_weights_file(f).unwrap()).collect();
    let stages: Vec<Stage> = models
        .iter()
        .zip(&parsed)
        .map(|(m, f)| Stage::from_metadata(StageNet::F32(m), &|k| f.meta(k)).unwrap())
        .collect();
    let plan = Plan::new(&models[0].config, Precision::F32).unwrap();
    let mut core_arena = vec![0u8; plan.arena_bytes];
    let mut scratch = vec![0.0f32; cascade::scratch_floats(128)];
    let mut loaded = Vec::new();
    for (i, f) in files.iter().enumerate() {
        let ((s, h, storage), n) = counted(|| load_f32(f, i));
        // The only allocations are the test's own (the handle's box and the storage vector).
        assert_eq!((s, n), (homnet_status::Ok, 2), "loading allocated {} times", n.saturating_sub(2));
        loaded.push((h, storage));
    }
    let mut bytes = 0;
    // SAFETY: a valid handle and output.
    assert_eq!(unsafe { homnet_arena_bytes(&*loaded[0].0, &mut bytes) }, homnet_status::Ok);
    let mut arena = vec![0u8; bytes + 1];
    let refs: Vec<&homnet_model> = loaded.iter().map(|(h, _)| &**h).collect();
    each_estimate_equals("f32 stages", &refs, &mut arena, bytes, |ua, ub, n| {
        core_cascade(&stages[..n], &plan, ua, ub, &mut scratch, &mut core_arena)
    });
    // f32 and int8 stages of the same network do not make one cascade.
    let int8 = stage_files();
    let (s, h8) = load(&int8[1]);
    assert_eq!(s, homnet_status::Ok);
    let (a, b) = &pairs()[0];
    assert_eq!(estimate(&[&*loaded[0].0, &*h8], a, b, 128, &mut arena[..bytes]), Err(homnet_status::Stages));
    // Storage one byte short; a corrupt file; an int8 file; a weights file given to the int8 loader.
    let f = &files[0];
    let mut need = 0;
    // SAFETY: valid buffers.
    unsafe { homnet_f32_storage_bytes(f.as_ptr(), f.len(), &mut need) };
    let mut small = vec![0u8; need];
    let mut hs = empty_handle();
    // SAFETY: valid buffers (one byte fewer than asked: aligned storage still misses 1 byte
    // at the worst alignment, so the 4-byte-aligned start of a shorter buffer is short).
    let s = unsafe { homnet_f32_model_load(f.as_ptr(), f.len(), small.as_mut_ptr().add(1), need - 4, &mut *hs) };
    assert_eq!(s, homnet_status::StorageTooSmall);
    let mut corrupt = f.clone();
    let last = corrupt.len() - 1;
    corrupt[last] ^= 1;
    assert_eq!(load_f32_status(&corrupt, need), homnet_status::Checksum);
    assert_eq!(load_f32_status(&int8[0], need), homnet_status::Format);
    let (s, text) = detail(f);
    assert_eq!(s, homnet_status::Format);
    assert!(text.contains("homnet_f32_model_load"), "{text}");
    let mut buf = [0 as core::ffi::c_char; 128];
    let mut storage = vec![0u8; need];
    // SAFETY: valid buffers.
    let s = unsafe {
        homnet_f32_model_load_detail(
            int8[0].as_ptr(),
            int8[0].len(),
            storage.as_mut_ptr(),
            storage.len(),
            buf.as_mut_ptr(),
            buf.len(),
        )
    };
    // SAFETY: always NUL-terminated.
    let text = unsafe { core::ffi::CStr::from_ptr(buf.as_ptr()) }.to_string_lossy().into_owned();
    assert_eq!(s, homnet_status::Format);
    assert!(text.contains("homnet-weights"), "{text}");
}

/// The status of an f32 load into `need` bytes of storage.
fn load_f32_status(bytes: &[u8], need: usize) -> homnet_status {
    let mut storage = vec![0u8; need];
    let mut h = empty_handle();
    // SAFETY: valid buffers.
    unsafe { homnet_f32_model_load(bytes.as_ptr(), bytes.len(), storage.as_mut_ptr(), storage.len(), &mut *h) }
}

#[test]
fn every_bad_input_is_its_own_status() {
    let _one = WATCH.lock().unwrap_or_else(|e| e.into_inner());
    let files = stage_files();
    let (s, good) = load(&files[0]);
    assert_eq!(s, homnet_status::Ok);
    let (a, b) = &pairs()[0];
    let mut bytes = 0;
    unsafe { homnet_arena_bytes(&*good, &mut bytes) };
    let mut arena = vec![0u8; bytes];

    // Files.
    let mut flipped = files[0].clone();
    let at = flipped.len() - 100;
    flipped[at] ^= 4;
    assert_eq!(load(&flipped).0, homnet_status::Checksum);
    assert_eq!(detail(&flipped), (homnet_status::Checksum, "the checksum does not match: the file is corrupt".into()));
    assert_eq!(load(&files[0][..5000]).0, homnet_status::Layout);
    assert_eq!(load(&[]).0, homnet_status::Layout);
    assert_eq!(load(&repo("models/compact-regression.safetensors")).0, homnet_status::Format, "an f32 weights file");
    let (s, text) = detail(&repo("models/compact-classification.int8.safetensors"));
    assert_eq!((s, text.as_str()), (homnet_status::NotRegression, "metadata 'head' is not 'regression'"));
    assert_eq!(detail(&files[0]), (homnet_status::Ok, String::new()));
    // A tensor of the wrong shape, resealed so only that is wrong.
    let hl = u64::from_le_bytes(files[0][..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&files[0][8..8 + hl]).unwrap();
    let key = "\"conv2.bias_q\":{\"dtype\":\"I32\",\"shape\":[32]";
    assert!(header.contains(key), "{}", &header[..300]);
    let mut odd = files[0].clone();
    odd[8..8 + hl]
        .copy_from_slice(header.replacen(key, "\"conv2.bias_q\":{\"dtype\":\"U8\",\"shape\":[128]", 1).as_bytes());
    homnet_core::format::checksum::reseal(&mut odd).unwrap();
    assert_eq!(detail(&odd), (homnet_status::Tensor, "conv2.bias_q: wrong dtype or shape for this network".into()));

    // Handles, pointers, images, arenas, stages.
    let unfilled = empty_handle();
    assert_eq!(estimate(&[&*unfilled], a, b, 128, &mut arena), Err(homnet_status::BadHandle));
    let (_, failed) = load(&flipped);
    assert_eq!(
        estimate(&[&*failed], a, b, 128, &mut arena),
        Err(homnet_status::BadHandle),
        "a failed load leaves no handle"
    );
    let mut side = 0;
    unsafe {
        assert_eq!(homnet_input_side(core::ptr::null(), &mut side), homnet_status::NullPointer);
        assert_eq!(homnet_input_side(&*good, core::ptr::null_mut()), homnet_status::NullPointer);
        assert_eq!(homnet_model_load(core::ptr::null(), 0, &mut *empty_handle()), homnet_status::NullPointer);
        let mut out = homnet_estimate { offsets: [0.0; 8], a_to_b: [0.0; 9] };
        let p: *const homnet_model = &*good;
        assert_eq!(
            homnet_estimate(&p, 1, core::ptr::null(), b.as_ptr(), 128, arena.as_mut_ptr(), arena.len(), &mut out),
            homnet_status::NullPointer
        );
    }
    assert_eq!(estimate(&[&*good], a, b, 127, &mut arena), Err(homnet_status::Image));
    assert_eq!(estimate(&[&*good], a, b, 128, &mut arena[..bytes - 1]), Err(homnet_status::ArenaTooSmall));
    assert_eq!(estimate(&[], a, b, 128, &mut arena), Err(homnet_status::Stages));
    let nine: Vec<&homnet_model> = (0..9).map(|_| &*good).collect();
    assert_eq!(estimate(&nine, a, b, 128, &mut arena), Err(homnet_status::Stages));
    // Another network as stage 2: a random int8 model of a smaller config.
    let cfg = homnet_core::model::NetConfig {
        arch: homnet_core::model::config::Arch::Plain,
        input: 128,
        convs: homnet_core::model::config::Widths::of(&[8, 8]),
        pool_after: homnet_core::model::config::Widths::of(&[1, 2]),
        fc: 16,
        outputs: 8,
        dropout: 0.0,
    };
    let small = small_int8(&cfg);
    let (s, h2) = load(&small);
    assert_eq!(s, homnet_status::Ok);
    assert_eq!(estimate(&[&*good, &*h2], a, b, 128, &mut arena), Err(homnet_status::Stages));

    for v in 0..=13u32 {
        // SAFETY: every value 0..=13 is a status.
        let s: homnet_status = unsafe { core::mem::transmute(v) };
        let name = unsafe { core::ffi::CStr::from_ptr(homnet_status_name(s)) }.to_str().unwrap();
        assert!(name.starts_with("HOMNET_STATUS_"), "{v}: {name}");
    }
}

/// A quantised random model of `cfg` with a regression head's metadata.
fn small_int8(cfg: &homnet_core::model::NetConfig) -> Vec<u8> {
    use homnet_core::infer::f32::F32Model;
    use homnet_core::quant::quantize::{calibrate, quantize};
    let bytes = homnet_train::bench::random_weights(cfg, 3).unwrap();
    let m = F32Model::from_weights_file(&SafeTensors::parse(&bytes).unwrap()).unwrap();
    let inputs = homnet_train::bench::synthetic_inputs(cfg.input, 2, 1);
    let meta = [
        ("head".to_string(), "regression".to_string()),
        ("rho".into(), "32".into()),
        ("target_scale".into(), "1".into()),
    ];
    quantize(&m, &calibrate(&m, &inputs).unwrap(), &meta).unwrap()
}
