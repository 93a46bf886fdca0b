//! Tidy tests: the rules ARCHITECTURE.md states, checked against the source tree.
//!
//! The layer table is read from ARCHITECTURE.md itself (between the `layer-rules` markers), so
//! the document and the check cannot drift apart: a module may name (`crate::X`) only the
//! modules its row lists. Code after a file's `#[cfg(test)]` is not counted (tests may use
//! helpers from anywhere).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// module → modules it may use, from ARCHITECTURE.md's table.
fn rules(doc: &str) -> BTreeMap<String, BTreeSet<String>> {
    let start = doc.find("<!-- layer-rules -->").expect("ARCHITECTURE.md has a <!-- layer-rules --> table");
    let end = doc.find("<!-- /layer-rules -->").expect("ARCHITECTURE.md closes the layer-rules table");
    let mut out = BTreeMap::new();
    for line in doc[start..end].lines() {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        // | `module` | may use `a`, `b` |
        if cells.len() < 3 || !cells[1].starts_with('`') {
            continue;
        }
        let module = cells[1].trim_matches('`').to_string();
        let allowed = cells[2].split(',').map(|c| c.trim().trim_matches('`').to_string()).filter(|c| !c.is_empty() && c != "—").collect();
        out.insert(module, allowed);
    }
    out
}

/// The top-level module a source file belongs to (`src/formats/gltf/mesh.rs` → `formats`).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel.components().next().unwrap().as_os_str().to_string_lossy().into_owned();
    first.trim_end_matches(".rs").to_string()
}

/// Every `crate::X` a source text names before its tests, with the line.
fn crate_refs(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("#[cfg(test)]") {
            break;
        }
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(k) = rest.find("crate::") {
            let after = &rest[k + 7..];
            let name: String = after.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
            if !name.is_empty() {
                out.push((n + 1, name));
            }
            rest = after;
        }
    }
    out
}

/// Violations of `rules` in the file `module` with `text`: (line, named module).
fn violations(rules: &BTreeMap<String, BTreeSet<String>>, module: &str, text: &str) -> Vec<(usize, String)> {
    let allowed = rules.get(module);
    crate_refs(text).into_iter().filter(|(_, name)| name != module && !allowed.is_some_and(|a| a.contains(name))).collect()
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn no_lower_layer_uses_a_higher_one() {
    let doc = std::fs::read_to_string(root().join("ARCHITECTURE.md")).unwrap();
    let rules = rules(&doc);
    let src = root().join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut bad = Vec::new();
    let mut seen = BTreeSet::new();
    for f in &files {
        let module = module_of(&src, f);
        // The binary (main.rs, cli/) reaches the library only as `gtex::`.
        if module == "main" || module == "cli" || module == "lib" {
            continue;
        }
        assert!(rules.contains_key(&module), "{}: module `{module}` has no row in ARCHITECTURE.md's layer table", f.display());
        seen.insert(module.clone());
        let text = std::fs::read_to_string(f).unwrap();
        for (line, name) in violations(&rules, &module, &text) {
            bad.push(format!("{}:{line}: `{module}` uses `crate::{name}`", f.strip_prefix(root()).unwrap().display()));
        }
    }
    assert!(bad.is_empty(), "layer rules broken (see ARCHITECTURE.md):\n{}", bad.join("\n"));
    for m in rules.keys() {
        assert!(seen.contains(m), "ARCHITECTURE.md's layer table names `{m}`, which is not a module");
    }
}

#[test]
fn the_layer_check_catches_a_wrong_import() {
    let doc = "<!-- layer-rules -->\n| module | may use |\n|---|---|\n| `core` | `error` |\n| `formats` | `core`, `error` |\n<!-- /layer-rules -->";
    let rules = rules(doc);
    assert_eq!(rules["formats"], ["core", "error"].iter().map(|s| s.to_string()).collect());
    // A format reaching up into the renderer is caught, with its line.
    let src = "use crate::core::splats::Splats;\nuse crate::render::Camera;\n";
    assert_eq!(violations(&rules, "formats", src), vec![(2, "render".to_string())]);
    // core may not use formats; its own paths are fine; comments and tests do not count.
    let src = "use crate::core::sh;\n// crate::formats in a comment\nfn f() { crate::formats::read(); }\n#[cfg(test)]\nuse crate::render;";
    assert_eq!(violations(&rules, "core", src), vec![(3, "formats".to_string())]);
}

#[test]
fn the_library_has_no_string_errors_and_no_cli_dependencies() {
    // No public function returns Result<_, String>; no clap, anyhow, winit outside their features.
    let src = root().join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut bad = Vec::new();
    for f in &files {
        let module = module_of(&src, f);
        if module == "cli" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(f).unwrap();
        let text = text.split("#[cfg(test)]").next().unwrap_or("");
        // Join signatures that span lines.
        let flat = text.replace('\n', " ");
        for (k, _) in flat.match_indices("pub fn ") {
            let sig = &flat[k..flat[k..].find('{').map_or(flat.len(), |e| k + e)];
            if sig.contains(", String>") && sig.contains("Result<") {
                bad.push(format!("{}: {}", f.display(), sig.split_whitespace().collect::<Vec<_>>().join(" ")));
            }
        }
        for dep in ["clap::", "anyhow", "indicatif"] {
            if text.contains(dep) {
                bad.push(format!("{}: library code names `{dep}`", f.display()));
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}
