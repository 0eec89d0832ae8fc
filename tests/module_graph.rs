//! The module graph (issue 11): no module imports a module that imports it
//! back, directly or through others, in either crate; and the engine imports
//! only its own modules, `result`, the drivers' `Sample` and a short list of
//! libraries.
//!
//! Each crate's module tree is read from its files, following `mod`
//! declarations from `lib.rs` (`#[cfg(test)]` modules skipped). A module's
//! edges are the paths it names: `crate::...`, `super::...` (with
//! `super::*` and `super::super::`), `self::child::...`, and `child::...`
//! (in a `use`, a `pub use` or a body), each resolved to the longest module
//! prefix. A parent that re-exports a child (`pub use child::X`) imports it,
//! so a child that then reaches back to the parent (`use super::Item`) makes
//! a cycle: the parent's own items belong in a child module both can import.
//!
//! Pure Rust and no dependencies: a small lexer (comments, strings, chars
//! and lifetimes dropped) and a parser for `mod`, `use` and paths.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::Path;

/// A module's path from its crate root (`[]` is the root).
type ModPath = Vec<String>;

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Ident(String),
    /// `::`
    Sep,
    Punct(char),
}

/// Tokens of Rust source with comments, string, char and number literals and
/// lifetimes removed (only names and punctuation matter to a path).
fn lex(src: &str) -> Vec<Tok> {
    let c: Vec<char> = src.chars().collect();
    let n = c.len();
    let mut out = Vec::new();
    let mut i = 0;
    let ident_start = |ch: char| ch.is_alphabetic() || ch == '_';
    let ident_cont = |ch: char| ch.is_alphanumeric() || ch == '_';
    // A (raw or not) string starting at `i` (at the quote or at `r`); returns the index past it.
    let skip_string = |mut i: usize| -> usize {
        if c[i] == 'r' {
            i += 1;
            let mut hashes = 0;
            while i < n && c[i] == '#' {
                hashes += 1;
                i += 1;
            }
            i += 1; // opening quote
            while i < n {
                if c[i] == '"' && (1..=hashes).all(|k| i + k < n && c[i + k] == '#') {
                    return i + 1 + hashes;
                }
                i += 1;
            }
            n
        } else {
            i += 1;
            while i < n {
                match c[i] {
                    '\\' => i += 2,
                    '"' => return i + 1,
                    _ => i += 1,
                }
            }
            n
        }
    };
    while i < n {
        let ch = c[i];
        if ch.is_whitespace() {
            i += 1;
        } else if ch == '/' && i + 1 < n && c[i + 1] == '/' {
            while i < n && c[i] != '\n' {
                i += 1;
            }
        } else if ch == '/' && i + 1 < n && c[i + 1] == '*' {
            let mut depth = 1;
            i += 2;
            while i < n && depth > 0 {
                if c[i] == '/' && i + 1 < n && c[i + 1] == '*' {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && i + 1 < n && c[i + 1] == '/' {
                    depth -= 1;
                    i += 2;
                } else {
                    i += 1;
                }
            }
        } else if ch == '"' {
            i = skip_string(i);
        } else if (ch == 'r' || ch == 'b' || ch == 'c')
            && i + 1 < n
            && (c[i + 1] == '"'
                || (ch == 'r' && c[i + 1] == '#' && i + 2 < n && matches!(c[i + 2], '"' | '#'))
                || (ch != 'r' && c[i + 1] == 'r' && i + 2 < n && matches!(c[i + 2], '"' | '#')))
        {
            // r"..", r#".."#, b"..", br"..", c"..", cr".."
            // a prefix (b, c) before the quote or before r
            i = if ch == 'r' { skip_string(i) } else { skip_string(i + 1) };
        } else if ch == 'b' && i + 1 < n && c[i + 1] == '\'' {
            i += 1; // a byte literal: lexed as a char below
        } else if ch == 'r' && i + 2 < n && c[i + 1] == '#' && ident_start(c[i + 2]) {
            // r#ident
            let s = i + 2;
            i = s;
            while i < n && ident_cont(c[i]) {
                i += 1;
            }
            out.push(Tok::Ident(c[s..i].iter().collect()));
        } else if ch == '\'' {
            if i + 1 < n && c[i + 1] == '\\' {
                // '\n', '\'', '\u{..}': past the escaped char, then to the quote
                i += 3;
                while i < n && c[i] != '\'' {
                    i += 1;
                }
                i += 1;
            } else if i + 2 < n && c[i + 2] == '\'' {
                i += 3; // 'x'
            } else {
                // a lifetime or label
                i += 1;
                while i < n && ident_cont(c[i]) {
                    i += 1;
                }
            }
        } else if ident_start(ch) {
            let s = i;
            while i < n && ident_cont(c[i]) {
                i += 1;
            }
            out.push(Tok::Ident(c[s..i].iter().collect()));
        } else if ch.is_ascii_digit() {
            while i < n && (ident_cont(c[i]) || (c[i] == '.' && i + 1 < n && c[i + 1].is_ascii_digit())) {
                i += 1;
            }
        } else if ch == ':' && i + 1 < n && c[i + 1] == ':' {
            out.push(Tok::Sep);
            i += 2;
        } else {
            out.push(Tok::Punct(ch));
            i += 1;
        }
    }
    out
}

/// One path a module names, as written (`crate`, `super`, `self` kept).
#[derive(Debug, Clone)]
struct Named {
    segs: Vec<String>,
    /// From a `use` (or `pub use`), not a body.
    in_use: bool,
    /// The name a `use` binds it to (its last segment, or `as` name).
    binds: Option<String>,
}

#[derive(Debug, Default)]
struct Module {
    /// File it lives in (relative to the crate's `src`), for messages.
    file: String,
    children: BTreeSet<String>,
    named: Vec<Named>,
}

fn is_ident(t: Option<&Tok>, s: &str) -> bool {
    matches!(t, Some(Tok::Ident(x)) if x == s)
}

/// Index just past the bracket that closes the one at `open`.
fn close_of(toks: &[Tok], open: usize) -> usize {
    let (o, cl) = match toks[open] {
        Tok::Punct('{') => ('{', '}'),
        Tok::Punct('[') => ('[', ']'),
        _ => ('(', ')'),
    };
    let mut depth = 0;
    let mut i = open;
    while i < toks.len() {
        match toks[i] {
            Tok::Punct(x) if x == o => depth += 1,
            Tok::Punct(x) if x == cl => {
                depth -= 1;
                if depth == 0 {
                    return i + 1;
                }
            }
            _ => {}
        }
        i += 1;
    }
    toks.len()
}

/// The paths of a use tree starting at `i` (after `use`), up to its `;`.
fn use_tree(toks: &[Tok], mut i: usize, prefix: &[String], out: &mut Vec<Named>) -> usize {
    let mut segs = prefix.to_vec();
    loop {
        match toks.get(i) {
            Some(Tok::Sep) => i += 1,
            Some(Tok::Ident(s)) if s == "self" && !segs.is_empty() => {
                i += 1;
                // `a::{self}` names `a`
            }
            Some(Tok::Ident(s)) if s != "as" => {
                segs.push(s.clone());
                i += 1;
            }
            Some(Tok::Punct('*')) => {
                segs.push("*".into());
                out.push(Named { segs, in_use: true, binds: None });
                return i + 1;
            }
            Some(Tok::Punct('{')) => {
                i += 1;
                while i < toks.len() && toks[i] != Tok::Punct('}') {
                    let was = i;
                    i = use_tree(toks, i, &segs, out);
                    if toks.get(i) == Some(&Tok::Punct(',')) || i == was {
                        i += 1;
                    }
                }
                return i + 1;
            }
            _ => {
                // `as name`, then `,`, `}` or `;` ends this branch
                let mut binds = segs.last().cloned();
                if is_ident(toks.get(i), "as") {
                    if let Some(Tok::Ident(a)) = toks.get(i + 1) {
                        binds = Some(a.clone());
                    }
                    i += 2;
                }
                if !segs.is_empty() {
                    out.push(Named { segs, in_use: true, binds });
                }
                return i;
            }
        }
    }
}

/// The path that starts at `i` in a body or attribute, if one does there
/// (`a::b`, not a later segment of one, not `$crate`), and the index past it.
fn body_path(toks: &[Tok], i: usize) -> Option<(Named, usize)> {
    let Tok::Ident(s) = &toks[i] else {
        return None;
    };
    if toks.get(i + 1) != Some(&Tok::Sep) {
        return None;
    }
    if i > 0 && matches!(toks[i - 1], Tok::Sep | Tok::Punct('$') | Tok::Punct('.')) {
        return None;
    }
    let mut segs = vec![s.clone()];
    let mut j = i + 1;
    while toks.get(j) == Some(&Tok::Sep) {
        match toks.get(j + 1) {
            Some(Tok::Ident(x)) => {
                segs.push(x.clone());
                j += 2;
            }
            _ => break,
        }
    }
    Some((Named { segs, in_use: false, binds: None }, j))
}

/// Is the attribute body `toks` (inside `#[...]`) a test-only `cfg`?
fn cfg_test(toks: &[Tok]) -> bool {
    is_ident(toks.first(), "cfg")
        && toks.iter().any(|t| is_ident(Some(t), "test"))
        && !toks.iter().any(|t| is_ident(Some(t), "not"))
}

/// Parse one module's tokens: its `mod` children (inline ones recursively,
/// into `tree`), its `use` trees and the paths in its body.
fn parse_module(
    toks: &[Tok],
    path: &ModPath,
    file: &str,
    tree: &mut BTreeMap<ModPath, Module>,
    pending_files: &mut Vec<ModPath>,
) {
    let mut m = Module { file: file.to_string(), ..Default::default() };
    let mut test_only = false;
    let mut i = 0;
    while i < toks.len() {
        match &toks[i] {
            Tok::Punct('#') => {
                let mut j = i + 1;
                if toks.get(j) == Some(&Tok::Punct('!')) {
                    j += 1;
                }
                if toks.get(j) == Some(&Tok::Punct('[')) {
                    let end = close_of(toks, j);
                    let body = &toks[j + 1..end - 1];
                    if cfg_test(body) {
                        test_only = true;
                    }
                    // `#[derive(thiserror::Error)]` names a crate too.
                    let mut k = 0;
                    while k < body.len() {
                        match body_path(body, k) {
                            Some((named, next)) => {
                                m.named.push(named);
                                k = next;
                            }
                            None => k += 1,
                        }
                    }
                    i = end;
                } else {
                    i += 1;
                }
                continue;
            }
            Tok::Ident(s) if s == "pub" => {
                i += 1;
                if toks.get(i) == Some(&Tok::Punct('(')) {
                    i = close_of(toks, i);
                }
                continue;
            }
            Tok::Ident(s) if s == "mod" => {
                if let Some(Tok::Ident(name)) = toks.get(i + 1) {
                    let mut child = path.clone();
                    child.push(name.clone());
                    match toks.get(i + 2) {
                        Some(Tok::Punct(';')) => {
                            if !test_only {
                                m.children.insert(name.clone());
                                pending_files.push(child);
                            }
                            i += 3;
                        }
                        Some(Tok::Punct('{')) => {
                            let end = close_of(toks, i + 2);
                            if !test_only {
                                m.children.insert(name.clone());
                                parse_module(&toks[i + 3..end - 1], &child, file, tree, pending_files);
                            }
                            i = end;
                        }
                        _ => i += 1,
                    }
                    test_only = false;
                    continue;
                }
            }
            Tok::Ident(s) if s == "use" => {
                let mut j = i + 1;
                let mut named = Vec::new();
                while j < toks.len() && toks[j] != Tok::Punct(';') {
                    let was = j;
                    j = use_tree(toks, j, &[], &mut named);
                    if toks.get(j) == Some(&Tok::Punct(',')) || j == was {
                        j += 1;
                    }
                }
                if !test_only {
                    m.named.extend(named);
                }
                test_only = false;
                i = j + 1;
                continue;
            }
            Tok::Ident(_) => {
                if let Some((named, next)) = body_path(toks, i) {
                    m.named.push(named);
                    i = next;
                    test_only = false;
                    continue;
                }
            }
            _ => {}
        }
        test_only = false;
        i += 1;
    }
    tree.insert(path.clone(), m);
}

/// A crate's module tree read from `files` (path relative to its `src`, with
/// `/`, to text), from `lib.rs` down.
fn parse_crate(files: &BTreeMap<String, String>) -> BTreeMap<ModPath, Module> {
    let mut tree = BTreeMap::new();
    let mut pending: Vec<ModPath> = Vec::new();
    let mut todo: Vec<(ModPath, String)> = vec![(vec![], "lib.rs".to_string())];
    while let Some((path, file)) = todo.pop() {
        let Some(text) = files.get(&file) else {
            continue;
        };
        parse_module(&lex(text), &path, &file, &mut tree, &mut pending);
        // `mod x;` in `a/mod.rs` or `lib.rs` is `a/x.rs`; in `a/b.rs` it is `a/b/x.rs`.
        let dir = if file == "lib.rs" {
            String::new()
        } else if let Some(d) = file.strip_suffix("mod.rs") {
            d.to_string()
        } else {
            format!("{}/", file.trim_end_matches(".rs"))
        };
        for child in pending.drain(..) {
            // Children of inline modules of this file sit in that module's directory.
            let rel = &child[path.len()..];
            let stem = format!("{dir}{}", rel.join("/"));
            let f =
                if files.contains_key(&format!("{stem}.rs")) { format!("{stem}.rs") } else { format!("{stem}/mod.rs") };
            todo.push((child, f));
        }
    }
    tree
}

/// Where a named path leads: the absolute path (from the crate root) for a
/// path inside the crate, or `None` for another crate's (or an unknown name).
fn absolute(
    tree: &BTreeMap<ModPath, Module>,
    m: &ModPath,
    n: &Named,
    aliases: &BTreeMap<String, ModPath>,
) -> Option<Vec<String>> {
    let segs = &n.segs;
    let first = segs.first()?.as_str();
    let mut base: Vec<String>;
    let mut rest = &segs[..];
    match first {
        "crate" => {
            base = vec![];
            rest = &segs[1..];
        }
        "self" => {
            base = m.clone();
            rest = &segs[1..];
        }
        "super" => {
            base = m.clone();
            while rest.first().map(String::as_str) == Some("super") {
                base.pop();
                rest = &rest[1..];
            }
        }
        _ if tree.get(m).is_some_and(|x| x.children.contains(first)) => {
            base = m.clone();
        }
        _ if aliases.contains_key(first) => {
            base = aliases[first].clone();
            rest = &segs[1..];
        }
        _ => return None,
    }
    base.extend(rest.iter().filter(|s| *s != "*").cloned());
    Some(base)
}

/// The longest prefix of `abs` that is a module.
fn module_of(tree: &BTreeMap<ModPath, Module>, abs: &[String]) -> ModPath {
    (0..=abs.len()).rev().map(|k| abs[..k].to_vec()).find(|p| tree.contains_key(p)).unwrap_or_default()
}

fn name(p: &ModPath) -> String {
    if p.is_empty() {
        "crate".into()
    } else {
        p.join("::")
    }
}

/// Module -> the modules it imports (itself excluded).
fn edges(tree: &BTreeMap<ModPath, Module>) -> BTreeMap<ModPath, BTreeSet<ModPath>> {
    let mut out = BTreeMap::new();
    for (m, module) in tree {
        // Names a `use` binds to a module (`use super::nav;` then `nav::step`).
        let mut aliases = BTreeMap::new();
        for n in module.named.iter().filter(|n| n.in_use) {
            if let (Some(abs), Some(b)) = (absolute(tree, m, n, &BTreeMap::new()), &n.binds) {
                if tree.contains_key(&abs) {
                    aliases.insert(b.clone(), abs);
                }
            }
        }
        let set: BTreeSet<ModPath> = module
            .named
            .iter()
            .filter_map(|n| absolute(tree, m, n, &aliases))
            .map(|abs| module_of(tree, &abs))
            .filter(|t| t != m)
            .collect();
        out.insert(m.clone(), set);
    }
    out
}

/// Every cycle of the graph as a path `a -> b -> a`: for each edge inside a
/// strongly connected component, the shortest way back; deduplicated.
fn cycles(g: &BTreeMap<ModPath, BTreeSet<ModPath>>) -> Vec<String> {
    let nodes: Vec<&ModPath> = g.keys().collect();
    let ix: BTreeMap<&ModPath, usize> = nodes.iter().enumerate().map(|(i, n)| (*n, i)).collect();
    // Tarjan's strongly connected components.
    struct T<'a> {
        g: &'a BTreeMap<ModPath, BTreeSet<ModPath>>,
        ix: &'a BTreeMap<&'a ModPath, usize>,
        nodes: &'a [&'a ModPath],
        index: Vec<Option<usize>>,
        low: Vec<usize>,
        stack: Vec<usize>,
        on: Vec<bool>,
        next: usize,
        comp: Vec<usize>,
        ncomp: usize,
    }
    fn visit(t: &mut T, v: usize) {
        t.index[v] = Some(t.next);
        t.low[v] = t.next;
        t.next += 1;
        t.stack.push(v);
        t.on[v] = true;
        let succ: Vec<usize> = t.g[t.nodes[v]].iter().filter_map(|w| t.ix.get(w).copied()).collect();
        for w in succ {
            match t.index[w] {
                None => {
                    visit(t, w);
                    t.low[v] = t.low[v].min(t.low[w]);
                }
                Some(iw) if t.on[w] => t.low[v] = t.low[v].min(iw),
                _ => {}
            }
        }
        if Some(t.low[v]) == t.index[v] {
            loop {
                let w = t.stack.pop().expect("on the stack");
                t.on[w] = false;
                t.comp[w] = t.ncomp;
                if w == v {
                    break;
                }
            }
            t.ncomp += 1;
        }
    }
    let k = nodes.len();
    let mut t = T {
        g,
        ix: &ix,
        nodes: &nodes,
        index: vec![None; k],
        low: vec![0; k],
        stack: vec![],
        on: vec![false; k],
        next: 0,
        comp: vec![0; k],
        ncomp: 0,
    };
    for v in 0..k {
        if t.index[v].is_none() {
            visit(&mut t, v);
        }
    }
    let comp = t.comp;
    let mut found = BTreeSet::new();
    for (u, succ) in g {
        let cu = comp[ix[u]];
        for v in succ.iter().filter(|v| ix.get(v).is_some_and(|&i| comp[i] == cu)) {
            // Shortest way from v back to u inside the component.
            let mut prev: BTreeMap<&ModPath, &ModPath> = BTreeMap::new();
            let mut q = VecDeque::from([v]);
            let mut seen = BTreeSet::from([v]);
            while let Some(x) = q.pop_front() {
                if x == u {
                    break;
                }
                for y in g[x].iter().filter(|y| ix.get(y).is_some_and(|&i| comp[i] == cu)) {
                    if seen.insert(y) {
                        prev.insert(y, x);
                        q.push_back(y);
                    }
                }
            }
            let mut back = vec![u];
            let mut x = u;
            while x != v {
                x = prev[x];
                back.push(x);
            }
            back.reverse(); // v .. u
            let mut cyc: Vec<&ModPath> = vec![u];
            cyc.extend(back);
            cyc.pop(); // u again; the loop is u -> v -> .. -> (u)
                       // Rotate to the smallest module so each cycle is written once.
            let start = (0..cyc.len()).min_by_key(|&i| cyc[i]).unwrap_or(0);
            cyc.rotate_left(start);
            let mut s: Vec<String> = cyc.iter().map(|p| name(p)).collect();
            s.push(name(cyc[0]));
            found.insert(s.join(" -> "));
        }
    }
    found.into_iter().collect()
}

const HINT: &str = "hint: move the parent's own items into a child module both can import \
                    (the parent keeps `mod` and `pub use` only; siblings name the child)";

fn read_crate(src: &Path) -> BTreeMap<String, String> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, String>) {
        for e in std::fs::read_dir(dir).expect("read a source directory") {
            let p = e.expect("a directory entry").path();
            if p.is_dir() {
                walk(root, &p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let rel = p.strip_prefix(root).expect("under the root");
                let rel = rel.components().map(|c| c.as_os_str().to_string_lossy()).collect::<Vec<_>>().join("/");
                out.insert(rel, std::fs::read_to_string(&p).expect("read a source file"));
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(src, src, &mut out);
    out
}

fn crate_cycles(files: &BTreeMap<String, String>) -> (usize, Vec<String>) {
    let tree = parse_crate(files);
    (tree.len(), cycles(&edges(&tree)))
}

fn report(label: &str, cyc: &[String]) -> String {
    let mut s = format!("{} import cycle(s) in {label}:\n", cyc.len());
    for c in cyc {
        s += &format!("  {c}\n");
    }
    s + HINT
}

/// What the engine may import from outside itself, each with why. Paths are
/// absolute (`crate::` for this crate); an import passes if it starts with one.
const ENGINE_MAY_IMPORT: &[(&str, &str)] = &[
    ("crate::engine", "its own modules"),
    ("crate::result", "the result it builds"),
    ("station_drivers::imu::Sample", "the samples it is fed"),
    ("station_drivers::imu::status", "Sample's status bits (a channel flagged invalid is dropped)"),
    ("std", "the standard library"),
    ("core", "the standard library"),
    ("nalgebra", "the linear algebra"),
    ("tracing", "its debug log lines"),
    ("serde", "its config and result types derive Serialize/Deserialize"),
    ("serde_json", "the result's free-form `run` object is a serde_json map"),
    ("thiserror", "its error types derive Error"),
];

/// The crates a path may start with (besides `crate`, `self`, `super`): the
/// dependencies in a Cargo.toml, and the standard ones.
fn extern_crates(cargo_toml: &str) -> BTreeSet<String> {
    let mut out: BTreeSet<String> = ["std", "core", "alloc"].iter().map(|s| s.to_string()).collect();
    let mut in_deps = false;
    for line in cargo_toml.lines() {
        let l = line.trim();
        if l.starts_with('[') {
            in_deps = l == "[dependencies]" || l == "[dev-dependencies]";
            continue;
        }
        if in_deps {
            if let Some(name) = l.split(['=', '.', ' ']).next().filter(|s| !s.is_empty() && !s.starts_with('#')) {
                out.insert(name.replace('-', "_"));
            }
        }
    }
    out
}

/// Every import of a module under `engine` that is not on the list, as
/// `module (file): path`.
fn engine_violations(files: &BTreeMap<String, String>, externs: &BTreeSet<String>) -> Vec<String> {
    let tree = parse_crate(files);
    let mut bad = BTreeSet::new();
    for (m, module) in tree.iter().filter(|(m, _)| m.first().map(String::as_str) == Some("engine")) {
        let mut aliases = BTreeMap::new();
        for n in module.named.iter().filter(|n| n.in_use) {
            if let (Some(abs), Some(b)) = (absolute(&tree, m, n, &BTreeMap::new()), &n.binds) {
                if tree.contains_key(&abs) {
                    aliases.insert(b.clone(), abs);
                }
            }
        }
        for n in &module.named {
            let full = match absolute(&tree, m, n, &aliases) {
                // `crate::drivers` is `station_drivers` re-exported.
                Some(abs) if abs.first().map(String::as_str) == Some("drivers") => {
                    format!("station_drivers::{}", abs[1..].join("::"))
                }
                Some(abs) => format!("crate::{}", abs.join("::")),
                None if externs.contains(&n.segs[0]) => n.segs.join("::"),
                // A name the module bound itself (a type, an enum's variants).
                None if !n.in_use => continue,
                None => format!("(unresolved) {}", n.segs.join("::")),
            };
            let ok = ENGINE_MAY_IMPORT.iter().any(|(p, _)| full == *p || full.starts_with(&format!("{p}::")));
            if !ok {
                bad.insert(format!("{} ({}): {full}", name(m), module.file));
            }
        }
    }
    bad.into_iter().collect()
}

fn manifest() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn station_has_no_import_cycle() {
    let (n, cyc) = crate_cycles(&read_crate(&manifest().join("src")));
    println!("station: {n} modules, {} cycle(s)", cyc.len());
    assert!(n > 50, "the module tree was read ({n} modules)");
    assert!(cyc.is_empty(), "{}", report("station (src/)", &cyc));
}

#[test]
fn drivers_have_no_import_cycle() {
    let (n, cyc) = crate_cycles(&read_crate(&manifest().join("drivers/src")));
    println!("station-drivers: {n} modules, {} cycle(s)", cyc.len());
    assert!(n > 15, "the module tree was read ({n} modules)");
    assert!(cyc.is_empty(), "{}", report("station-drivers (drivers/src/)", &cyc));
}

#[test]
fn engine_imports_only_its_own_and_the_listed() {
    let toml = std::fs::read_to_string(manifest().join("Cargo.toml")).expect("read Cargo.toml");
    let bad = engine_violations(&read_crate(&manifest().join("src")), &extern_crates(&toml));
    assert!(
        bad.is_empty(),
        "the engine imports what it may not (allowed: {}):\n  {}",
        ENGINE_MAY_IMPORT.iter().map(|(p, _)| *p).collect::<Vec<_>>().join(", "),
        bad.join("\n  ")
    );
}

// The checker itself, on in-memory crates.

fn fixture(files: &[(&str, &str)]) -> BTreeMap<String, String> {
    files.iter().map(|(p, t)| (p.to_string(), t.to_string())).collect()
}

#[test]
fn a_facade_whose_child_imports_it_back_is_a_cycle() {
    let files = fixture(&[
        ("lib.rs", "pub mod a;"),
        ("a/mod.rs", "mod b;\npub struct T;\npub use b::U;"),
        ("a/b.rs", "use super::T;\npub struct U(T);"),
    ]);
    let (n, cyc) = crate_cycles(&files);
    assert_eq!(n, 3);
    assert_eq!(cyc, vec!["a -> a::b -> a"]);
    let msg = report("fixture", &cyc);
    assert!(msg.contains("a -> a::b -> a") && msg.contains("move the parent's own items"), "{msg}");
}

#[test]
fn the_facade_cut_into_a_child_both_import_is_no_cycle() {
    let files = fixture(&[
        ("lib.rs", "pub mod a;"),
        ("a/mod.rs", "mod b;\nmod types;\npub use b::U;\npub use types::T;"),
        ("a/types.rs", "pub struct T;"),
        ("a/b.rs", "use super::types::T;\npub struct U(T);"),
    ]);
    assert_eq!(crate_cycles(&files), (4, vec![]));
}

#[test]
fn every_kind_of_path_is_an_edge() {
    // super::*, super::super::, crate:: in a body, self::child, a child named in a body,
    // a module bound by `use` and used in a body; each closes a loop of its own.
    let files = fixture(&[
        ("lib.rs", "pub mod a;\npub mod p;\npub mod q;\npub mod r;"),
        ("a.rs", "pub mod b;\npub use self::b::X;\npub struct Y;"),
        ("a/b.rs", "pub mod c;\nuse super::*;\npub struct X;\npub use c::Z;"),
        ("a/b/c.rs", "pub struct Z;\nfn f() -> super::super::Y { super::super::Y }"),
        ("p.rs", "fn f() { let _ = crate::q::Q; }\npub struct P;"),
        ("q.rs", "pub struct Q;\nfn g() -> crate::r::R { r_of() }\nuse crate::r::{self as rr};\nfn h() { rr::R; }"),
        ("r.rs", "pub struct R;\npub use inner::p;\nmod inner { pub fn p() -> crate::p::P { crate::p::P } }"),
    ]);
    let (_, cyc) = crate_cycles(&files);
    assert_eq!(cyc, vec!["a -> a::b -> a", "a -> a::b -> a::b::c -> a", "p -> q -> r -> r::inner -> p"],);
}

#[test]
fn tests_comments_and_strings_are_not_edges() {
    let files = fixture(&[
        ("lib.rs", "pub mod a;"),
        (
            "a/mod.rs",
            "mod b;\npub use b::U;\n// use b::V and super::x in a comment\n\
             #[cfg(test)]\nmod tests;\n#[cfg(test)]\nmod more { use super::b::U; }",
        ),
        ("a/b.rs", "pub struct U;\nconst S: &str = \"super::T\";\nconst R: &str = r#\"crate::a::T\"#;\nconst C: char = '\"';\nfn f<'x>(_: &'x str) {}"),
        ("a/tests.rs", "use super::super::a::b::U;\nuse crate::a::*;"),
    ]);
    assert_eq!(crate_cycles(&files), (3, vec![]));
}

#[test]
fn the_engine_rule_catches_a_foreign_import() {
    let externs: BTreeSet<String> =
        ["std", "nalgebra", "tokio", "station_drivers"].iter().map(|s| s.to_string()).collect();
    let files = fixture(&[
        ("lib.rs", "pub mod engine;\npub mod store;\npub mod result;"),
        ("result.rs", ""),
        ("store.rs", "pub struct Db;"),
        (
            "engine/mod.rs",
            "mod nav;\npub use nav::Nav;\nuse crate::result::R;\nuse nalgebra::Vector3;\n\
             use station_drivers::imu::{Sample, capture::Reader};",
        ),
        ("engine/nav.rs", "use super::super::store::Db;\nfn f() { tokio::spawn(async {}); std::mem::drop(1); }"),
    ]);
    assert_eq!(
        engine_violations(&files, &externs),
        vec![
            "engine (engine/mod.rs): station_drivers::imu::capture::Reader",
            "engine::nav (engine/nav.rs): crate::store::Db",
            "engine::nav (engine/nav.rs): tokio::spawn",
        ]
    );
}
