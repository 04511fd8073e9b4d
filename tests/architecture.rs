//! The module graph of `src/` is the one ARCHITECTURE.md draws: every top-level module is in
//! its table, each row lists exactly the modules that module imports (`crate::…` outside its
//! `#[cfg(test)]` part), and every import points to a row above, so the graph has no cycle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The top-level modules of `src/` and the top-level modules each one imports.
fn import_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    fn walk(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    walk(src, &mut files);
    let mut graph: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for f in files {
        let rel = f.strip_prefix(src).unwrap();
        let first = rel.components().next().unwrap().as_os_str().to_str().unwrap().to_string();
        if first == "lib.rs" || first == "main.rs" {
            continue;
        }
        let module = first.trim_end_matches(".rs").to_string();
        let text = std::fs::read_to_string(&f).unwrap();
        let code = text.split("#[cfg(test)]").next().unwrap();
        let deps = graph.entry(module.clone()).or_default();
        // `crate::{Error, Result}` are the crate root's re-exports of `error`.
        let mut add = |item: &str| {
            let item = item.trim().split("::").next().unwrap().trim();
            if item.is_empty() {
                return;
            }
            let target = if item == "Error" || item == "Result" { "error" } else { item };
            if target != module {
                deps.insert(target.to_string());
            }
        };
        for line in code.lines().map(str::trim).filter(|l| !l.starts_with("//")) {
            let mut rest = line;
            while let Some(i) = rest.find("crate::") {
                rest = &rest[i + "crate::".len()..];
                if let Some(group) = rest.strip_prefix('{') {
                    let end = group.find('}').unwrap_or(group.len());
                    group[..end].split(',').for_each(&mut add);
                    rest = &group[end..];
                } else {
                    let end = rest.find(|c: char| !(c.is_alphanumeric() || c == '_')).unwrap_or(rest.len());
                    add(&rest[..end]);
                    rest = &rest[end..];
                }
            }
        }
    }
    graph
}

/// The rows of ARCHITECTURE.md's module table: (module, the modules it depends on), in order.
fn documented_layers(text: &str) -> Vec<(String, BTreeSet<String>)> {
    text.lines()
        .filter(|l| l.starts_with("| `"))
        .map(|l| {
            let cells: Vec<&str> = l.split('|').map(str::trim).collect();
            let module = cells[1].trim_matches('`').to_string();
            let deps = cells[2]
                .split(',')
                .map(|d| d.trim().trim_matches('`').to_string())
                .filter(|d| !d.is_empty() && d != "—")
                .collect();
            (module, deps)
        })
        .collect()
}

#[test]
fn architecture_md_draws_the_module_graph_and_it_has_no_cycle() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let graph = import_graph(&root.join("src"));
    let layers = documented_layers(&std::fs::read_to_string(root.join("ARCHITECTURE.md")).unwrap());
    let documented: BTreeSet<&String> = layers.iter().map(|(m, _)| m).collect();
    let actual: BTreeSet<&String> = graph.keys().collect();
    assert_eq!(documented, actual, "ARCHITECTURE.md's table lists other modules than src/ holds");
    assert_eq!(layers.len(), documented.len(), "a module is listed twice in ARCHITECTURE.md");
    let mut above = BTreeSet::new();
    for (module, deps) in &layers {
        assert_eq!(deps, &graph[module], "ARCHITECTURE.md: `{module}` imports {:?}", graph[module]);
        for d in deps {
            assert!(above.contains(d), "`{module}` imports `{d}`, which is not above it: the graph is not layered");
        }
        above.insert(module.clone());
    }
}

/// The submodules of the directory module `src/<dir>/` and the sibling submodules each one
/// imports (`super::x` or `crate::<dir>::x` outside its `#[cfg(test)]` part; items of the
/// directory's own `mod.rs` are not a sibling).
fn submodule_graph(src: &Path, dir: &str) -> BTreeMap<String, BTreeSet<String>> {
    let base = src.join(dir);
    let siblings: BTreeSet<String> = std::fs::read_dir(&base)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "rs") && !p.ends_with("mod.rs"))
        .map(|p| p.file_stem().unwrap().to_str().unwrap().to_string())
        .collect();
    let crate_prefix = format!("crate::{dir}::");
    let mut graph = BTreeMap::new();
    for module in &siblings {
        let text = std::fs::read_to_string(base.join(format!("{module}.rs"))).unwrap();
        let code = text.split("#[cfg(test)]").next().unwrap();
        let mut deps = BTreeSet::new();
        for line in code.lines().map(str::trim).filter(|l| !l.starts_with("//")) {
            for prefix in ["super::", crate_prefix.as_str()] {
                let mut rest = line;
                while let Some(i) = rest.find(prefix) {
                    // `super::` inside a longer path (`a::super::`) is not the parent.
                    let preceded =
                        prefix == "super::" && i > 0 && line.as_bytes()[line.len() - rest.len() + i - 1] == b':';
                    rest = &rest[i + prefix.len()..];
                    if preceded {
                        continue;
                    }
                    let group = rest.strip_prefix('{').map(|g| &g[..g.find('}').unwrap_or(g.len())]);
                    let names: Vec<&str> = match group {
                        Some(g) => g.split(',').map(|n| n.trim().split("::").next().unwrap().trim()).collect(),
                        None => {
                            vec![&rest[..rest.find(|c: char| !(c.is_alphanumeric() || c == '_')).unwrap_or(rest.len())]]
                        }
                    };
                    for name in names {
                        if siblings.contains(name) && name != module {
                            deps.insert(name.to_string());
                        }
                    }
                }
            }
        }
        graph.insert(module.clone(), deps);
    }
    graph
}

/// A cycle of `graph` (its modules in order, the first repeated at the end), if it has one.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        graph: &BTreeMap<String, BTreeSet<String>>,
        node: &str,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = path.iter().position(|n| n == node) {
            let mut cycle = path[at..].to_vec();
            cycle.push(node.to_string());
            return Some(cycle);
        }
        if done.contains(node) {
            return None;
        }
        path.push(node.to_string());
        for next in &graph[node] {
            if let Some(cycle) = visit(graph, next, path, done) {
                return Some(cycle);
            }
        }
        path.pop();
        done.insert(node.to_string());
        None
    }
    let mut done = BTreeSet::new();
    graph.keys().find_map(|n| visit(graph, n, &mut Vec::new(), &mut done))
}

/// Within `events/` the submodules import one another one way only: the bracketing runs over
/// any branch and keeps trial records (`trial_record`) without knowing the physical trials
/// (`trial`), which implement its `Branch`.
#[test]
fn the_submodules_of_events_import_one_another_without_a_cycle() {
    let graph = submodule_graph(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"), "events");
    assert!(graph.len() >= 5 && graph["trial"].contains("bracket"), "the graph was not read: {graph:?}");
    assert_eq!(find_cycle(&graph), None, "events/ imports in a circle: {graph:?}");
}
