//! The committed C header is what cbindgen makes of the current source.

#[test]
fn the_committed_header_is_current() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).unwrap();
    let mut made = Vec::new();
    cbindgen::Builder::new()
        .with_crate(dir)
        .with_config(config)
        .generate()
        .expect("cbindgen reads ffi/src/lib.rs")
        .write(&mut made);
    let committed = std::fs::read(dir.join("include/homnet.h")).unwrap();
    assert!(
        made == committed,
        "ffi/include/homnet.h is stale: regenerate it with\n  cbindgen --config ffi/cbindgen.toml --crate homnet-ffi --output ffi/include/homnet.h ffi"
    );
}
