//! No two library source files refer to each other (ARCHITECTURE.md's module layering): every `crate::…`,
//! `super::…`, `self::…` path under src/ (src/bin excluded) — in `use` trees (nested braces, `self`, globs,
//! renames) and inline in code or in doc comments (intra-doc links are references rustdoc resolves) — is resolved
//! to the file that defines the module it names, and a pair of files with an edge each way fails the test.
//!
//! Not counted: ordinary and block comments, string and char literals, and bare child paths (`pub use
//! child::Item` in a parent module re-exporting its own children). Inline `mod name { … }` blocks (tests) are
//! followed, so `use super::*` in a file's `mod tests` names the file itself.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// One reference from a file: where it was written and the path as written.
#[derive(Clone, Debug)]
struct Reference {
    line: usize,
    path: String,
}

/// The module tree and the references between its files.
struct ModuleGraph {
    /// Module path (segments after `crate`) → the file that holds it (inline modules map to their file).
    modules: BTreeMap<Vec<String>, String>,
    /// (from file, to file) → the first reference that makes the edge.
    edges: BTreeMap<(String, String), Reference>,
}

/// The module path of a file relative to src/: `lib.rs` → [], `a/mod.rs` → [a], `a/b.rs` → [a, b].
fn module_path(rel: &str) -> Vec<String> {
    let stem = rel.strip_suffix(".rs").expect("a .rs file");
    let mut segs: Vec<String> = stem.split('/').map(str::to_string).collect();
    if matches!(segs.last().map(String::as_str), Some("mod" | "lib")) {
        segs.pop();
    }
    segs
}

/// `src` with ordinary comments, block comments, strings and char literals blanked (newlines kept, so lines still
/// count), and doc-comment text kept with everything but identifiers and `::` blanked (its braces and quotes
/// cannot disturb the scan).
fn code_and_docs(src: &str) -> String {
    let c: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let blank = |out: &mut String, ch: char| out.push(if ch == '\n' { '\n' } else { ' ' });
    let ident = |ch: char| ch.is_alphanumeric() || ch == '_';
    let mut i = 0;
    while i < c.len() {
        let next = c.get(i + 1).copied();
        if c[i] == '/' && next == Some('/') {
            let doc = (c.get(i + 2) == Some(&'/') && c.get(i + 3) != Some(&'/')) || c.get(i + 2) == Some(&'!');
            while i < c.len() && c[i] != '\n' {
                let keep = doc && (ident(c[i]) || c[i] == ':' || c[i] == '$');
                out.push(if keep { c[i] } else { ' ' });
                i += 1;
            }
        } else if c[i] == '/' && next == Some('*') {
            let mut depth = 0usize;
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    out.push_str("  ");
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    out.push_str("  ");
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    blank(&mut out, c[i]);
                    i += 1;
                }
            }
        } else if c[i] == 'r' && (i == 0 || !ident(c[i - 1]) || c[i - 1] == 'b') && matches!(next, Some('"' | '#')) {
            // A raw string r"…", r#"…"# (also br…); `r#ident` is a raw identifier, left as code.
            let hashes = c[i + 1..].iter().take_while(|&&h| h == '#').count();
            if c.get(i + 1 + hashes) != Some(&'"') {
                out.push(c[i]);
                i += 1;
                continue;
            }
            let close: Vec<char> = std::iter::once('"').chain(std::iter::repeat_n('#', hashes)).collect();
            let mut j = i + 2 + hashes;
            while j < c.len() && c[j..].iter().take(close.len()).ne(close.iter()) {
                j += 1;
            }
            let end = (j + close.len()).min(c.len());
            c[i..end].iter().for_each(|&ch| blank(&mut out, ch));
            i = end;
        } else if c[i] == '"' {
            let mut j = i + 1;
            while j < c.len() && c[j] != '"' {
                j += if c[j] == '\\' { 2 } else { 1 };
            }
            let end = (j + 1).min(c.len());
            c[i..end].iter().for_each(|&ch| blank(&mut out, ch));
            i = end;
        } else if c[i] == '\'' {
            // A char literal ('x', '\n', '\u{7f}') is blanked; a lifetime or label ('a, 'static) stays code.
            let end = if next == Some('\\') {
                c[i + 3..].iter().position(|&ch| ch == '\'').map(|p| i + 4 + p)
            } else if c.get(i + 2) == Some(&'\'') {
                Some(i + 3)
            } else {
                None
            };
            match end {
                Some(end) => {
                    c[i..end].iter().for_each(|&ch| blank(&mut out, ch));
                    i = end;
                }
                None => {
                    out.push(' ');
                    i += 1;
                }
            }
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

/// A token of the blanked source: an identifier (`$crate` included), `::`, or one punctuation character.
#[derive(Clone, Debug, PartialEq)]
struct Token {
    text: String,
    line: usize,
}

fn tokens(code: &str) -> Vec<Token> {
    let c: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    let (mut i, mut line) = (0, 1);
    while i < c.len() {
        let ch = c[i];
        if ch == '\n' {
            line += 1;
            i += 1;
        } else if ch.is_whitespace() {
            i += 1;
        } else if ch.is_alphanumeric() || ch == '_' || ch == '$' {
            let start = i;
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_' || c[i] == '$') {
                i += 1;
            }
            out.push(Token { text: c[start..i].iter().collect(), line });
        } else if ch == ':' && c.get(i + 1) == Some(&':') {
            out.push(Token { text: "::".into(), line });
            i += 2;
        } else {
            out.push(Token { text: ch.to_string(), line });
            i += 1;
        }
    }
    out
}

fn is_path_root(s: &str) -> bool {
    matches!(s, "crate" | "$crate" | "super" | "self")
}

/// Parses the use tree at `toks[i]` under `prefix`, pushing every full path (with the line of its last segment)
/// into `out`; returns the index after the tree.
fn use_tree(toks: &[Token], mut i: usize, prefix: Vec<String>, out: &mut Vec<(Vec<String>, usize)>) -> usize {
    let mut path = prefix;
    let mut line = toks.get(i).map_or(0, |t| t.line);
    while let Some(t) = toks.get(i) {
        match t.text.as_str() {
            "{" => {
                i += 1;
                while toks.get(i).is_some_and(|t| t.text != "}") {
                    i = use_tree(toks, i, path.clone(), out);
                    if toks.get(i).is_some_and(|t| t.text == ",") {
                        i += 1;
                    }
                }
                return i + 1;
            }
            "*" => {
                i += 1;
                break;
            }
            "::" => i += 1,
            s if s.chars().all(|ch| ch.is_alphanumeric() || ch == '_' || ch == '$') && s != "as" => {
                // `self` after the first segment is the prefix itself (`use super::{self, x}`).
                if s != "self" || path.is_empty() {
                    path.push(s.to_string());
                }
                line = t.line;
                i += 1;
                if toks.get(i).is_none_or(|t| t.text != "::") {
                    break;
                }
            }
            _ => break,
        }
    }
    if toks.get(i).is_some_and(|t| t.text == "as") {
        i += 2;
    }
    out.push((path, line));
    i
}

/// Every path starting at `crate`, `$crate`, `super` or `self` in `src`, with the module it is written in
/// (`file_module` plus the inline `mod` blocks around it) and its line; inline modules are added to `inline`.
fn paths_in(
    src: &str,
    file_module: &[String],
    inline: &mut Vec<Vec<String>>,
) -> Vec<(Vec<String>, Vec<String>, usize)> {
    let toks = tokens(&code_and_docs(src));
    let mut found = Vec::new();
    // Inline modules open: (its path, the brace depth inside its body).
    let mut open: Vec<(Vec<String>, usize)> = Vec::new();
    let mut depth = 0usize;
    let current = |open: &[(Vec<String>, usize)]| open.last().map_or(file_module.to_vec(), |(p, _)| p.clone());
    let mut i = 0;
    while i < toks.len() {
        let t = toks[i].text.as_str();
        match t {
            "{" => depth += 1,
            "}" => {
                if open.last().is_some_and(|(_, d)| *d == depth) {
                    open.pop();
                }
                depth = depth.saturating_sub(1);
            }
            "mod" if toks.get(i + 2).is_some_and(|t| t.text == "{") => {
                let mut p = current(&open);
                p.push(toks[i + 1].text.clone());
                inline.push(p.clone());
                open.push((p, depth + 1));
                depth += 1;
                i += 3;
                continue;
            }
            "use" => {
                let mut tree = Vec::new();
                i = use_tree(&toks, i + 1, Vec::new(), &mut tree);
                let here = current(&open);
                for (p, line) in tree {
                    if p.first().is_some_and(|s| is_path_root(s)) {
                        found.push((here.clone(), p, line));
                    }
                }
                continue;
            }
            s if is_path_root(s) && toks.get(i + 1).is_some_and(|t| t.text == "::") => {
                let (line, mut p, mut j) = (toks[i].line, vec![s.to_string()], i + 1);
                while toks.get(j).is_some_and(|t| t.text == "::")
                    && toks.get(j + 1).is_some_and(|t| t.text.chars().all(|ch| ch.is_alphanumeric() || ch == '_'))
                {
                    p.push(toks[j + 1].text.clone());
                    j += 2;
                }
                found.push((current(&open), p, line));
                i = j;
                continue;
            }
            _ => {}
        }
        i += 1;
    }
    found
}

impl ModuleGraph {
    /// Builds the graph from (path relative to src/, source) pairs.
    fn new(files: &[(String, String)]) -> Self {
        let mut modules: BTreeMap<Vec<String>, String> =
            files.iter().map(|(rel, _)| (module_path(rel), rel.clone())).collect();
        let mut found = Vec::new();
        for (rel, src) in files {
            let mut inline = Vec::new();
            let paths = paths_in(src, &module_path(rel), &mut inline);
            for m in inline {
                modules.entry(m).or_insert_with(|| rel.clone());
            }
            found.push((rel, paths));
        }
        let mut edges = BTreeMap::new();
        for (rel, paths) in found {
            for (here, path, line) in paths {
                let Some(target) = resolve(&modules, &here, &path) else { continue };
                if &target != rel {
                    edges.entry((rel.clone(), target)).or_insert(Reference { line, path: path.join("::") });
                }
            }
        }
        ModuleGraph { modules, edges }
    }

    /// Reads every .rs file under `src` except `src/bin`, in sorted order.
    fn from_dir(src: &Path) -> Self {
        fn walk(dir: &Path, root: &Path, out: &mut Vec<(String, String)>) {
            let mut entries: Vec<_> =
                std::fs::read_dir(dir).expect("read src dir").map(|e| e.expect("dir entry").path()).collect();
            entries.sort();
            for p in entries {
                let rel = p.strip_prefix(root).expect("under src").to_string_lossy().replace('\\', "/");
                if p.is_dir() && rel != "bin" {
                    walk(&p, root, out);
                } else if p.extension().is_some_and(|x| x == "rs") {
                    out.push((rel, std::fs::read_to_string(&p).expect("read source")));
                }
            }
        }
        let mut files = Vec::new();
        walk(src, src, &mut files);
        Self::new(&files)
    }

    fn has_edge(&self, from: &str, to: &str) -> bool {
        self.edges.contains_key(&(from.to_string(), to.to_string()))
    }

    /// Every pair of files that refer to each other, as "a:LINE `path` <-> b:LINE `path`" lines.
    fn mutual(&self) -> Vec<String> {
        let mut out = Vec::new();
        for ((a, b), ab) in &self.edges {
            if a < b {
                if let Some(ba) = self.edges.get(&(b.clone(), a.clone())) {
                    out.push(format!("src/{a}:{} `{}` <-> src/{b}:{} `{}`", ab.line, ab.path, ba.line, ba.path));
                }
            }
        }
        out
    }
}

/// The file of the longest module prefix of `path` written in module `here`; None for a `super` above the root.
fn resolve(modules: &BTreeMap<Vec<String>, String>, here: &[String], path: &[String]) -> Option<String> {
    let mut base: Vec<String> = here.to_vec();
    let mut rest = path;
    match path.first().map(String::as_str) {
        Some("crate" | "$crate") => {
            base.clear();
            rest = &path[1..];
        }
        Some("self") => rest = &path[1..],
        Some("super") => {
            while rest.first().is_some_and(|s| s == "super") {
                base.pop()?;
                rest = &rest[1..];
            }
        }
        _ => return None,
    }
    let mut best = modules.get(&base).cloned();
    for s in rest {
        base.push(s.clone());
        match modules.get(&base) {
            Some(f) => best = Some(f.clone()),
            None => break,
        }
    }
    best
}

/// A hand-made crate whose edges are known: nested braces, `self` in braces, renames, globs, `super` chains,
/// inline paths, doc links, and everything that must not count (comments, strings, chars, inline `mod tests`).
fn toy_crate() -> Vec<(String, String)> {
    let f = |p: &str, s: &str| (p.to_string(), s.to_string());
    vec![
        f("lib.rs", "pub mod a;\npub mod b;\npub mod c;\n"),
        f(
            "a/mod.rs",
            "mod inner;\nuse crate::b::{x::{self, Y as Why}, Z};\n// crate::c::Q in a comment\n\
             const S: &str = \"super::c::R {\";\nconst C: char = '{';\nconst E: char = '\\'';\nfn f<'a>(v: &'a u8) -> &'a u8 { v }\n\
             #[cfg(test)]\nmod tests {\n    use super::*;\n    use super::inner::T;\n}\n",
        ),
        f("a/inner.rs", "/// Calls [`crate::b::x::g`].\npub fn h() { crate::b::x::g() }\npub struct T;\n"),
        f("b/mod.rs", "pub mod x;\npub struct Z;\n"),
        f("b/x.rs", "use super::super::a::inner::T;\npub fn g() {}\npub struct Y;\n"),
        f("c.rs", "/* crate::a::inner::h() /* nested */ still a comment */\nuse self::{};\npub struct Q;\n"),
    ]
}

#[test]
fn resolver_finds_the_known_edges_of_a_toy_crate() {
    let g = ModuleGraph::new(&toy_crate());
    let got: BTreeSet<(String, String)> = g.edges.keys().cloned().collect();
    let want: BTreeSet<(String, String)> = [
        ("a/mod.rs", "b/x.rs"),     // crate::b::x::{self, Y}
        ("a/mod.rs", "b/mod.rs"),   // crate::b::Z
        ("a/mod.rs", "a/inner.rs"), // super::inner::T inside `mod tests` (the file's own child)
        ("a/inner.rs", "b/x.rs"),   // the doc link and the inline call
        ("b/x.rs", "a/inner.rs"),   // super::super::a::inner::T
    ]
    .iter()
    .map(|(a, b)| (a.to_string(), b.to_string()))
    .collect();
    assert_eq!(got, want, "edges of the toy crate");
    assert_eq!(g.modules.get(&vec!["a".to_string(), "tests".to_string()]).map(String::as_str), Some("a/mod.rs"));
    let mutual = g.mutual();
    assert_eq!(mutual.len(), 1, "{mutual:?}");
    assert!(mutual[0].starts_with("src/a/inner.rs:1 `crate::b::x::g` <-> src/b/x.rs:1"), "{}", mutual[0]);
}

#[test]
fn resolver_finds_known_edges_of_the_crate() {
    let g = ModuleGraph::from_dir(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    assert!(g.modules.len() > 50, "only {} modules found under src/", g.modules.len());
    assert!(g.edges.len() > 200, "only {} edges found under src/", g.edges.len());
    for (from, to, how) in [
        ("render/depth.rs", "render/common.rs", "use super::common::{…} (braces)"),
        ("train/trainer.rs", "train/checkpoint.rs", "use super::checkpoint;"),
        ("nets/backend.rs", "nets/weights.rs", "inline super::weights::member_paths(…)"),
        ("nets/torch_ckpt.rs", "nets/state_dict.rs", "use super::state_dict::{…}"),
    ] {
        assert!(g.has_edge(from, to), "src/{from} → src/{to} ({how}) not found");
    }
    assert!(!g.has_edge("render/mesh.rs", "render/depth.rs"), "render/mesh.rs must not refer to render/depth.rs");
}

#[test]
fn no_two_source_files_refer_to_each_other() {
    let g = ModuleGraph::from_dir(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    let mutual = g.mutual();
    assert!(
        mutual.is_empty(),
        "{} pairs of files refer to each other (move what both need into a lower module):\n{}",
        mutual.len(),
        mutual.join("\n")
    );
}
