//! The data-set reader on arbitrary bytes (as given, and resealed with a matching checksum): a
//! validated data set or an error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fn check(data: &[u8]) {
    if let Ok(ds) = homnet_train::data::dataset::parse_dataset(data, std::path::Path::new("fuzz.safetensors")) {
        assert_eq!(ds.patches.len(), ds.pairs * 2 * ds.patch * ds.patch);
        assert_eq!(ds.offsets.len(), ds.pairs * 8);
        let _ = ds.patches_of(ds.pairs - 1);
    }
}

fuzz_target!(|data: &[u8]| {
    check(data);
    // Mutated files almost never keep a matching checksum; resealed, the parser behind the
    // check sees them too.
    let mut sealed = data.to_vec();
    if homnet_core::format::checksum::reseal(&mut sealed).is_ok() {
        check(&sealed);
    }
});
