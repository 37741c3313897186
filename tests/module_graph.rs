//! The module graph of every crate of the workspace, read from the sources,
//! and the check that it has no cycles: no module reaches itself through
//! the modules it uses. `cargo test --test module_graph -- --nocapture`
//! prints the graph (`docs/architecture.md` shows it).
//!
//! An edge `a → b` is a `crate::…` or `super::…` path in a file of module
//! `a` that names module `b` or an item of it (items re-exported at the
//! crate root count for the module that defines them). Edges between a
//! module and its own ancestors or descendants are containment, not use,
//! and are left out: a `mod.rs` re-exporting its children and a child using
//! its parent's types are one unit. Test modules (`#[cfg(test)] mod …`, and
//! files named `tests.rs`) are left out too: a test may use any module as a
//! fixture. Cycles are checked among files and among top-level modules.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A crate's source folder and its root file, relative to the repository.
fn crates() -> Vec<(String, PathBuf, &'static str)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut out = Vec::new();
    for dir in [
        "src",
        "games/src",
        "games/capi/src",
        "trainer/src",
        "eval/src",
        "plot/src",
    ] {
        let d = root.join(dir);
        for file in ["lib.rs", "main.rs"] {
            if d.join(file).is_file() {
                out.push((dir.to_string(), d.clone(), file));
                break;
            }
        }
    }
    out
}

/// Module path of a source file: `a/b.rs` and `a/b/mod.rs` are `a::b`.
fn module_of(rel: &Path, root_file: &str) -> Option<String> {
    let s = rel.to_str()?.strip_suffix(".rs")?;
    if s == root_file.trim_end_matches(".rs") {
        return Some(String::new());
    }
    let s = s.strip_suffix("/mod").unwrap_or(s);
    Some(s.replace('/', "::"))
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            // Binaries are crates of their own.
            if p.file_name().is_some_and(|n| n != "bin") {
                walk(&p, out);
            }
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// The source without comments and string literals, so that prose and
/// messages that mention `crate::` do not count.
fn code_only(src: &str) -> String {
    let b = src.as_bytes();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'/' && b.get(i + 1) == Some(&b'/') {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if b[i] == b'/' && b.get(i + 1) == Some(&b'*') {
            i += 2;
            while i + 1 < b.len() && !(b[i] == b'*' && b[i + 1] == b'/') {
                i += 1;
            }
            i += 2;
        } else if b[i] == b'r' && b.get(i + 1) == Some(&b'#') && b.get(i + 2) == Some(&b'"') {
            i += 3;
            while i + 1 < b.len() && !(b[i] == b'"' && b[i + 1] == b'#') {
                i += 1;
            }
            i += 2;
            out.push_str("\"\"");
        } else if b[i] == b'"' {
            i += 1;
            while i < b.len() && b[i] != b'"' {
                if b[i] == b'\\' {
                    i += 1;
                }
                i += 1;
            }
            i += 1;
            out.push_str("\"\"");
        } else if b[i] == b'\'' && b.get(i + 2) == Some(&b'\'') {
            // A char literal such as '{' (lifetimes have no closing quote).
            i += 3;
        } else if b[i] == b'\'' && b.get(i + 1) == Some(&b'\\') {
            i += 2;
            while i < b.len() && b[i] != b'\'' {
                i += 1;
            }
            i += 1;
        } else {
            out.push(b[i] as char);
            i += 1;
        }
    }
    out
}

/// `code` without the bodies of inline `#[cfg(test)] mod name { … }`.
fn without_test_modules(code: &str) -> String {
    let mut out = String::with_capacity(code.len());
    let mut rest = code;
    while let Some(at) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..at]);
        let after = &rest[at + "#[cfg(test)]".len()..];
        let t = after.trim_start();
        let inline = t.starts_with("mod ")
            && t.find('{')
                .is_some_and(|b| t.find(';').is_none_or(|s| b < s));
        if !inline {
            out.push_str("#[cfg(test)]");
            rest = after;
            continue;
        }
        let open = after.find('{').unwrap();
        let mut depth = 0usize;
        let mut end = after.len();
        for (i, c) in after[open..].char_indices() {
            match c {
                '{' => depth += 1,
                '}' => {
                    depth -= 1;
                    if depth == 0 {
                        end = open + i + 1;
                        break;
                    }
                }
                _ => {}
            }
        }
        rest = &after[end..];
    }
    out.push_str(rest);
    out
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Every path that follows `prefix` (`crate::` or `super::`), with `{…}`
/// groups expanded: `crate::{a::X, b::{Y, Z}}` gives `a::X`, `b::Y`, `b::Z`.
fn paths_after(code: &str, prefix: &str) -> Vec<Vec<String>> {
    let mut out = Vec::new();
    let mut from = 0;
    while let Some(at) = code[from..].find(prefix) {
        let start = from + at;
        from = start + prefix.len();
        if start > 0 && code[..start].chars().next_back().is_some_and(is_ident) {
            continue;
        }
        expand(&code[from..], Vec::new(), &mut out);
    }
    out
}

/// Expands the path at the start of `s` after `head`; returns how much of
/// `s` it used.
fn expand(s: &str, head: Vec<String>, out: &mut Vec<Vec<String>>) -> usize {
    let mut segs = head;
    let mut i = 0;
    let chars: Vec<char> = s.chars().collect();
    loop {
        while i < chars.len() && chars[i].is_whitespace() {
            i += 1;
        }
        if i < chars.len() && chars[i] == '{' {
            i += 1;
            loop {
                while i < chars.len() && (chars[i].is_whitespace() || chars[i] == ',') {
                    i += 1;
                }
                if i >= chars.len() || chars[i] == '}' {
                    i += 1;
                    return i;
                }
                let rest: String = chars[i..].iter().collect();
                let used = expand(&rest, segs.clone(), out);
                i += used.max(1);
            }
        }
        let st = i;
        while i < chars.len() && is_ident(chars[i]) {
            i += 1;
        }
        if i > st {
            segs.push(chars[st..i].iter().collect());
        }
        let rest: String = chars[i..chars.len().min(i + 2)].iter().collect();
        if i > st && rest == "::" {
            i += 2;
            continue;
        }
        // Skip an `as name` rename.
        out.push(segs);
        let mut j = i;
        while j < chars.len() && chars[j].is_whitespace() {
            j += 1;
        }
        if chars[j..].starts_with(&['a', 's', ' ']) {
            j += 3;
            while j < chars.len() && chars[j].is_whitespace() {
                j += 1;
            }
            while j < chars.len() && is_ident(chars[j]) {
                j += 1;
            }
            i = j;
        }
        return i;
    }
}

struct Crate {
    name: String,
    /// Module → the modules it uses.
    edges: BTreeMap<String, BTreeSet<String>>,
}

fn related(a: &str, b: &str) -> bool {
    let within = |inner: &str, outer: &str| {
        outer.is_empty() || inner == outer || inner.starts_with(&format!("{outer}::"))
    };
    within(a, b) || within(b, a)
}

fn read_crate(name: &str, dir: &Path, root_file: &str) -> Crate {
    let mut files = Vec::new();
    walk(dir, &mut files);
    let mut modules: BTreeMap<String, String> = BTreeMap::new();
    for f in &files {
        let rel = f.strip_prefix(dir).unwrap();
        if let Some(m) = module_of(rel, root_file) {
            if m == "tests" || m.ends_with("::tests") {
                continue;
            }
            let code = without_test_modules(&code_only(&std::fs::read_to_string(f).unwrap()));
            modules.insert(m, code);
        }
    }
    // Names the crate root re-exports, and the module each comes from.
    let mut reexports: BTreeMap<String, String> = BTreeMap::new();
    if let Some(root) = modules.get("") {
        for line in root.lines() {
            let Some(rest) = line.trim().strip_prefix("pub use ") else {
                continue;
            };
            let mut found = Vec::new();
            expand(rest, Vec::new(), &mut found);
            for segs in found {
                if let Some((item, m)) = segs.split_last() {
                    reexports.insert(item.clone(), m.join("::"));
                }
            }
        }
    }
    let resolve = |segs: &[String]| -> Option<String> {
        for n in (1..=segs.len()).rev() {
            let m = segs[..n].join("::");
            if modules.contains_key(&m) {
                return Some(m);
            }
        }
        segs.first().and_then(|s| reexports.get(s)).cloned()
    };
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (m, code) in &modules {
        let e = edges.entry(m.clone()).or_default();
        let parent = m
            .rsplit_once("::")
            .map_or(String::new(), |(p, _)| p.to_string());
        let mut targets = Vec::new();
        for segs in paths_after(code, "crate::") {
            targets.extend(resolve(&segs));
        }
        for segs in paths_after(code, "super::") {
            let mut full: Vec<String> = if parent.is_empty() {
                Vec::new()
            } else {
                parent.split("::").map(String::from).collect()
            };
            full.extend(segs);
            targets.extend(resolve(&full));
        }
        for t in targets {
            if !related(m, &t) {
                e.insert(t);
            }
        }
    }
    Crate {
        name: name.to_string(),
        edges,
    }
}

/// The strongly connected components with more than one node (Tarjan).
fn cycles(edges: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    struct S<'a> {
        edges: &'a BTreeMap<String, BTreeSet<String>>,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on: BTreeSet<&'a str>,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(s: &mut S<'a>, v: &'a str) {
        let i = s.index.len();
        s.index.insert(v, i);
        s.low.insert(v, i);
        s.stack.push(v);
        s.on.insert(v);
        if let Some(ws) = s.edges.get(v) {
            for w in ws {
                let w = w.as_str();
                if !s.index.contains_key(w) {
                    visit(s, w);
                    let lw = s.low[w];
                    let lv = s.low.get_mut(v).unwrap();
                    *lv = (*lv).min(lw);
                } else if s.on.contains(w) {
                    let iw = s.index[w];
                    let lv = s.low.get_mut(v).unwrap();
                    *lv = (*lv).min(iw);
                }
            }
        }
        if s.low[v] == s.index[v] {
            let mut comp = Vec::new();
            loop {
                let w = s.stack.pop().unwrap();
                s.on.remove(w);
                comp.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                s.out.push(comp);
            }
        }
    }
    let mut s = S {
        edges,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in edges.keys() {
        if !s.index.contains_key(v.as_str()) {
            visit(&mut s, v);
        }
    }
    s.out
}

fn top_level(edges: &BTreeMap<String, BTreeSet<String>>) -> BTreeMap<String, BTreeSet<String>> {
    let top = |m: &str| m.split("::").next().unwrap_or("").to_string();
    let mut out: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (a, bs) in edges {
        let e = out.entry(top(a)).or_default();
        for b in bs {
            if top(b) != top(a) && !top(b).is_empty() && !top(a).is_empty() {
                e.insert(top(b));
            }
        }
    }
    out
}

fn name(m: &str) -> &str {
    if m.is_empty() { "(root)" } else { m }
}

#[test]
fn no_module_cycles_in_any_crate() {
    let mut problems = Vec::new();
    for (dir, path, root_file) in crates() {
        let c = read_crate(&dir, &path, root_file);
        println!("\n{} ({} modules)", c.name, c.edges.len());
        for (m, uses) in &c.edges {
            let list: Vec<&str> = uses.iter().map(|u| name(u)).collect();
            println!("  {} -> {}", name(m), list.join(", "));
        }
        for (level, graph) in [
            ("file", c.edges.clone()),
            ("top-level", top_level(&c.edges)),
        ] {
            for comp in cycles(&graph) {
                problems.push(format!(
                    "{}: a {level} cycle among {}",
                    c.name,
                    comp.join(", ")
                ));
            }
        }
    }
    assert!(
        problems.is_empty(),
        "module cycles:\n{}",
        problems.join("\n")
    );
}

/// The reader on a hand-made crate: paths in groups, renames, comments and
/// strings ignored, a two-module cycle found and a chain left alone.
#[test]
fn reader_finds_a_cycle_and_ignores_prose() {
    let code = code_only(
        "use crate::{a::X, b::{Y, Z as W}};\n// crate::c::Q in a comment\nlet s = \"crate::d\";\nfn f() { super::e::g(); }\n",
    );
    let mut got = paths_after(&code, "crate::");
    got.extend(paths_after(&code, "super::"));
    let got: Vec<String> = got.iter().map(|s| s.join("::")).collect();
    assert_eq!(got, ["a::X", "b::Y", "b::Z", "e::g"]);

    let graph = |pairs: &[(&str, &str)]| {
        let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for (a, b) in pairs {
            g.entry(a.to_string()).or_default().insert(b.to_string());
            g.entry(b.to_string()).or_default();
        }
        g
    };
    assert_eq!(
        cycles(&graph(&[("a", "b"), ("b", "c"), ("c", "a"), ("c", "d")])),
        vec![vec!["a".to_string(), "b".to_string(), "c".to_string()]]
    );
    assert!(cycles(&graph(&[("a", "b"), ("b", "c"), ("a", "c")])).is_empty());
    assert!(related("exec::plan", "exec") && related("", "x") && !related("exec", "graph"));
    let kept = without_test_modules(
        "use crate::a::X;\n#[cfg(test)]\nmod tests { use crate::b::{Y}; fn f() { {} } }\nuse crate::c::Z;\n#[cfg(test)]\nmod more;\n",
    );
    let got: Vec<String> = paths_after(&kept, "crate::")
        .iter()
        .map(|s| s.join("::"))
        .collect();
    assert_eq!(got, ["a::X", "c::Z"]);
}
