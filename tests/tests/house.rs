//! The house in layers (docs/architecture.md), checked from the code itself:
//!
//! - inside every crate, the files' imports form no circle (a file-level graph: `crate::` and
//!   `super::` paths, `use` of child modules and re-exports followed to the file that defines
//!   the name; test-only code left out);
//! - between crates, no stage crate depends on another, and each crate's dependencies sit on
//!   floors below it;
//! - every dependency a crate declares is used by its code (a `cargo machete`-style check).
use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

mod common;

/// The workspace's crates by folder, bottom floor first; a crate may depend on crates of
/// lower floors only. The stage crates share a floor: none may depend on another.
const FLOORS: &[&[(&str, &str)]] = &[
    &[("schemas", "rhp-schemas")],
    &[("kernels", "rhp-kernels"), ("windows", "rhp-windows")],
    &[("model", "rhp-model")],
    &[
        ("ingest", "rhp-ingest"),
        ("features", "rhp-features"),
        ("cluster", "rhp-cluster"),
        ("train", "rhp-train"),
        ("check", "rhp-check"),
    ],
    &[("fuzz", "rhp-fuzz"), ("tests", "rhp-tests")],
];

/// Dependencies whose use does not show as a path in the code, each with the reason.
const USED_WITHOUT_A_PATH: &[(&str, &str, &str)] = &[
    (
        "rhp-tests",
        "rhp-check",
        "its binary is run by the end-to-end tests",
    ),
    (
        "rhp-tests",
        "rhp-ingest",
        "its binary is run by the end-to-end tests",
    ),
    (
        "rhp-tests",
        "rhp-cluster",
        "its binary is run by the end-to-end tests",
    ),
    (
        "rhp-tests",
        "rhp-features",
        "its binary is run by the end-to-end tests",
    ),
    (
        "rhp-schemas",
        "fastrand",
        "feature unification with the test build (the workspace Cargo.toml says why)",
    ),
    (
        "rhp-schemas",
        "rustix",
        "feature unification with the test build (the workspace Cargo.toml says why)",
    ),
];

/// Removes comments, string literals' contents and test-only items (`#[cfg(test)]` or
/// `#[cfg(all(test, ...))]` before a `mod x;` or a braced item).
fn code_of(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < b.len() {
        if b[i..].starts_with(b"//") {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if b[i..].starts_with(b"/*") {
            i += 2;
            while i + 1 < b.len() && !b[i..].starts_with(b"*/") {
                i += 1;
            }
            i += 2;
        } else if b[i] == b'"' {
            out.push('"');
            i += 1;
            while i < b.len() && b[i] != b'"' {
                if b[i] == b'\\' {
                    i += 1;
                }
                i += 1;
            }
            out.push('"');
            i += 1;
        } else if b[i..].starts_with(b"#[cfg(test)]") || b[i..].starts_with(b"#[cfg(all(test") {
            // Skip the attribute, then the item: to its `;` or its matching `}`.
            while i < b.len() && b[i] != b']' {
                i += 1;
            }
            i += 1;
            while i < b.len() && b[i] != b';' && b[i] != b'{' {
                i += 1;
            }
            if i < b.len() && b[i] == b'{' {
                let mut depth = 0;
                while i < b.len() {
                    match b[i] {
                        b'{' => depth += 1,
                        b'}' => {
                            depth -= 1;
                            if depth == 0 {
                                break;
                            }
                        }
                        _ => {}
                    }
                    i += 1;
                }
            }
            i += 1;
        } else {
            let c = text[i..].chars().next().unwrap_or(' ');
            out.push(c);
            i += c.len_utf8();
        }
    }
    out
}

type ModPath = Vec<String>;

/// The module path of each source file of `src` (binaries and test-only files left out).
fn modules(src: &Path) -> BTreeMap<ModPath, PathBuf> {
    fn walk(dir: &Path, src: &Path, out: &mut BTreeMap<ModPath, PathBuf>) {
        let Ok(entries) = fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                if p.file_name().is_some_and(|n| n != "bin") {
                    walk(&p, src, out);
                }
                continue;
            }
            let Some(stem) = p.file_stem().and_then(|s| s.to_str()) else {
                continue;
            };
            if p.extension().is_none_or(|x| x != "rs") || stem == "main" || stem == "tests" {
                continue;
            }
            let rel = p.strip_prefix(src).expect("under src");
            let mut m: ModPath = rel
                .parent()
                .into_iter()
                .flat_map(|d| d.components())
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if stem != "mod" && stem != "lib" {
                m.push(stem.to_string());
            }
            out.insert(m, p);
        }
    }
    let mut out = BTreeMap::new();
    walk(src, src, &mut out);
    out
}

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// The `::`-separated path starting at byte `at` of `code` (identifiers only; stops at `{`).
fn path_at(code: &str, at: usize) -> (Vec<String>, usize) {
    let mut segs = Vec::new();
    let mut i = at;
    loop {
        let start = i;
        while i < code.len() && code[i..].starts_with(is_ident) {
            i += 1;
        }
        if i == start {
            break;
        }
        segs.push(code[start..i].to_string());
        if code[i..].starts_with("::") {
            i += 2;
        } else {
            break;
        }
    }
    (segs, i)
}

/// The names inside the brace group at byte `at` (`{a, b::c, d::{e}}` -> a, b, d).
fn group_heads(code: &str, at: usize) -> Vec<String> {
    let mut depth = 0;
    let mut heads = Vec::new();
    let mut expect = true;
    let mut i = at;
    while i < code.len() {
        let c = code[i..].chars().next().unwrap_or(' ');
        match c {
            '{' => {
                depth += 1;
                expect = depth == 1;
            }
            '}' => {
                depth -= 1;
                if depth == 0 {
                    break;
                }
            }
            ',' if depth == 1 => expect = true,
            c if expect && depth == 1 && is_ident(c) => {
                let (segs, end) = path_at(code, i);
                heads.extend(segs.into_iter().next());
                expect = false;
                i = end;
                continue;
            }
            _ => {}
        }
        i += c.len_utf8();
    }
    heads
}

/// Every place in `code` where `needle` starts a path (not inside a longer identifier, and not
/// a macro's `$crate::`, which names the crate the macro is expanded in).
fn starts(code: &str, needle: &str) -> Vec<usize> {
    code.match_indices(needle)
        .map(|(i, _)| i)
        .filter(|&i| i == 0 || !code[..i].ends_with(|c: char| is_ident(c) || c == '$'))
        .collect()
}

/// The file-level import graph of the crate at `src`: for each file, the files it uses.
fn import_graph(src: &Path) -> BTreeMap<ModPath, BTreeSet<ModPath>> {
    let mods = modules(src);
    let codes: BTreeMap<&ModPath, String> = mods
        .iter()
        .map(|(m, p)| (m, code_of(&fs::read_to_string(p).unwrap_or_default())))
        .collect();
    let deepest = |parts: &[String]| -> Option<(ModPath, usize)> {
        (0..=parts.len())
            .rev()
            .find(|&k| mods.contains_key(&parts[..k]))
            .map(|k| (parts[..k].to_vec(), k))
    };
    // `pub use child::Name` (or `crate::a::Name`): (module, Name) -> the module it comes from.
    let mut reexports: BTreeMap<(ModPath, String), ModPath> = BTreeMap::new();
    for (m, code) in &codes {
        for at in starts(code, "pub use ") {
            let (segs, end) = path_at(code, at + 8);
            let (base, rest): (ModPath, &[String]) = match segs.first().map(String::as_str) {
                Some("crate") => (vec![], &segs[1..]),
                Some("self") => ((*m).clone(), &segs[1..]),
                Some("super") => (m[..m.len().saturating_sub(1)].to_vec(), &segs[1..]),
                _ => ((*m).clone(), &segs[..]),
            };
            let full: Vec<String> = base.iter().chain(rest).cloned().collect();
            let Some((target, k)) = deepest(&full) else {
                continue;
            };
            if &target == *m {
                continue;
            }
            let mut names: Vec<String> = full[k..].last().cloned().into_iter().collect();
            if code[end..].starts_with('{') {
                names = group_heads(code, end);
            }
            for n in names {
                reexports.insert(((*m).clone(), n), target.clone());
            }
        }
    }
    let mut graph = BTreeMap::new();
    for (m, code) in &codes {
        let mut uses = BTreeSet::new();
        let mut resolve = |parts: Vec<String>| {
            if let Some((mut target, k)) = deepest(&parts) {
                if let Some(n) = parts.get(k)
                    && let Some(t) = reexports.get(&(target.clone(), n.clone()))
                {
                    target = t.clone();
                }
                if &target != *m {
                    uses.insert(target);
                }
            }
        };
        for (needle, base) in [
            ("crate::", vec![]),
            ("super::", m[..m.len().saturating_sub(1)].to_vec()),
        ] {
            for at in starts(code, needle) {
                let (segs, end) = path_at(code, at + needle.len());
                let prefix: Vec<String> = base.iter().chain(&segs).cloned().collect();
                if code[end..].starts_with('{') {
                    for head in group_heads(code, end) {
                        let mut p = prefix.clone();
                        p.push(head);
                        resolve(p);
                    }
                } else {
                    resolve(prefix);
                }
            }
        }
        // `use child::...`, relative to this module.
        for at in starts(code, "use ") {
            let (segs, _) = path_at(code, at + 4);
            if let Some(first) = segs.first() {
                let mut child = (*m).clone();
                child.push(first.clone());
                if mods.contains_key(&child) {
                    uses.insert(child);
                }
            }
        }
        graph.insert((*m).clone(), uses);
    }
    graph
}

/// The strongly connected components of more than one file (Tarjan's algorithm).
fn circles(graph: &BTreeMap<ModPath, BTreeSet<ModPath>>) -> Vec<Vec<ModPath>> {
    struct State<'a> {
        graph: &'a BTreeMap<ModPath, BTreeSet<ModPath>>,
        index: BTreeMap<&'a ModPath, usize>,
        low: BTreeMap<&'a ModPath, usize>,
        stack: Vec<&'a ModPath>,
        on: BTreeSet<&'a ModPath>,
        out: Vec<Vec<ModPath>>,
    }
    fn visit<'a>(s: &mut State<'a>, v: &'a ModPath) {
        let n = s.index.len();
        s.index.insert(v, n);
        s.low.insert(v, n);
        s.stack.push(v);
        s.on.insert(v);
        for w in s.graph.get(v).into_iter().flatten() {
            let Some((w, _)) = s.graph.get_key_value(w) else {
                continue;
            };
            if !s.index.contains_key(w) {
                visit(s, w);
                let lw = s.low[w];
                let lv = s.low.get_mut(v).expect("visited");
                *lv = (*lv).min(lw);
            } else if s.on.contains(w) {
                let iw = s.index[w];
                let lv = s.low.get_mut(v).expect("visited");
                *lv = (*lv).min(iw);
            }
        }
        if s.low[v] == s.index[v] {
            let mut comp = Vec::new();
            while let Some(w) = s.stack.pop() {
                s.on.remove(w);
                comp.push(w.clone());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                s.out.push(comp);
            }
        }
    }
    let mut s = State {
        graph,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in graph.keys() {
        if !s.index.contains_key(v) {
            visit(&mut s, v);
        }
    }
    s.out
}

fn name(m: &ModPath) -> String {
    if m.is_empty() {
        "lib".into()
    } else {
        m.join("/")
    }
}

#[test]
fn the_checker_finds_a_circle_and_follows_re_exports() {
    // A crate of its own: a <-> b through a re-export of the root, c alone.
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path();
    fs::write(
        src.join("lib.rs"),
        "pub mod a; pub mod b; pub mod c;\npub use a::Thing;\n",
    )
    .unwrap();
    fs::write(
        src.join("a.rs"),
        "use crate::b::helper;\npub struct Thing;\n",
    )
    .unwrap();
    fs::write(
        src.join("b.rs"),
        "// crate::c::x in a comment is not an import\npub fn helper() -> crate::Thing { crate::Thing }\n#[cfg(test)]\nmod tests { use crate::c::Other; }\n",
    )
    .unwrap();
    fs::write(src.join("c.rs"), "pub struct Other;\n").unwrap();
    let graph = import_graph(src);
    let found = circles(&graph);
    assert_eq!(found.len(), 1, "{found:?}");
    let mut members: Vec<String> = found[0].iter().map(name).collect();
    members.sort();
    assert_eq!(members, ["a", "b"]);
    // Neither the comment nor the test module make an edge to c.
    assert!(!graph[&vec!["b".to_string()]].contains(&vec!["c".to_string()]));
}

#[test]
fn no_crate_has_a_circle_among_its_files() {
    let root = common::repo_root();
    let mut found = Vec::new();
    for (folder, _) in FLOORS.iter().flat_map(|f| f.iter()) {
        let src = root.join(folder).join("src");
        for comp in circles(&import_graph(&src)) {
            let names: Vec<String> = comp.iter().map(name).collect();
            found.push(format!("{folder}/src: {}", names.join(" <-> ")));
        }
    }
    assert!(found.is_empty(), "circles:\n{}", found.join("\n"));
}

/// The `[dependencies]` (and, with `dev`, `[dev-dependencies]`) names of a Cargo.toml.
fn dependencies(manifest: &Path, dev: bool) -> Vec<String> {
    let text = fs::read_to_string(manifest).unwrap_or_default();
    let value: toml::Table = toml::from_str(&text).expect("a Cargo.toml");
    let mut names = Vec::new();
    for section in ["dependencies", "dev-dependencies", "build-dependencies"] {
        if section == "dev-dependencies" && !dev {
            continue;
        }
        if let Some(t) = value.get(section).and_then(|v| v.as_table()) {
            names.extend(t.keys().cloned());
        }
    }
    names
}

#[test]
fn crates_depend_only_on_lower_floors_and_no_stage_on_another() {
    let root = common::repo_root();
    let floor_of: BTreeMap<&str, usize> = FLOORS
        .iter()
        .enumerate()
        .flat_map(|(i, f)| f.iter().map(move |(_, krate)| (*krate, i)))
        .collect();
    let mut wrong = Vec::new();
    for (i, floor) in FLOORS.iter().enumerate() {
        for (folder, krate) in *floor {
            for dep in dependencies(&root.join(folder).join("Cargo.toml"), false) {
                if let Some(&j) = floor_of.get(dep.as_str())
                    && j >= i
                {
                    wrong.push(format!("{krate} (floor {i}) depends on {dep} (floor {j})"));
                }
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    // Every workspace member is on a floor.
    let ws: toml::Table =
        toml::from_str(&fs::read_to_string(root.join("Cargo.toml")).unwrap()).unwrap();
    let members = ws["workspace"]["members"].as_array().expect("members");
    for m in members {
        let m = m.as_str().expect("a folder");
        assert!(
            FLOORS
                .iter()
                .flat_map(|f| f.iter())
                .any(|(folder, _)| *folder == m),
            "workspace member {m} is on no floor of this test"
        );
    }
}

/// Every `.rs` file's code under the crate folder (src, tests, examples, benches, build.rs).
fn crate_code(dir: &Path) -> String {
    fn walk(dir: &Path, out: &mut String) {
        let Ok(entries) = fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push_str(&fs::read_to_string(&p).unwrap_or_default());
                out.push('\n');
            }
        }
    }
    let mut out = String::new();
    for sub in ["src", "tests", "examples", "benches", "build.rs", "lib.rs"] {
        let p = dir.join(sub);
        if p.is_file() {
            out.push_str(&fs::read_to_string(&p).unwrap_or_default());
        } else {
            walk(&p, &mut out);
        }
    }
    out
}

#[test]
fn every_declared_dependency_is_used() {
    let root = common::repo_root();
    let mut unused = Vec::new();
    for (folder, krate) in FLOORS.iter().flat_map(|f| f.iter()) {
        let dir = root.join(folder);
        let code = crate_code(&dir);
        for dep in dependencies(&dir.join("Cargo.toml"), true) {
            let ident = dep.replace('-', "_");
            let used = starts(&code, &format!("{ident}::")).len()
                + starts(&code, &format!("use {ident}")).len()
                + starts(&code, &format!("extern crate {ident}")).len()
                + starts(&code, &format!("{ident}!")).len();
            let excused = USED_WITHOUT_A_PATH
                .iter()
                .any(|(k, d, _)| k == krate && *d == dep);
            if used == 0 && !excused {
                unused.push(format!("{krate}: {dep}"));
            }
        }
    }
    assert!(
        unused.is_empty(),
        "declared but never used:\n{}",
        unused.join("\n")
    );
}
