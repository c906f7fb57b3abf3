//! Where the files that ship with homnet are found at run time: the bundled CC0 photographs
//! (`data/cc0`) and the bundled models (`models/`). Never a path baked in at build time (a
//! `cargo install`ed binary must not point into the build tree): `HOMNET_HOME` if set, else the
//! current directory or the nearest of its parents that holds them. When neither does, the
//! error names what is missing and how to point homnet at it.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// The bundled photographs, relative to the root.
pub const IMAGES: &str = "data/cc0";
/// The bundled regression model, relative to the root.
pub const MODEL: &str = "models/compact-regression.safetensors";
/// The bundled cascade's second stage (after [`MODEL`]), relative to the root.
pub const STAGE2: &str = "models/compact-regression-stage2.safetensors";
/// The bundled cascade's third stage (after [`STAGE2`]), relative to the root.
pub const STAGE3: &str = "models/compact-regression-stage3.safetensors";

/// The bundled board cascade's int8 stages (the mobile preset; what the Cortex-M7 profile
/// runs), relative to the root, stage 1 first.
pub const BOARD: [&str; 3] = [
    "models/board-regression.int8.safetensors",
    "models/board-regression-stage2.int8.safetensors",
    "models/board-regression-stage3.int8.safetensors",
];

/// The bundled board cascade's stage files, if all are found.
pub fn board_stages() -> Option<Vec<PathBuf>> {
    BOARD.iter().map(|rel| find(rel).ok()).collect()
}

/// The bundled cascade's later stages, in order, as far as they are found (stage 3 only with
/// stage 2).
pub fn later_stages() -> Vec<PathBuf> {
    let mut out = Vec::new();
    for rel in [STAGE2, STAGE3] {
        match find(rel) {
            Ok(p) => out.push(p),
            Err(_) => break,
        }
    }
    out
}

/// The directory holding `rel` (a path relative to a homnet checkout).
pub fn find(rel: &str) -> Result<PathBuf> {
    find_from(rel, std::env::var_os("HOMNET_HOME").map(PathBuf::from), &std::env::current_dir().unwrap_or_default())
}

/// [`find`] with its inputs given: `home` (HOMNET_HOME) wins when set; else `cwd` and its parents.
pub fn find_from(rel: &str, home: Option<PathBuf>, cwd: &Path) -> Result<PathBuf> {
    if let Some(home) = home {
        let p = home.join(rel);
        return if p.exists() {
            Ok(p)
        } else {
            Err(Error::Config(format!(
                "HOMNET_HOME is {} but {} is not there (set HOMNET_HOME to a homnet checkout, or give the file with a flag)",
                home.display(),
                rel
            )))
        };
    }
    for dir in cwd.ancestors() {
        let p = dir.join(rel);
        if p.exists() {
            return Ok(p);
        }
    }
    Err(Error::Config(format!(
        "the bundled {rel} was not found in {} or any parent directory: run homnet from a homnet checkout, set HOMNET_HOME to one, or give the file with a flag",
        cwd.display()
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn found_from_a_subdirectory_or_home_and_a_clear_error_otherwise() {
        let root = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(root.path().join("data/cc0")).unwrap();
        std::fs::create_dir_all(root.path().join("a/b")).unwrap();
        assert_eq!(find_from(IMAGES, None, &root.path().join("a/b")).unwrap(), root.path().join("data/cc0"));
        assert_eq!(find_from(IMAGES, Some(root.path().into()), Path::new("/")).unwrap(), root.path().join("data/cc0"));
        let e = find_from(MODEL, None, &root.path().join("a")).unwrap_err().to_string();
        assert!(e.contains(MODEL) && e.contains("HOMNET_HOME"), "{e}");
        let e = find_from(MODEL, Some(root.path().into()), Path::new("/")).unwrap_err().to_string();
        assert!(e.contains("HOMNET_HOME is") && e.contains(MODEL), "{e}");
    }
}
