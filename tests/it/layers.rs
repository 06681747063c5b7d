//! The layer order of docs/layers.md, checked on the source: every `crate::…` and `super::…` path of every file
//! under src/ (the CLI excepted) must lead to a module of a lower row, and no two files of one module may use
//! each other in a cycle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// docs/layers.md's table, bottom up: a module may use only modules of rows before its own.
const LAYERS: &[&[&str]] = &[
    &["error"],
    &["calib", "files"],
    &["box_projection", "types"],
    &["gpu", "reference"],
    &["ops"],
    &["box3d", "checks", "model::config"],
    &["frame"],
    &["synth"],
    &["model"],
    &["detections"],
    &["nuscenes"],
    &["eval"],
    &["bev_png"],
    &["camera_png"],
];

/// Macros exported at the crate root, by the module that defines them.
const ROOT_MACROS: &[(&str, &str)] = &[("shader_params", "gpu"), ("matmul_shaders", "ops")];

type ModPath = Vec<String>;

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// Every `.rs` file under `dir` but `src/bin`, with its module path (`src/a/mod.rs` and `src/a.rs` are `a`).
fn files(dir: &Path, out: &mut Vec<(PathBuf, ModPath)>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            if p != src().join("bin") {
                files(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "rs") {
            let rel = p.strip_prefix(src()).unwrap().with_extension("");
            let mut m: ModPath = rel.iter().map(|s| s.to_string_lossy().into_owned()).collect();
            if m.last().is_some_and(|s| s == "mod" || s == "lib") {
                m.pop();
            }
            out.push((p, m));
        }
    }
}

/// The source without comments (string contents are kept: no file puts `crate::` in a string).
fn strip_comments(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let b = s.as_bytes();
    let mut i = 0;
    while i < b.len() {
        if b[i..].starts_with(b"//") {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if b[i..].starts_with(b"/*") {
            let end = s[i + 2..].find("*/").map_or(b.len(), |e| i + 2 + e + 2);
            i = end;
        } else {
            out.push(b[i] as char);
            i += 1;
        }
    }
    out
}

fn is_ident(c: u8) -> bool {
    c.is_ascii_alphanumeric() || c == b'_'
}

fn skip_ws(b: &[u8], mut i: usize) -> usize {
    while i < b.len() && b[i].is_ascii_whitespace() {
        i += 1;
    }
    i
}

/// The paths of the path or use tree at `i` (`a::b::{c, d::e as f, self}` gives `a::b::c`, `a::b::d::e`,
/// `a::b`), and where it ends.
fn parse_tree(b: &[u8], mut i: usize) -> (Vec<ModPath>, usize) {
    let mut segs: ModPath = Vec::new();
    loop {
        i = skip_ws(b, i);
        let start = i;
        while i < b.len() && is_ident(b[i]) {
            i += 1;
        }
        if i == start {
            return (vec![segs], i);
        }
        segs.push(String::from_utf8_lossy(&b[start..i]).into_owned());
        let j = skip_ws(b, i);
        if !b[j..].starts_with(b"::") {
            return (vec![segs], i);
        }
        i = skip_ws(b, j + 2);
        if i < b.len() && b[i] == b'{' {
            let mut all = Vec::new();
            i += 1;
            loop {
                i = skip_ws(b, i);
                if i >= b.len() || b[i] == b'}' {
                    return (all, i + 1);
                }
                let (subs, end) = parse_tree(b, i);
                for sub in subs {
                    let mut p = segs.clone();
                    if sub != ["self"] {
                        p.extend(sub);
                    }
                    all.push(p);
                }
                i = skip_ws(b, end);
                if b[i..].starts_with(b"as") && !is_ident(b[i + 2]) {
                    i = skip_ws(b, i + 2);
                    while i < b.len() && is_ident(b[i]) {
                        i += 1;
                    }
                    i = skip_ws(b, i);
                }
                if i < b.len() && b[i] == b',' {
                    i += 1;
                }
            }
        }
    }
}

/// Every `crate::…` / `super::…` path of `text`, made absolute from the module `at` (and the inline
/// `mod name { … }` blocks around the path).
fn paths(text: &str, at: &ModPath) -> Vec<ModPath> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    let mut depth = 0;
    // Inline modules open here: (name, brace depth outside them).
    let mut inline: Vec<(String, usize)> = Vec::new();
    while i < b.len() {
        let word_start = i == 0 || !is_ident(b[i - 1]);
        match b[i] {
            b'{' => depth += 1,
            b'}' => {
                depth -= 1;
                if inline.last().is_some_and(|&(_, d)| d == depth) {
                    inline.pop();
                }
            }
            _ => {}
        }
        if word_start && b[i..].starts_with(b"mod ") {
            let (name, end) = parse_tree(b, i + 4);
            if name[0].len() == 1 && b.get(skip_ws(b, end)) == Some(&b'{') {
                inline.push((name[0][0].clone(), depth));
            }
        }
        let kw = ["crate", "super"].into_iter().find(|k| b[i..].starts_with(k.as_bytes()));
        let Some(kw) = kw.filter(|k| word_start && b.get(i + k.len()).is_some_and(|&c| !is_ident(c))) else {
            i += 1;
            continue;
        };
        let (trees, end) = parse_tree(b, i);
        for t in trees {
            let here = at.iter().cloned().chain(inline.iter().map(|(n, _)| n.clone()));
            let mut base: ModPath = if kw == "crate" { Vec::new() } else { here.collect() };
            let mut rest = &t[1..];
            if kw == "super" {
                // In a.rs or a/mod.rs, `super` is a's parent either way.
                base.pop();
                while rest.first().is_some_and(|s| s == "super") {
                    base.pop();
                    rest = &rest[1..];
                }
            }
            base.extend(rest.iter().cloned());
            out.push(base);
        }
        i = end.max(i + kw.len());
    }
    out
}

/// The longest known module that `path` starts with (the crate root when none).
fn module_of(path: &ModPath, modules: &BTreeSet<ModPath>) -> ModPath {
    (0..=path.len()).rev().map(|n| path[..n].to_vec()).find(|p| modules.contains(p)).unwrap_or_default()
}

/// The row of docs/layers.md's table that `m` belongs to, with the table's name for it.
fn unit(m: &ModPath) -> Option<(usize, &'static str)> {
    let name = m.join("::");
    let mut best: Option<(usize, &str)> = None;
    for (row, units) in LAYERS.iter().enumerate() {
        for &u in *units {
            let covers = name == u || name.starts_with(&format!("{u}::"));
            if covers && best.is_none_or(|(_, b)| u.len() > b.len()) {
                best = Some((row, u));
            }
        }
    }
    best
}

struct Source {
    files: Vec<(PathBuf, ModPath)>,
    modules: BTreeSet<ModPath>,
    /// Crate-root names (re-exports of lib.rs, exported macros) and the module they come from.
    root_names: BTreeMap<String, ModPath>,
}

impl Source {
    fn read() -> Source {
        let mut files = Vec::new();
        self::files(&src(), &mut files);
        files.sort();
        let modules = files.iter().map(|(_, m)| m.clone()).collect();
        let mut root_names = BTreeMap::new();
        let lib = strip_comments(&std::fs::read_to_string(src().join("lib.rs")).unwrap());
        for line in lib.lines().filter(|l| l.starts_with("pub use ")) {
            let (trees, _) = parse_tree(line.as_bytes(), "pub use ".len());
            for t in trees {
                if let Some(name) = t.last() {
                    root_names.insert(name.clone(), t[..1].to_vec());
                }
            }
        }
        for (name, m) in ROOT_MACROS {
            root_names.insert(name.to_string(), vec![m.to_string()]);
        }
        Source { files, modules, root_names }
    }

    /// The module a path leads to, or why it cannot be resolved.
    fn target(&self, p: &ModPath) -> Result<ModPath, String> {
        let m = module_of(p, &self.modules);
        if !m.is_empty() || p.is_empty() {
            return Ok(m);
        }
        self.root_names.get(&p[0]).cloned().ok_or_else(|| format!("crate::{} is no module or crate-root name", p[0]))
    }

    /// Every `(file, its module, the module a path of it leads to, the path)`.
    fn edges(&self) -> Vec<(PathBuf, ModPath, Result<ModPath, String>, String)> {
        let mut out = Vec::new();
        for (file, m) in &self.files {
            let text = strip_comments(&std::fs::read_to_string(file).unwrap());
            for p in paths(&text, m) {
                out.push((file.clone(), m.clone(), self.target(&p), p.join("::")));
            }
        }
        out
    }
}

#[test]
fn every_module_is_in_the_layer_table() {
    let s = Source::read();
    let missing: Vec<String> =
        s.modules.iter().filter(|m| !m.is_empty() && unit(m).is_none()).map(|m| m.join("::")).collect();
    assert!(missing.is_empty(), "modules not in docs/layers.md (and LAYERS in tests/it/layers.rs): {missing:?}");
}

#[test]
fn every_use_follows_the_layer_order() {
    let s = Source::read();
    let mut bad = BTreeSet::new();
    for (file, from, to, path) in s.edges() {
        let file = file.strip_prefix(src()).unwrap().display().to_string();
        let to = match to {
            Ok(to) => to,
            Err(e) => {
                bad.insert(format!("src/{file}: {e}"));
                continue;
            }
        };
        let (Some((rf, uf)), Some((rt, ut))) = (unit(&from), unit(&to)) else { continue };
        if uf != ut && rt >= rf {
            bad.insert(format!("src/{file}: `{path}` leads from {uf} (row {rf}) to {ut} (row {rt})"));
        }
    }
    assert!(
        bad.is_empty(),
        "{} uses against docs/layers.md:\n{}",
        bad.len(),
        bad.into_iter().collect::<Vec<_>>().join("\n")
    );
}

#[test]
fn no_import_cycle_between_files() {
    // Modules by the file that defines them; a path to a module's root (its mod.rs) counts as a use of it.
    let s = Source::read();
    let mut graph: BTreeMap<ModPath, BTreeSet<ModPath>> = BTreeMap::new();
    for (_, from, to, _) in s.edges() {
        if let Ok(to) = to {
            if to != from && !to.is_empty() && !from.starts_with(&to) {
                graph.entry(from).or_default().insert(to);
            }
        }
    }
    // Depth-first search; a node met again on the current path closes a cycle.
    fn visit(
        n: &ModPath,
        g: &BTreeMap<ModPath, BTreeSet<ModPath>>,
        state: &mut BTreeMap<ModPath, u8>,
        stack: &mut Vec<ModPath>,
    ) -> Option<Vec<ModPath>> {
        match state.get(n) {
            Some(2) => return None,
            Some(1) => {
                let at = stack.iter().position(|m| m == n).unwrap();
                let mut cycle = stack[at..].to_vec();
                cycle.push(n.clone());
                return Some(cycle);
            }
            _ => {}
        }
        state.insert(n.clone(), 1);
        stack.push(n.clone());
        for m in g.get(n).into_iter().flatten() {
            if let Some(c) = visit(m, g, state, stack) {
                return Some(c);
            }
        }
        stack.pop();
        state.insert(n.clone(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for n in graph.keys() {
        if let Some(cycle) = visit(n, &graph, &mut state, &mut Vec::new()) {
            let names: Vec<String> = cycle.iter().map(|m| m.join("::")).collect();
            panic!("import cycle: {}", names.join(" -> "));
        }
    }
}

#[test]
fn the_reader_resolves_use_trees_and_super() {
    // The parser itself, on a use tree with nesting, `self`, renames and `super` from a nested module.
    let text = "use crate::{gpu::{self, Gpu as G}, ops::conv2d::Conv2d};\nuse super::super::types::Rng;\nlet x = crate::error::Error::Invalid;";
    let got: Vec<String> = paths(text, &vec!["model".into(), "camera".into()]).iter().map(|p| p.join("::")).collect();
    assert_eq!(got, ["gpu", "gpu::Gpu", "ops::conv2d::Conv2d", "types::Rng", "error::Error::Invalid"]);
}
