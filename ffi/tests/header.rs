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
    let path = dir.join("include/homnet.h");
    if std::env::var_os("HOMNET_WRITE_HEADER").is_some() {
        std::fs::write(&path, &made).unwrap();
    }
    let committed = std::fs::read(&path).unwrap();
    assert!(
        made == committed,
        "ffi/include/homnet.h is stale: regenerate it with\n  HOMNET_WRITE_HEADER=1 cargo test -p homnet-ffi --test header\n(or cbindgen --config ffi/cbindgen.toml --crate homnet-ffi --output ffi/include/homnet.h ffi)"
    );
}
