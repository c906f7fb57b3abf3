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

/// A crate's files by module path (`[]` for lib.rs, `["predict", "model"]` for
/// predict/model.rs or predict/model/mod.rs).
fn module_files(root: &Path) -> BTreeMap<Vec<String>, PathBuf> {
    let mut files = Vec::new();
    rs_files(root, &mut files);
    let mut out = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(root).unwrap();
        let mut parts: Vec<String> = rel.iter().map(|c| c.to_str().unwrap().to_string()).collect();
        let last = parts.pop().unwrap();
        if parts.first().is_some_and(|p| p == "bin") {
            continue; // binaries are crates of their own
        }
        match last.as_str() {
            "lib.rs" | "mod.rs" => {}
            name => parts.push(name.strip_suffix(".rs").unwrap().to_string()),
        }
        out.insert(parts, f);
    }
    out
}

/// Code of a file without comments and without its `#[cfg(test)]` tail (a file's own tests may
/// reach anywhere). Inside an inline `mod x { ... }` block, `super::` names the file's own
/// module, so it is rewritten to `self::` there.
fn code_of(text: &str) -> String {
    let mut code = String::new();
    for line in text.lines() {
        if line.trim_start().starts_with("#[cfg(test)]") {
            break;
        }
        code.push_str(line.split("//").next().unwrap_or(""));
        code.push('\n');
    }
    // Brace depth at which each open inline module started.
    let mut out = String::with_capacity(code.len());
    let (mut depth, mut inline): (usize, Vec<usize>) = (0, Vec::new());
    let mut i = 0;
    while i < code.len() {
        let rest = &code[i..];
        let c = rest.chars().next().unwrap();
        if c == '{' {
            let before = out.trim_end();
            let word_start = before.rfind(|c: char| !(c.is_alphanumeric() || c == '_')).map_or(0, |k| k + 1);
            if before[..word_start].trim_end().ends_with("mod") {
                inline.push(depth);
            }
            depth += 1;
        } else if c == '}' {
            depth = depth.saturating_sub(1);
            if inline.last() == Some(&depth) {
                inline.pop();
            }
        } else if !inline.is_empty() && rest.starts_with("super::") {
            out.push_str("self::");
            i += "super::".len();
            continue;
        }
        out.push(c);
        i += c.len_utf8();
    }
    out
}

/// The paths of a `use` tree: `a::{b, c::{d, e}}` -> a::b, a::c::d, a::c::e.
fn expand_use(tree: &str) -> Vec<Vec<String>> {
    // `x as y` keeps x; then spaces carry nothing.
    let tree: String = tree.replace(" as ", "@").chars().filter(|c| !c.is_whitespace()).collect();
    fn go(t: &str, prefix: &[String], out: &mut Vec<Vec<String>>) {
        if let Some(open) = t.find('{') {
            let head: Vec<String> = t[..open].split("::").filter(|s| !s.is_empty()).map(str::to_string).collect();
            let body = &t[open + 1..t.rfind('}').unwrap_or(t.len())];
            let mut depth = 0;
            let mut start = 0;
            let mut pre = prefix.to_vec();
            pre.extend(head);
            for (i, c) in body.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        go(&body[start..i], &pre, out);
                        start = i + 1;
                    }
                    _ => {}
                }
            }
            go(&body[start..], &pre, out);
        } else {
            let mut p = prefix.to_vec();
            let t = t.split('@').next().unwrap_or(t);
            p.extend(t.split("::").filter(|s| !s.is_empty() && *s != "self").map(str::to_string));
            if !p.is_empty() {
                out.push(p);
            }
        }
    }
    let mut out = Vec::new();
    go(&tree, &[], &mut out);
    out
}

/// Every path a file's code names from inside its crate, as written: `use` trees (whose first
/// segment may be `crate`, `super`, `self` or a child module) and inline `crate::` / `super::`
/// paths. A `pub use` is a re-export, not a use: a module that re-exports its children's items
/// is their facade (`resolve` follows it to the child), so it adds no edge of its own.
fn paths_in(code: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut skip = Vec::new();
    for stmt in code.split(';') {
        let s = stmt.trim_start();
        if let Some(tree) = s.strip_prefix("pub use ") {
            skip.push(tree);
            continue;
        }
        let s = s.strip_prefix("pub(crate) ").unwrap_or(s);
        if let Some(tree) = s.strip_prefix("use ") {
            out.extend(expand_use(tree));
        }
    }
    let mut code = code.to_string();
    for tree in skip {
        code = code.replace(tree, "");
    }
    let code = code.as_str();
    let ident = |c: char| c.is_alphanumeric() || c == '_' || c == ':';
    for key in ["crate::", "super::"] {
        let mut rest = code;
        while let Some(i) = rest.find(key) {
            let before = rest[..i].chars().last();
            let tail = &rest[i..];
            rest = &rest[i + key.len()..];
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let path: String = tail.chars().take_while(|&c| ident(c)).collect();
            out.push(path.split("::").filter(|s| !s.is_empty()).map(str::to_string).collect());
        }
    }
    out
}

/// The file a path written in module `at` reaches: the deepest module it names, following a
/// module's `pub use` re-exports of its children (`predict::Model` is predict/model.rs).
fn resolve(
    at: &[String],
    path: &[String],
    files: &BTreeMap<Vec<String>, PathBuf>,
    reexports: &BTreeMap<Vec<String>, BTreeMap<String, Vec<String>>>,
    depth: usize,
) -> Option<Vec<String>> {
    let (mut module, rest): (Vec<String>, &[String]) = match path.first().map(String::as_str) {
        Some("crate") => (vec![], &path[1..]),
        Some("super") => {
            let mut m = at.to_vec();
            let mut r = path;
            while r.first().is_some_and(|s| s == "super") {
                m.pop();
                r = &r[1..];
            }
            (m, r)
        }
        Some("self") => (at.to_vec(), &path[1..]),
        Some(first) => {
            let mut child = at.to_vec();
            child.push(first.to_string());
            if !files.contains_key(&child) {
                return None; // an outside crate (std, homnet_core, ...)
            }
            (at.to_vec(), path)
        }
        None => return None,
    };
    for (i, seg) in rest.iter().enumerate() {
        let mut next = module.clone();
        next.push(seg.clone());
        if files.contains_key(&next) {
            module = next;
            continue;
        }
        if let Some(target) = reexports.get(&module).and_then(|r| r.get(seg)) {
            if depth < 8 {
                let mut full = target.clone();
                full.extend(rest[i + 1..].iter().cloned());
                return resolve(&module, &full, files, reexports, depth + 1);
            }
        }
        break;
    }
    Some(module)
}

/// File-level import cycles of the crate under `root`, each as its chain of files.
fn import_cycles(root: &Path) -> (usize, Vec<String>) {
    let files = module_files(root);
    let codes: BTreeMap<Vec<String>, String> =
        files.iter().map(|(m, f)| (m.clone(), code_of(&std::fs::read_to_string(f).unwrap()))).collect();
    // Each module's `pub use` re-exports: item name -> the path it comes from.
    let mut reexports: BTreeMap<Vec<String>, BTreeMap<String, Vec<String>>> = BTreeMap::new();
    for (m, code) in &codes {
        for stmt in code.split(';') {
            let s = stmt.trim_start();
            if let Some(tree) = s.strip_prefix("pub use ") {
                for p in expand_use(tree) {
                    let name = p.last().unwrap().clone();
                    reexports.entry(m.clone()).or_default().insert(name, p);
                }
            }
        }
    }
    let mut edges: BTreeMap<Vec<String>, std::collections::BTreeSet<Vec<String>>> = BTreeMap::new();
    let mut count = 0;
    for (m, code) in &codes {
        for p in paths_in(code) {
            if let Some(t) = resolve(m, &p, &files, &reexports, 0) {
                if &t != m {
                    count += 1;
                    edges.entry(m.clone()).or_default().insert(t);
                }
            }
        }
    }
    let name = |m: &Vec<String>| files[m].strip_prefix(root).unwrap().display().to_string();
    // Depth-first search; a back edge closes a cycle.
    let mut state: BTreeMap<Vec<String>, u8> = BTreeMap::new(); // 1 on the stack, 2 done
    let mut cycles = Vec::new();
    fn dfs(
        m: &Vec<String>,
        edges: &BTreeMap<Vec<String>, std::collections::BTreeSet<Vec<String>>>,
        state: &mut BTreeMap<Vec<String>, u8>,
        stack: &mut Vec<Vec<String>>,
        found: &mut Vec<Vec<Vec<String>>>,
    ) {
        state.insert(m.clone(), 1);
        stack.push(m.clone());
        for t in edges.get(m).into_iter().flatten() {
            match state.get(t) {
                Some(1) => {
                    let from = stack.iter().position(|s| s == t).unwrap();
                    let mut c = stack[from..].to_vec();
                    c.push(t.clone());
                    found.push(c);
                }
                Some(_) => {}
                None => dfs(t, edges, state, stack, found),
            }
        }
        stack.pop();
        state.insert(m.clone(), 2);
    }
    let mut found = Vec::new();
    for m in files.keys() {
        if !state.contains_key(m) {
            dfs(m, &edges, &mut state, &mut Vec::new(), &mut found);
        }
    }
    for c in found {
        cycles.push(c.iter().map(name).collect::<Vec<_>>().join(" -> "));
    }
    (count, cycles)
}

#[test]
fn no_file_imports_itself_back_in_either_crate() {
    for krate in ["core", "train"] {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(krate).join("src");
        let (edges, cycles) = import_cycles(&root);
        assert!(edges > 100, "{krate}: only {edges} imports read");
        assert!(cycles.is_empty(), "{krate}/src has import cycles between files:\n{}", cycles.join("\n"));
    }
}

#[test]
fn the_cycle_finder_resolves_paths_and_finds_a_planted_cycle() {
    let dir = tempfile::tempdir().unwrap();
    let w = |p: &str, s: &str| {
        let f = dir.path().join(p);
        std::fs::create_dir_all(f.parent().unwrap()).unwrap();
        std::fs::write(f, s).unwrap();
    };
    w("lib.rs", "pub mod a;\npub mod b;\n");
    w("a/mod.rs", "pub mod x;\npub use x::Thing;\n");
    w("a/x.rs", "use crate::b::helper;\npub struct Thing;\n");
    w("b.rs", "use crate::a::Thing; // through the re-export, to a/x.rs\npub fn helper() {}\n");
    let (_, cycles) = import_cycles(dir.path());
    assert_eq!(cycles.len(), 1, "{cycles:?}");
    assert!(cycles[0].contains("a/x.rs") && cycles[0].contains("b.rs"), "{cycles:?}");
    // The same without the back edge: no cycle.
    w("a/x.rs", "pub struct Thing;\n");
    assert!(import_cycles(dir.path()).1.is_empty());
    assert_eq!(
        expand_use("crate::a::{b, c::{d, e as f}, self}"),
        [vec!["crate", "a", "b"], vec!["crate", "a", "c", "d"], vec!["crate", "a", "c", "e"], vec!["crate", "a"]]
    );
}
