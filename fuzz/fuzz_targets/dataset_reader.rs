//! The data-set reader on arbitrary bytes: a validated data set or an error, never a panic.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(ds) = homnet_train::data::dataset::parse_dataset(data, std::path::Path::new("fuzz.safetensors")) {
        assert_eq!(ds.patches.len(), ds.pairs * 2 * ds.patch * ds.patch);
        assert_eq!(ds.offsets.len(), ds.pairs * 8);
        let _ = ds.patches_of(ds.pairs - 1);
    }
});
