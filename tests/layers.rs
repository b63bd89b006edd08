//! The source tree's layers point one way: each top-level module of `src/`
//! imports only from modules below it in the data path (README, Layout).
//! A `use crate::...` (or a `crate::` path in code) that reaches upward
//! fails here, naming the file, the line and both floors.

use std::path::{Path, PathBuf};

/// The floors, lowest first. A module may use its own floor and those
/// before it.
const FLOORS: [&str; 14] = [
    "robot",
    "protocol",
    "input",
    "config",
    "sim",
    "drive",
    "link",
    "control",
    "record",
    "remote",
    "experiment",
    "console",
    "cli",
    "main",
];

/// Source files over this many lines should be split into rooms.
const MAX_LINES: usize = 900;

fn floor(module: &str) -> Option<usize> {
    FLOORS.iter().position(|&f| f == module)
}

fn sources(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("src/ is readable") {
        let path = entry.expect("a directory entry").path();
        if path.is_dir() {
            sources(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The top-level module a file belongs to (`src/link/serial.rs`: `link`).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).expect("under src/");
    let first = rel
        .components()
        .next()
        .expect("a path")
        .as_os_str()
        .to_string_lossy();
    first.trim_end_matches(".rs").to_string()
}

/// The files of test modules: those a `#[cfg(...test...)]` declares with
/// `mod name;` (their imports are test code, free to reach anywhere).
fn test_files(files: &[PathBuf]) -> Vec<PathBuf> {
    let mut found = Vec::new();
    for file in files {
        let text = std::fs::read_to_string(file).expect("a source file");
        let name = file.file_name().and_then(|n| n.to_str()).unwrap_or("");
        // A mod.rs or lib.rs declares its children beside it; `a.rs`
        // declares them in `a/`.
        let dir = if matches!(name, "mod.rs" | "lib.rs" | "main.rs") {
            file.parent().expect("a folder").to_path_buf()
        } else {
            file.with_extension("")
        };
        let lines: Vec<&str> = text.lines().collect();
        for pair in lines.windows(2) {
            let (attr, decl) = (pair[0].trim(), pair[1].trim());
            if attr.starts_with("#[cfg(") && attr.contains("test") {
                if let Some(m) = decl.strip_prefix("mod ").and_then(|d| d.strip_suffix(';')) {
                    found.push(dir.join(format!("{m}.rs")));
                    found.push(dir.join(m).join("mod.rs"));
                }
            }
        }
    }
    found
}

/// The top-level modules named by `crate::` paths on a line.
fn crate_modules(line: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find("crate::") {
        let before = rest[..i].chars().next_back();
        rest = &rest[i + "crate::".len()..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue; // e.g. `mycrate::`
        }
        let ident = |s: &str| -> String {
            s.chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                .collect()
        };
        if let Some(group) = rest.strip_prefix('{') {
            // `crate::{a::X, b}`: the first segment of each item.
            let end = group.find('}').unwrap_or(group.len());
            for item in group[..end].split(',') {
                let name = ident(item.trim());
                if !name.is_empty() {
                    found.push(name);
                }
            }
        } else {
            let name = ident(rest);
            if !name.is_empty() {
                found.push(name);
            }
        }
    }
    found
}

fn problems() -> Vec<String> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    files.sort();
    let tests = test_files(&files);
    let mut problems = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).expect("a source file");
        let rel = file
            .strip_prefix(&src)
            .unwrap_or(file)
            .display()
            .to_string();
        let lines = text.lines().count();
        if lines > MAX_LINES {
            problems.push(format!(
                "src/{rel}: {lines} lines (split it by concern: at most {MAX_LINES})"
            ));
        }
        if tests.contains(file) {
            continue;
        }
        let module = module_of(&src, file);
        if module == "lib" {
            continue;
        }
        let Some(own) = floor(&module) else {
            problems.push(format!(
                "src/{rel}: module `{module}` has no floor in this test's list"
            ));
            continue;
        };
        // Code after the first test module is test code.
        let code = text.split("#[cfg(test)]").next().unwrap_or("");
        for (n, line) in code.lines().enumerate() {
            let line = line.split("//").next().unwrap_or("");
            for used in crate_modules(line) {
                match floor(&used) {
                    Some(f) if f > own => problems.push(format!(
                        "src/{rel}:{}: `{module}` uses `{used}`, a floor above it",
                        n + 1
                    )),
                    Some(_) => {}
                    None => problems.push(format!(
                        "src/{rel}:{}: `crate::{used}` is no module this test knows",
                        n + 1
                    )),
                }
            }
        }
    }
    problems
}

/// A file's module path: `src/link/serial.rs` is `link::serial`,
/// `src/console/model/mod.rs` is `console::model`, `src/lib.rs` is ``.
fn module_path(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).expect("under src/");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().expect("a file name");
    let stem = last.trim_end_matches(".rs");
    if stem != "mod" && stem != "lib" && stem != "main" {
        parts.push(stem.to_string());
    }
    parts.join("::")
}

/// The paths a line names from `crate::` or `super::`, each as its
/// segments (one level of braces expanded), with how it starts.
fn paths(line: &str) -> Vec<(bool, Vec<String>)> {
    let ident = |c: char| c.is_ascii_alphanumeric() || c == '_';
    let mut found = Vec::new();
    for (start, is_crate) in [("crate::", true), ("super::", false)] {
        let mut at = 0;
        while let Some(i) = line[at..].find(start) {
            let begin = at + i;
            at = begin + start.len();
            if line[..begin].chars().next_back().is_some_and(ident) {
                continue;
            }
            let mut prefix: Vec<String> = Vec::new();
            let mut rest = &line[at..];
            loop {
                let name: String = rest.chars().take_while(|&c| ident(c)).collect();
                if name.is_empty() {
                    break;
                }
                rest = &rest[name.len()..];
                prefix.push(name);
                match rest.strip_prefix("::") {
                    Some(r) => rest = r,
                    None => break,
                }
            }
            if let Some(group) = rest.strip_prefix('{') {
                let end = group.find('}').unwrap_or(group.len());
                for item in group[..end].split(',') {
                    let first: String = item.trim().chars().take_while(|&c| ident(c)).collect();
                    if !first.is_empty() {
                        let mut p = prefix.clone();
                        p.extend(
                            item.trim()
                                .split("::")
                                .map(|s| s.chars().take_while(|&c| ident(c)).collect::<String>()),
                        );
                        found.push((is_crate, p));
                    }
                }
            } else if !prefix.is_empty() {
                found.push((is_crate, prefix));
            }
        }
    }
    found
}

/// File-to-file imports (the longest module each path names) and the
/// cycles among them.
fn file_cycles() -> Vec<Vec<String>> {
    use std::collections::{BTreeMap, BTreeSet};
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&src, &mut files);
    let tests = test_files(&files);
    let mut text = BTreeMap::new();
    for f in &files {
        if tests.contains(f) {
            continue;
        }
        let t = std::fs::read_to_string(f).expect("a source file");
        text.insert(module_path(&src, f), t);
    }
    let modules: BTreeSet<String> = text.keys().cloned().collect();
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (m, t) in &text {
        let code = t.split("#[cfg(test)]").next().unwrap_or("");
        // `super` is the parent module (of `link::serial`: `link`).
        let here = {
            let mut p: Vec<&str> = m.split("::").filter(|s| !s.is_empty()).collect();
            p.pop();
            p.join("::")
        };
        for line in code.lines() {
            let line = line.split("//").next().unwrap_or("");
            for (is_crate, segs) in paths(line) {
                let mut cand = if is_crate {
                    String::new()
                } else {
                    here.clone()
                };
                let mut best = if modules.contains(&cand) {
                    Some(cand.clone())
                } else {
                    None
                };
                for s in segs {
                    cand = if cand.is_empty() {
                        s
                    } else {
                        format!("{cand}::{s}")
                    };
                    if modules.contains(&cand) {
                        best = Some(cand.clone());
                    }
                }
                if let Some(b) = best.filter(|b| b != m && !b.is_empty()) {
                    edges.entry(m.clone()).or_default().insert(b);
                }
            }
        }
    }
    // A cycle: a module that reaches itself.
    let mut cycles = Vec::new();
    for start in &modules {
        let mut stack = vec![(start.clone(), vec![start.clone()])];
        let mut seen = BTreeSet::new();
        while let Some((at, path)) = stack.pop() {
            for next in edges.get(&at).into_iter().flatten() {
                if next == start {
                    let mut c = path.clone();
                    c.push(start.clone());
                    cycles.push(c);
                } else if seen.insert(next.clone()) {
                    let mut p = path.clone();
                    p.push(next.clone());
                    stack.push((next.clone(), p));
                }
            }
        }
    }
    cycles
}

#[test]
fn no_source_file_imports_itself_round_a_cycle() {
    let cycles = file_cycles();
    assert!(
        cycles.is_empty(),
        "import cycles between files:\n{}",
        cycles
            .iter()
            .map(|c| c.join(" -> "))
            .collect::<Vec<_>>()
            .join("\n")
    );
}

#[test]
fn every_module_uses_only_the_floors_below_it_and_no_file_runs_long() {
    let found = problems();
    assert!(
        found.is_empty(),
        "{} problem(s):\n{}",
        found.len(),
        found
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>()
            .join("\n")
    );
}

#[test]
fn the_reader_of_imports_finds_what_it_must() {
    assert_eq!(crate_modules("use crate::config::Config;"), ["config"]);
    assert_eq!(
        crate_modules("use crate::{robot::Axis, link};"),
        ["robot", "link"]
    );
    assert_eq!(
        crate_modules("let x = crate::console::model::Model::new(); crate::cli::run()"),
        ["console", "cli"]
    );
    assert!(crate_modules("use mycrate::console;").is_empty());
}
