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

/// `text` with its comments and the contents of its string and character literals blanked
/// (newlines kept, byte offsets unchanged), so that braces, `fn` and `mod` are found in code only.
fn code_only(text: &str) -> Vec<u8> {
    let b = text.as_bytes();
    let mut out = b.to_vec();
    let blank = |out: &mut Vec<u8>, from: usize, to: usize| {
        for c in &mut out[from..to.min(b.len())] {
            if *c != b'\n' {
                *c = b' ';
            }
        }
    };
    let ident = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
    let mut i = 0;
    while i < b.len() {
        let starts_raw =
            (b[i] == b'r' || (b[i] == b'b' && b.get(i + 1) == Some(&b'r'))) && (i == 0 || !ident(b[i - 1])) && {
                let mut j = i + 1 + usize::from(b[i] == b'b');
                while b.get(j) == Some(&b'#') {
                    j += 1;
                }
                b.get(j) == Some(&b'"')
            };
        if b[i..].starts_with(b"//") {
            let end = b[i..].iter().position(|&c| c == b'\n').map_or(b.len(), |k| i + k);
            blank(&mut out, i, end);
            i = end;
        } else if b[i..].starts_with(b"/*") {
            let (mut depth, mut j) = (0, i);
            while j < b.len() {
                if b[j..].starts_with(b"/*") {
                    depth += 1;
                    j += 2;
                } else if b[j..].starts_with(b"*/") {
                    depth -= 1;
                    j += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    j += 1;
                }
            }
            blank(&mut out, i, j);
            i = j;
        } else if starts_raw {
            let open = i + b[i..].iter().position(|&c| c == b'"').unwrap();
            let hashes = open - i - 1 - usize::from(b[i] == b'b');
            let close: Vec<u8> = std::iter::once(b'"').chain(std::iter::repeat(b'#').take(hashes)).collect();
            let end = b[open + 1..]
                .windows(close.len())
                .position(|w| w == close.as_slice())
                .map_or(b.len(), |k| open + 1 + k);
            blank(&mut out, open + 1, end);
            i = end + close.len();
        } else if b[i] == b'"' {
            let mut j = i + 1;
            while j < b.len() && b[j] != b'"' {
                j += if b[j] == b'\\' { 2 } else { 1 };
            }
            blank(&mut out, i + 1, j);
            i = j + 1;
        } else if b[i] == b'\'' {
            // A character literal ('x', 'λ', '\n', '\u{..}'), not a lifetime ('a).
            let end = if b.get(i + 1) == Some(&b'\\') {
                b[i + 2..].iter().position(|&c| c == b'\'').map(|k| i + 2 + k)
            } else {
                text[i + 1..].chars().next().map(|c| i + 1 + c.len_utf8()).filter(|&k| b.get(k) == Some(&b'\''))
            };
            match end {
                Some(k) => {
                    blank(&mut out, i + 1, k);
                    i = k + 1;
                }
                None => i += 1,
            }
        } else {
            i += 1;
        }
    }
    out
}

/// A function of a source file: its name with the inline modules around it (`avx2::block`),
/// the line of its `fn` and its length in lines, from that line to its closing brace.
#[derive(Debug, PartialEq)]
struct FunctionSpan {
    name: String,
    line: usize,
    lines: usize,
}

/// The functions with a body in `text`, outside `#[cfg(test)]` items (nested ones too: a
/// function's length includes the functions inside it).
fn function_spans(text: &str) -> Vec<FunctionSpan> {
    let code = code_only(text);
    let ident = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
    let line_of = |at: usize| 1 + code[..at].iter().filter(|&&c| c == b'\n').count();
    let matching = |open: usize| {
        let mut depth = 0usize;
        for (k, &c) in code.iter().enumerate().skip(open) {
            match c {
                b'{' => depth += 1,
                b'}' => {
                    depth -= 1;
                    if depth == 0 {
                        return k;
                    }
                }
                _ => {}
            }
        }
        code.len() - 1
    };
    // The body's `{` of the item whose header starts at `from` (None for `fn f();`, `mod m;`).
    let body = |from: usize| {
        let mut depth = 0i32;
        for (k, &c) in code.iter().enumerate().skip(from) {
            match c {
                b'(' | b'[' => depth += 1,
                b')' | b']' => depth -= 1,
                b';' if depth == 0 => return None,
                b'{' if depth == 0 => return Some(k),
                _ => {}
            }
        }
        None
    };
    // `keyword name` at a word boundary: (where it starts, the name, where the name ends).
    let items = |keyword: &[u8]| -> Vec<(usize, String, usize)> {
        let mut found = Vec::new();
        let mut at = 0;
        while let Some(k) = code[at..].windows(keyword.len()).position(|w| w == keyword) {
            let start = at + k;
            at = start + keyword.len();
            if (start > 0 && ident(code[start - 1])) || !code.get(at).is_some_and(|c| c.is_ascii_whitespace()) {
                continue;
            }
            let name_start = at + code[at..].iter().position(|c| !c.is_ascii_whitespace()).unwrap_or(0);
            let name_end = name_start + code[name_start..].iter().position(|&c| !ident(c)).unwrap_or(0);
            if name_end > name_start {
                found.push((start, String::from_utf8_lossy(&code[name_start..name_end]).into_owned(), name_end));
            }
        }
        found
    };
    let mut test_items = Vec::new();
    let marker = b"#[cfg(test)]";
    let mut at = 0;
    while let Some(k) = code[at..].windows(marker.len()).position(|w| w == marker) {
        at += k + marker.len();
        if let Some(open) = body(at) {
            test_items.push((at, matching(open)));
        }
    }
    let modules: Vec<(String, usize, usize)> = items(b"mod")
        .into_iter()
        .filter_map(|(start, name, end)| body(end).map(|open| (name, start, matching(open))))
        .collect();
    items(b"fn")
        .into_iter()
        .filter(|(start, _, _)| !test_items.iter().any(|&(a, b)| (a..=b).contains(start)))
        .filter_map(|(start, name, end)| {
            let close = matching(body(end)?);
            let outer: Vec<&str> =
                modules.iter().filter(|(_, a, b)| (*a..=*b).contains(&start)).map(|(m, _, _)| m.as_str()).collect();
            let name = outer.into_iter().chain(std::iter::once(name.as_str())).collect::<Vec<_>>().join("::");
            Some(FunctionSpan { name, line: line_of(start), lines: line_of(close) - line_of(start) + 1 })
        })
        .collect()
}

/// The `.rs` files under `dir`.
fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The reader of [`no_function_is_longer_than_80_lines`] measures code only: braces in strings,
/// comments and character literals do not count, `#[cfg(test)]` items are left out, and a
/// function in an inline module is named with it.
#[test]
fn function_spans_are_measured_in_code_only() {
    let text = r##"// fn commented() {
/// A doc comment with a brace {.
fn first<'a>(s: &'a str) -> char {
    let _ = "}}} fn in_string() {";
    let _ = r#"raw " } string"#;
    let _ = ('{', '\'', 'λ');
    /* a { block /* nested } */ comment */
    '}'
}
fn declared_only();
mod inner {
    pub fn second(f: fn(f64) -> f64) -> f64 { f(1.0) }
}
#[cfg(test)]
mod tests {
    fn hidden() {
    }
}
"##;
    let spans = function_spans(text);
    let expect = [("first", 3, 7), ("inner::second", 12, 1)];
    let expect: Vec<FunctionSpan> =
        expect.iter().map(|&(n, line, lines)| FunctionSpan { name: n.to_string(), line, lines }).collect();
    assert_eq!(spans, expect);
}

/// Issue #32: no function of the library, the binary or the Python extension (`src/`,
/// `python/src/`, outside `#[cfg(test)]` items) is longer than 80 lines, counted from its `fn`
/// line to its closing brace, both included. A longer one is split into functions that each do
/// one named step of the model or the protocol.
#[test]
fn no_function_is_longer_than_80_lines() {
    const LIMIT: usize = 80;
    // (file, function, why it stays whole).
    const EXEMPT: [(&str, &str, &str); 1] = [(
        "src/observables.rs",
        "avx2::block",
        "the AVX2 pair kernel: its three phases share one row's registers, masks and scratch, and its \
         vector loops are kept as one unit so that the kernel's operation order (which the scalar \
         kernel's results are matched to, bit for bit) stays readable in one place",
    )];
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    for dir in ["src", "python/src"] {
        rust_files(&root.join(dir), &mut files);
    }
    files.sort();
    let (mut measured, mut long, mut exempt_found) = (0, Vec::new(), BTreeSet::new());
    for f in &files {
        let rel = f.strip_prefix(root).unwrap().to_str().unwrap().replace('\\', "/");
        for span in function_spans(&std::fs::read_to_string(f).unwrap()) {
            measured += 1;
            let at = format!("{rel}:{}:{}:{}", span.line, span.name, span.lines);
            if let Some((file, name, _)) = EXEMPT.iter().find(|(file, name, _)| *file == rel && *name == span.name) {
                exempt_found.insert((*file, *name));
                assert!(span.lines > LIMIT, "{at}: exempt, but no longer than {LIMIT} lines: drop the exemption");
            } else if span.lines > LIMIT {
                long.push(at);
            }
        }
    }
    assert!(measured > 500, "only {measured} functions found in src/ and python/src/: the reader is broken");
    for (file, name, _) in EXEMPT {
        assert!(exempt_found.contains(&(file, name)), "the exemption {file}:{name} names no function");
    }
    assert!(long.is_empty(), "functions longer than {LIMIT} lines (file:line:fn:lines):\n{}", long.join("\n"));
}
