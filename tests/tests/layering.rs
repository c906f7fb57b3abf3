//! homnet-core's layers point one way (the rule in `core/src/lib.rs`): a module names only
//! modules of lower layers, never one beside or above it. Read from the source, so a new
//! `use crate::...` that climbs back up fails here, naming the file and line.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The layer of each top-level module of homnet-core, lowest first; keep in step with the table
/// in `core/src/lib.rs`.
const LAYERS: &[(&str, usize)] = &[
    ("error", 0),
    ("rng", 0),
    ("buffers", 0),
    ("list", 0),
    ("kernels", 1),
    ("tensor", 1),
    ("format", 1),
    ("geometry", 1),
    ("ops", 2),
    ("autodiff", 3),
    ("nn", 4),
    ("model", 5),
    ("infer", 6),
    ("quant", 7),
];

/// The crate root's re-exports (`pub use` in lib.rs), by the module they come from.
const ROOT_ITEMS: &[(&str, &str)] = &[("Error", "error"), ("Result", "error"), ("Rng", "rng"), ("Tensor", "tensor")];

fn rs_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rs_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// Every `crate::<module>` a line of code names (comments and doc text excluded).
fn named_modules(line: &str) -> Vec<&str> {
    let code = line.split("//").next().unwrap_or("");
    let mut found = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let before = &rest[..i];
        rest = &rest[i + "crate::".len()..];
        // `homnet_core::` or `my_crate::` are other paths; only a bare `crate::` counts.
        if before.ends_with(|c: char| c.is_alphanumeric() || c == '_') {
            continue;
        }
        let name: &str = rest.split(|c: char| !(c.is_alphanumeric() || c == '_')).next().unwrap_or("");
        if name == "{" || name.is_empty() {
            // `use crate::{a, b}`: every name in the braces.
            if let Some(body) = rest.strip_prefix('{') {
                let body = body.split('}').next().unwrap_or("");
                found.extend(body.split(',').map(|s| s.trim().split("::").next().unwrap_or("").trim()));
            }
        } else {
            found.push(name);
        }
    }
    found.retain(|n| !n.is_empty());
    found
}

#[test]
fn core_modules_only_name_lower_layers() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../core/src");
    let layer: BTreeMap<&str, usize> = LAYERS.iter().copied().collect();
    let mut files = Vec::new();
    rs_files(&root, &mut files);
    files.sort();
    let mut violations = Vec::new();
    let mut checked = 0;
    for f in &files {
        let rel = f.strip_prefix(&root).unwrap();
        let first = rel.components().next().unwrap().as_os_str().to_str().unwrap();
        let module = first.strip_suffix(".rs").unwrap_or(first);
        if module == "lib" {
            continue;
        }
        let own = *layer.get(module).unwrap_or_else(|| {
            panic!("core/src/{}: module '{module}' has no layer in LAYERS (add it, and to lib.rs)", rel.display())
        });
        let text = std::fs::read_to_string(f).unwrap();
        for (n, line) in text.lines().enumerate() {
            for named in named_modules(line) {
                let named = ROOT_ITEMS.iter().find(|(item, _)| *item == named).map_or(named, |(_, m)| *m);
                if named == module || named == "std" || named == "alloc" || named == "core" {
                    continue;
                }
                checked += 1;
                match layer.get(named) {
                    Some(&l) if l < own => {}
                    Some(&l) => violations.push(format!(
                        "core/src/{}:{}: {module} (layer {own}) names crate::{named} (layer {l})",
                        rel.display(),
                        n + 1
                    )),
                    None => violations.push(format!(
                        "core/src/{}:{}: crate::{named} is not a module in LAYERS",
                        rel.display(),
                        n + 1
                    )),
                }
            }
        }
    }
    assert!(files.len() > 50 && checked > 50, "only {} files and {checked} references read", files.len());
    assert!(violations.is_empty(), "imports that climb:\n{}", violations.join("\n"));
}

#[test]
fn the_scanner_sees_every_form_of_path() {
    assert_eq!(named_modules("use crate::kernels::nhwc::padded;"), ["kernels"]);
    assert_eq!(named_modules("use crate::{error::Error, tensor::Tensor};"), ["error", "tensor"]);
    assert_eq!(named_modules("    let x = crate::infer::f32::forward(a); // crate::quant"), ["infer"]);
    assert!(named_modules("/// see [`crate::quant`]").is_empty());
    assert!(named_modules("use homnet_core::kernels;").is_empty());
}
