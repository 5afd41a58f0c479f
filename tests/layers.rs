//! The structure the docs promise, checked: each crate depends only on the layers below it,
//! no crate's top-level modules import each other in a cycle, every crate root only declares
//! and re-exports, and `ARCHITECTURE.md`'s module table lists every module there is.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use mrdome_tests::repo_root;

/// The workspace's crates, bottom layer first: (directory, package name, mrdome crates and
/// external crates it must not depend on).
const CRATES: &[(&str, &str, &[&str])] = &[
    (
        "client-protocol",
        "mrdome-protocol",
        &[
            "wgpu",
            "axum",
            "mrdome-model",
            "mrdome-render",
            "mrdome-server",
            "mrdome",
        ],
    ),
    (
        "shaders",
        "mrdome-shaders",
        &["wgpu", "tokio", "axum", "mrdome-protocol"],
    ),
    (
        "model",
        "mrdome-model",
        &[
            "wgpu",
            "tokio",
            "axum",
            "mrdome-render",
            "mrdome-server",
            "mrdome",
            "mrdome-shaders",
        ],
    ),
    (
        "render",
        "mrdome-render",
        &["tokio", "axum", "mrdome-server", "mrdome"],
    ),
    ("server", "mrdome-server", &["mrdome", "clap"]),
    ("tools", "mrdome", &[]),
    (
        "fuzz",
        "mrdome-fuzz",
        &[
            "wgpu",
            "tokio",
            "axum",
            "mrdome-render",
            "mrdome-server",
            "mrdome",
        ],
    ),
    (
        "fuzz/libfuzzer",
        "mrdome-fuzz-libfuzzer",
        &[
            "wgpu",
            "tokio",
            "axum",
            "mrdome-protocol",
            "mrdome-shaders",
            "mrdome-model",
            "mrdome-render",
            "mrdome-server",
            "mrdome",
        ],
    ),
];

/// The crates whose structure is Rust modules (the shaders crate's is its WGSL files, listed
/// and validated by its own tests; the libFuzzer crate's is one binary per fuzz target, each
/// checked against the targets by `mrdome-fuzz`'s tests).
fn module_crates()
-> impl Iterator<Item = &'static (&'static str, &'static str, &'static [&'static str])> {
    CRATES
        .iter()
        .filter(|(dir, _, _)| !matches!(*dir, "shaders" | "fuzz/libfuzzer"))
}

/// The `[dependencies]` (not dev-dependencies) of the crate in `dir`.
fn dependencies(dir: &str) -> BTreeSet<String> {
    let path = repo_root().join(dir).join("Cargo.toml");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|err| panic!("reading {}: {err}", path.display()));
    let manifest: toml::Table = text
        .parse()
        .unwrap_or_else(|err| panic!("{}: {err}", path.display()));
    manifest
        .get("dependencies")
        .and_then(toml::Value::as_table)
        .map(|deps| deps.keys().cloned().collect())
        .unwrap_or_default()
}

#[test]
fn each_crate_depends_only_on_the_layers_below_it() {
    let mut below: BTreeSet<&str> = BTreeSet::new();
    for (dir, package, banned) in CRATES {
        let deps = dependencies(dir);
        for ban in *banned {
            assert!(
                !deps.contains(*ban),
                "{package} ({dir}/) must not depend on {ban}"
            );
        }
        for dep in deps.iter().filter(|d| d.starts_with("mrdome")) {
            assert!(
                below.contains(dep.as_str()),
                "{package} depends on {dep}, which is not a layer below it"
            );
        }
        below.insert(package);
    }
}

/// Every `.rs` file under `dir`, recursively, sorted.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries =
            std::fs::read_dir(&d).unwrap_or_else(|err| panic!("reading {}: {err}", d.display()));
        for entry in entries.filter_map(Result::ok) {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }
    out.sort();
    out
}

/// The module path of a source file: `lib.rs` is the root, `a.rs` and `a/mod.rs` are `a`,
/// `a/b.rs` is `a::b`. `None` for a binary's `main.rs`.
fn module_path(src: &Path, file: &Path) -> Option<Vec<String>> {
    let rel = file.strip_prefix(src).ok()?;
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_owned())
        .collect();
    match parts.last().map(String::as_str) {
        Some("main") if parts.len() == 1 => return None,
        Some("lib") if parts.len() == 1 => return Some(Vec::new()),
        Some("mod") => {
            parts.pop();
        }
        _ => {}
    }
    Some(parts)
}

/// The code of a file without its `//` comments (doc comments name modules freely).
fn code_of(text: &str) -> String {
    text.lines()
        .map(|line| line.find("//").map_or(line, |at| &line[..at]))
        .collect::<Vec<_>>()
        .join("\n")
}

fn ident_at(s: &str) -> &str {
    let end = s
        .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .unwrap_or(s.len());
    &s[..end]
}

/// The first path segment of every item a file names through `crate::` or through enough
/// `super::`s to reach the crate root, `use crate::{a, b::c}` groups included.
fn root_references(code: &str, depth: usize) -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    let mut prefixes = vec!["crate::".to_owned()];
    if depth > 0 {
        prefixes.push("super::".repeat(depth));
    }
    for prefix in &prefixes {
        let mut rest = code;
        while let Some(at) = rest.find(prefix.as_str()) {
            let before = rest[..at].chars().last();
            rest = &rest[at + prefix.len()..];
            if prefix.starts_with("super") && before == Some(':') {
                continue; // part of a longer super:: chain, counted at its own depth
            }
            if rest.starts_with("super::") {
                continue;
            }
            if let Some(group) = rest.strip_prefix('{') {
                let mut level = 0;
                let mut item = String::new();
                for c in group.chars() {
                    match c {
                        '{' => level += 1,
                        '}' if level == 0 => break,
                        '}' => level -= 1,
                        ',' if level == 0 => {
                            found.insert(ident_at(item.trim()).to_owned());
                            item.clear();
                            continue;
                        }
                        _ => {}
                    }
                    if level == 0 {
                        item.push(c);
                    }
                }
                found.insert(ident_at(item.trim()).to_owned());
            } else {
                found.insert(ident_at(rest).to_owned());
            }
        }
    }
    found.remove("");
    found.remove("self");
    found
}

/// One crate's top-level modules and which of them each one uses (edges to itself left out).
struct ModuleGraph {
    modules: BTreeSet<String>,
    edges: BTreeMap<String, BTreeSet<String>>,
}

fn module_graph(dir: &str) -> ModuleGraph {
    let src = repo_root().join(dir).join("src");
    let root = std::fs::read_to_string(src.join("lib.rs"))
        .unwrap_or_else(|err| panic!("reading {dir}/src/lib.rs: {err}"));
    let root = code_of(&root);
    let mut modules = BTreeSet::new();
    // `pub use m::{A, B}`, `use m::A`: the module a name the root re-exports or imports comes from.
    let mut reexports: BTreeMap<String, String> = BTreeMap::new();
    for line in root.lines().map(str::trim) {
        let line = line
            .trim_start_matches("pub ")
            .trim_start_matches("pub(crate) ");
        if let Some(name) = line.strip_prefix("mod ") {
            modules.insert(ident_at(name).to_owned());
        }
    }
    for statement in root.split(';') {
        let statement = statement.trim();
        let Some(used) = statement
            .strip_prefix("pub use ")
            .or_else(|| statement.strip_prefix("use "))
        else {
            continue;
        };
        let module = ident_at(used).to_owned();
        if !modules.contains(&module) {
            continue;
        }
        let names = used.rsplit_once("::").map_or(used, |(_, n)| n);
        for name in names.trim_matches(|c| c == '{' || c == '}').split(',') {
            let name = name.trim();
            let name = name.rsplit_once(" as ").map_or(name, |(_, alias)| alias);
            reexports.insert(ident_at(name.trim()).to_owned(), module.clone());
        }
    }
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for file in rust_files(&src) {
        let Some(path) = module_path(&src, &file) else {
            continue;
        };
        let Some(top) = path.first() else {
            continue;
        };
        let text = std::fs::read_to_string(&file).expect("source");
        for name in root_references(&code_of(&text), path.len()) {
            let target = if modules.contains(&name) {
                Some(name)
            } else {
                reexports.get(&name).cloned()
            };
            if let Some(target) = target.filter(|t| t != top) {
                edges.entry(top.clone()).or_default().insert(target);
            }
        }
    }
    ModuleGraph { modules, edges }
}

/// A cycle through the graph's edges, if there is one.
fn find_cycle(graph: &ModuleGraph) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        graph: &ModuleGraph,
        done: &mut BTreeSet<String>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = path.iter().position(|p| p == node) {
            let mut cycle = path[at..].to_vec();
            cycle.push(node.to_owned());
            return Some(cycle);
        }
        if done.contains(node) {
            return None;
        }
        path.push(node.to_owned());
        for next in graph.edges.get(node).into_iter().flatten() {
            if let Some(cycle) = visit(next, graph, done, path) {
                return Some(cycle);
            }
        }
        path.pop();
        done.insert(node.to_owned());
        None
    }
    let mut done = BTreeSet::new();
    graph
        .modules
        .iter()
        .find_map(|m| visit(m, graph, &mut done, &mut Vec::new()))
}

#[test]
fn no_crate_has_an_import_cycle_between_its_modules() {
    for (dir, package, _) in module_crates() {
        let graph = module_graph(dir);
        assert!(
            !graph.modules.is_empty(),
            "{dir}/src/lib.rs declares no module"
        );
        if let Some(cycle) = find_cycle(&graph) {
            panic!(
                "{package}'s modules import each other in a cycle: {}",
                cycle.join(" -> ")
            );
        }
    }
}

#[test]
fn the_cycle_check_finds_a_cycle() {
    let graph = ModuleGraph {
        modules: ["a", "b", "c"].map(String::from).into(),
        edges: [
            ("a".to_owned(), BTreeSet::from(["b".to_owned()])),
            ("b".to_owned(), BTreeSet::from(["c".to_owned()])),
            ("c".to_owned(), BTreeSet::from(["a".to_owned()])),
        ]
        .into(),
    };
    assert_eq!(
        find_cycle(&graph).map(|c| c.join(" -> ")).as_deref(),
        Some("a -> b -> c -> a")
    );
    let refs = root_references("use crate::{x::Y, z}; let q = super::super::w::f();", 2);
    assert_eq!(refs, ["w", "x", "z"].map(String::from).into());
}

#[test]
fn every_crate_root_only_declares_and_reexports() {
    for (dir, _, _) in module_crates() {
        let path = repo_root().join(dir).join("src/lib.rs");
        let code = code_of(&std::fs::read_to_string(&path).expect("lib.rs"));
        for statement in code
            .split([';', '}'])
            .map(str::trim)
            .filter(|s| !s.is_empty())
        {
            let statement = statement.trim_start_matches(|c: char| c == '{' || c.is_whitespace());
            let allowed = [
                "mod ",
                "pub mod ",
                "pub use ",
                "use ",
                "#[",
                "pub(crate) mod ",
            ]
            .iter()
            .any(|p| statement.starts_with(p))
                || statement.is_empty();
            assert!(
                allowed,
                "{dir}/src/lib.rs holds more than modules: {statement:?}"
            );
        }
    }
}

#[test]
fn architecture_lists_every_module() {
    let doc =
        std::fs::read_to_string(repo_root().join("ARCHITECTURE.md")).expect("ARCHITECTURE.md");
    for (dir, package, _) in module_crates() {
        let heading = format!("`{package}` (`{dir}/`)");
        let section = doc
            .split("\n### ")
            .find(|s| s.starts_with(&heading))
            .unwrap_or_else(|| panic!("ARCHITECTURE.md has no section headed ### {heading}"));
        // The section ends where the next level-2 heading starts.
        let section = section.split("\n## ").next().unwrap_or(section);
        let graph = module_graph(dir);
        let missing: Vec<&String> = graph
            .modules
            .iter()
            .filter(|m| !section.contains(&format!("`{m}`")))
            .collect();
        assert!(
            missing.is_empty(),
            "ARCHITECTURE.md's section on {package} does not list {missing:?}"
        );
        let listed: Vec<&str> = section
            .lines()
            .filter_map(|l| l.strip_prefix("| `"))
            .filter_map(|l| l.split_once('`').map(|(m, _)| m))
            .filter(|m| !graph.modules.contains(*m))
            .collect();
        assert!(
            listed.is_empty(),
            "ARCHITECTURE.md lists modules {package} does not have: {listed:?}"
        );
    }
}
