//! The board's cascade runner (`homnet_firmware_sim::run_cascade`, no_std, in place, no
//! allocation) gives the host's cascade (`homnet_train::predict::cascade::Cascade`) bit for bit
//! on the same int8 stage files and pairs: the compact cascade, and a two-stage mobile one.

use homnet_core::model::heads::u8_to_unit;
use homnet_train::predict::cascade::Cascade;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The offsets `run_cascade` prints for each pair, as f32 bit patterns.
fn board_offsets(models: &[PathBuf], pairs: &[u8]) -> Vec<[u32; 8]> {
    let bytes: Vec<Vec<u8>> = models.iter().map(|p| std::fs::read(p).unwrap()).collect();
    let refs: Vec<&[u8]> = bytes.iter().map(Vec::as_slice).collect();
    let mut arena = vec![0u8; homnet_firmware_sim::cascade_arena_bytes(&refs).unwrap()];
    let (mut a, mut input) = (vec![0.0f32; 128 * 128], vec![0.0f32; 2 * 128 * 128]);
    let mut lines = Vec::new();
    homnet_firmware_sim::run_cascade(
        &refs,
        pairs,
        &mut arena,
        &mut a,
        &mut input,
        &mut |l| lines.push(l.to_string()),
        None,
    )
    .unwrap();
    lines
        .iter()
        .filter(|l| l.starts_with("pair "))
        .map(|l| {
            let hex: Vec<u32> = l.split(' ').skip(2).take(8).map(|h| u32::from_str_radix(h, 16).unwrap()).collect();
            hex.try_into().unwrap()
        })
        .collect()
}

/// The host's cascade on the same pairs.
fn host_offsets(models: &[PathBuf], pairs: &[u8]) -> Vec<[u32; 8]> {
    let c = Cascade::load(models).unwrap();
    let side = c.input();
    let pp = side * side;
    let n = u32::from_le_bytes(pairs[..4].try_into().unwrap()) as usize;
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for i in 0..n {
        let p = &pairs[4 + i * 2 * pp..4 + (i + 1) * 2 * pp];
        a.extend(p[..pp].iter().map(|&v| u8_to_unit(v)));
        b.extend(p[pp..].iter().map(|&v| u8_to_unit(v)));
    }
    let passes: Vec<usize> = (0..models.len()).collect();
    c.predict(&a, &b, n, &passes).unwrap().iter().map(|o| o.map(f32::to_bits)).collect()
}

fn pairs() -> Vec<u8> {
    std::fs::read(root().join("firmware-sim/assets/pairs.bin")).unwrap()
}

/// A bundled three-stage int8 cascade (`stem`, `stem-stage2`, `stem-stage3`): the board runner
/// gives the host's offsets bit for bit with 1, 2 and 3 of its stages.
fn every_prefix_equals_the_hosts(stem: &str) {
    let m = root().join("models");
    let stages: Vec<PathBuf> =
        ["", "-stage2", "-stage3"].iter().map(|s| m.join(format!("{stem}{s}.int8.safetensors"))).collect();
    let p = pairs();
    for k in 1..=3 {
        let (board, host) = (board_offsets(&stages[..k], &p), host_offsets(&stages[..k], &p));
        assert_eq!(board.len(), 3);
        assert_eq!(board, host, "{stem}: {k} stages");
    }
}

#[test]
fn the_compact_cascade_on_the_board_runner_equals_the_hosts() {
    every_prefix_equals_the_hosts("compact-regression");
}

#[test]
fn the_bundled_board_cascade_on_the_board_runner_equals_the_hosts() {
    every_prefix_equals_the_hosts("board-regression");
}

#[test]
fn a_cascade_the_board_cannot_run_is_refused_naming_why() {
    let m = root().join("models");
    let read = |n: &str| std::fs::read(m.join(n)).unwrap();
    let (s1, cls) = (read("compact-regression.int8.safetensors"), read("compact-classification.int8.safetensors"));
    let mut arena = vec![0u8; 1 << 20];
    let (mut a, mut input) = (vec![0.0f32; 128 * 128], vec![0.0f32; 2 * 128 * 128]);
    let mut run = |models: &[&[u8]], arena: &mut [u8]| {
        homnet_firmware_sim::run_cascade(models, &pairs(), arena, &mut a, &mut input, &mut |_| {}, None).unwrap_err()
    };
    assert!(run(&[&s1, &cls], &mut arena).contains("stage 2"));
    assert!(run(&[], &mut arena).contains("0 stages"));
    assert!(run(&[&s1, &s1, &s1, &s1, &s1], &mut arena).contains("5 stages"));
    assert!(run(&[&s1, &s1], &mut arena[..1000]).contains("arena"));
    assert!(run(&[&s1, &s1[..s1.len() / 2]], &mut arena).contains("stage 2"));
}
