//! The layering of the workspace, checked on its source: crates depend only downwards
//! (core → envs → nn and control → algos → cli; control holds no candle), no file of a crate imports a file that imports it back
//! (directly or round a loop), and inside deeprl-algos a module imports only the layers below
//! it: harness → common → nets → off_policy → the families → registry.
//! A family (pg, value, continuous, imitation, model_based) never imports another family.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

fn crates_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// Every `.rs` file under `dir`, by module path (`["harness", "callbacks"]`; `mod.rs`/`lib.rs` name
/// their folder).
fn module_files(src: &Path) -> BTreeMap<Vec<String>, PathBuf> {
    fn walk(dir: &Path, src: &Path, out: &mut BTreeMap<Vec<String>, PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(&path, src, out);
            } else if path.extension().is_some_and(|e| e == "rs") {
                let rel = path.strip_prefix(src).unwrap().with_extension("");
                let mut parts: Vec<String> = rel.iter().map(|p| p.to_string_lossy().into_owned()).collect();
                if matches!(parts.last().map(String::as_str), Some("mod" | "lib" | "main")) {
                    parts.pop();
                }
                out.insert(parts, path);
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(src, src, &mut out);
    out
}

/// The source without its `#[cfg(test)]` tail and line comments.
fn code_of(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    let text = match text.find("#[cfg(test)]") {
        Some(i) => &text[..i],
        None => &text,
    };
    text.lines().map(|l| l.split("//").next().unwrap_or("")).collect::<Vec<_>>().join("\n")
}

/// The module paths `crate::a::b…` and `super::…` (resolved against `here`) that `code` names,
/// including the heads of `use crate::{a, b::c}` groups.
fn referenced_paths(code: &str, here: &[String], is_mod_file: bool) -> Vec<Vec<String>> {
    let ident = |s: &str| s.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect::<String>();
    let mut out = Vec::new();
    let mut push_path = |start: Vec<String>, rest: &str| {
        let mut path = start;
        let mut rest = rest;
        while let Some(tail) = rest.strip_prefix("::") {
            let name = ident(tail);
            if name.is_empty() {
                // `crate::{a, b}`: each item of the group.
                if let Some(group) = tail.strip_prefix('{') {
                    for item in group.split('}').next().unwrap_or("").split(',') {
                        let item = ident(item.trim());
                        if !item.is_empty() && item != "self" {
                            let mut p = path.clone();
                            p.push(item);
                            out.push(p);
                        }
                    }
                }
                break;
            }
            rest = &tail[name.len()..];
            if name != "self" {
                path.push(name);
            }
        }
        out.push(path);
    };
    for (i, _) in code.match_indices("crate::") {
        if i > 0 && code[..i].chars().last().is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '$') {
            continue; // `deeprl_core::` or `$crate::`
        }
        push_path(Vec::new(), &code[i + "crate".len()..]);
    }
    for (i, _) in code.match_indices("super::") {
        if i > 0 && code[..i].chars().last().is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue;
        }
        // In `a/b.rs` (module a::b) `super` is `a`; in `a/mod.rs` (module a) it is the root.
        let base =
            if is_mod_file { here[..here.len().saturating_sub(1)].to_vec() } else { here[..here.len() - 1].to_vec() };
        push_path(base, &code[i + "super".len()..]);
    }
    out
}

/// File → files it imports, for one crate's `src/`.
fn import_graph(src: &Path) -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let files = module_files(src);
    let resolve = |path: &[String]| (0..=path.len()).rev().map(|n| path[..n].to_vec()).find(|p| files.contains_key(p));
    let mut graph = BTreeMap::new();
    for (module, file) in &files {
        let is_mod_file = file.file_name().is_some_and(|n| n == "mod.rs" || n == "lib.rs" || n == "main.rs");
        let mut edges = BTreeSet::new();
        for path in referenced_paths(&code_of(file), module, is_mod_file) {
            if let Some(target) = resolve(&path) {
                // An edge to an ancestor (the folder's own mod.rs) is structure, not an import.
                if &target != module && !module.starts_with(&target) {
                    edges.insert(target);
                }
            }
        }
        graph.insert(module.clone(), edges);
    }
    graph
}

/// A cycle through `graph`, if there is one (depth-first search with colours).
fn find_cycle(graph: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>) -> Option<Vec<Vec<String>>> {
    fn visit(
        node: &Vec<String>,
        graph: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        state: &mut BTreeMap<Vec<String>, u8>,
        stack: &mut Vec<Vec<String>>,
    ) -> Option<Vec<Vec<String>>> {
        state.insert(node.clone(), 1);
        stack.push(node.clone());
        for next in graph.get(node).into_iter().flatten() {
            match state.get(next).copied().unwrap_or(0) {
                1 => {
                    let at = stack.iter().position(|n| n == next).unwrap();
                    return Some(stack[at..].to_vec());
                }
                0 => {
                    if let Some(cycle) = visit(next, graph, state, stack) {
                        return Some(cycle);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(node.clone(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for node in graph.keys() {
        if state.get(node).copied().unwrap_or(0) == 0
            && let Some(cycle) = visit(node, graph, &mut state, &mut Vec::new())
        {
            return Some(cycle);
        }
    }
    None
}

const CRATES: &[&str] = &[
    "deeprl-core",
    "deeprl-envs",
    "deeprl-nn",
    "deeprl-control",
    "deeprl-algos",
    "deeprl-pyenv",
    "deeprl-cli",
    "deeprl-py",
];

/// Crates of a root and a leaf module or two, too small for the scan's sanity check.
const SINGLE_FILE: &[&str] = &["deeprl-pyenv", "deeprl-py"];

#[test]
fn no_file_imports_a_file_that_imports_it_back() {
    for krate in CRATES.iter().filter(|k| !SINGLE_FILE.contains(k)) {
        let graph = import_graph(&crates_dir().join(krate).join("src"));
        assert!(graph.len() > 3, "{krate}: the scan found no modules");
        if let Some(cycle) = find_cycle(&graph) {
            let names: Vec<String> = cycle.iter().map(|m| m.join("::")).collect();
            panic!("{krate}: import cycle {}", names.join(" -> "));
        }
    }
}

#[test]
fn crates_depend_only_on_the_crates_below_them() {
    for (rank, krate) in CRATES.iter().enumerate() {
        let manifest = std::fs::read_to_string(crates_dir().join(krate).join("Cargo.toml")).unwrap();
        let table: toml::Table = manifest.parse().unwrap();
        for section in ["dependencies", "build-dependencies"] {
            let deps = table.get(section).and_then(|d| d.as_table()).cloned().unwrap_or_default();
            for dep in deps.keys().filter(|d| d.starts_with("deeprl-")) {
                let dep_rank = CRATES.iter().position(|c| c == dep).expect("a known crate");
                assert!(dep_rank < rank, "{krate} depends on {dep}, which is not below it");
            }
        }
    }
}

/// The layer of each top-level module of deeprl-algos (a module may import lower layers and
/// its own module only).
fn algos_layer(module: &str) -> usize {
    match module {
        "harness" => 0,
        "common" => 1,
        "nets" => 2,
        "off_policy" => 3,
        "pg" | "value" | "continuous" | "imitation" | "model_based" | "distributed" | "meta" => 4,
        "registry" => 5,
        "bench" => 6,
        other => panic!("deeprl-algos: top-level module `{other}` has no layer; add it to algos_layer"),
    }
}

#[test]
fn algorithm_modules_import_only_the_layers_below_them() {
    let graph = import_graph(&crates_dir().join("deeprl-algos/src"));
    let mut violations = Vec::new();
    for (module, edges) in &graph {
        let Some(top) = module.first() else { continue };
        for target in edges {
            let Some(target_top) = target.first() else { continue };
            if target_top != top && algos_layer(target_top) >= algos_layer(top) {
                violations.push(format!("{} imports {}", module.join("::"), target.join("::")));
            }
        }
    }
    assert!(violations.is_empty(), "layering violations:\n{}", violations.join("\n"));
}

#[test]
fn the_scanner_sees_imports_and_cycles() {
    // The checks above pass vacuously if the scanner misses imports: check it on known code.
    let graph = import_graph(&crates_dir().join("deeprl-algos/src"));
    let pg_ppo = vec!["pg".to_string(), "ppo".to_string()];
    assert!(graph[&pg_ppo].contains(&vec!["nets".to_string(), "actor_critic".to_string()]));
    assert!(graph[&pg_ppo].contains(&vec!["harness".to_string(), "error".to_string()]));
    let paths = referenced_paths("use super::x::{a, b};", &["m".into(), "n".into()], false);
    assert!(paths.contains(&vec!["m".to_string(), "x".to_string(), "a".to_string()]), "{paths:?}");
    let a = vec!["a".to_string()];
    let b = vec!["b".to_string()];
    let looped = BTreeMap::from([(a.clone(), BTreeSet::from([b.clone()])), (b.clone(), BTreeSet::from([a.clone()]))]);
    assert!(find_cycle(&looped).is_some());
    let chain = BTreeMap::from([(a.clone(), BTreeSet::from([b.clone()])), (b, BTreeSet::new())]);
    assert!(find_cycle(&chain).is_none());
}

/// The packages `name` depends on, directly or not, as `Cargo.lock` records them (the lock lists
/// every optional dependency, so this over-approximates what a build links).
fn locked_dependencies(lock: &toml::Table, name: &str) -> BTreeSet<String> {
    let packages = lock.get("package").and_then(|p| p.as_array()).expect("Cargo.lock lists packages");
    let deps_of = |pkg: &str| -> Vec<String> {
        packages
            .iter()
            .filter(|p| p.get("name").and_then(|n| n.as_str()) == Some(pkg))
            .flat_map(|p| p.get("dependencies").and_then(|d| d.as_array()).cloned().unwrap_or_default())
            .filter_map(|d| d.as_str().and_then(|s| s.split(' ').next()).map(str::to_string))
            .collect()
    };
    let mut seen = BTreeSet::new();
    let mut todo = vec![name.to_string()];
    while let Some(pkg) = todo.pop() {
        for dep in deps_of(&pkg) {
            if seen.insert(dep.clone()) {
                todo.push(dep);
            }
        }
    }
    seen
}

#[test]
fn deeprl_control_builds_without_candle() {
    let lock: toml::Table =
        std::fs::read_to_string(crates_dir().parent().unwrap().join("Cargo.lock")).unwrap().parse().unwrap();
    let control = locked_dependencies(&lock, "deeprl-control");
    assert!(control.contains("deeprl-core") && control.contains("rand"), "the scan found {control:?}");
    let neural: Vec<&String> = control.iter().filter(|d| d.starts_with("candle") || *d == "deeprl-nn").collect();
    assert!(neural.is_empty(), "deeprl-control pulls in {neural:?}");
    // The check can fail: deeprl-algos does link candle.
    assert!(locked_dependencies(&lock, "deeprl-algos").iter().any(|d| d.starts_with("candle")));
}
