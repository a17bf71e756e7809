//! No function over [`MAX_LINES`] lines in the library code of moc-api, moc-plugins, envs and
//! moc-host (unit-test modules excluded), read from the sources: a function is counted from its
//! `fn` line to its closing brace. The ones still longer are listed in [`KNOWN_LONG`] (each
//! owned by work in flight); a listed function that got short fails too, so the list only
//! shrinks.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The longest a function may be, in lines (signature and closing brace included).
const MAX_LINES: usize = 100;

/// Functions still over [`MAX_LINES`]: `(file, function)`.
const KNOWN_LONG: &[(&str, &str)] = &[];

const CRATES: &[&str] = &["moc-api/src", "moc-plugins/src", "envs/src", "moc-host/src"];

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The library sources under `dir`: every `.rs` file but the unit-test files (`tests.rs`,
/// `proptests.rs`, declared under `#[cfg(test)]`).
fn library_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("a source dir") {
        let path = entry.expect("a dir entry").path();
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        if path.is_dir() {
            library_files(&path, out);
        } else if name.ends_with(".rs") && name != "tests.rs" && name != "proptests.rs" {
            out.push(path);
        }
    }
}

/// `text` with comments, string and char literals blanked to spaces (newlines kept), so that
/// braces are code braces and lines keep their numbers.
fn code_only(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let blank = |out: &mut String, ch: char| out.push(if ch == '\n' { '\n' } else { ' ' });
    let mut i = 0;
    while i < c.len() {
        let next = c.get(i + 1).copied();
        if c[i] == '/' && next == Some('/') {
            while i < c.len() && c[i] != '\n' {
                blank(&mut out, c[i]);
                i += 1;
            }
        } else if c[i] == '/' && next == Some('*') {
            let mut depth = 0;
            loop {
                if i >= c.len() {
                    break;
                }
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
        } else if c[i] == 'r' && (next == Some('"') || next == Some('#')) && is_raw_start(&c, i) {
            let hashes = c[i + 1..].iter().take_while(|&&h| h == '#').count();
            let close: String = std::iter::once('"')
                .chain((0..hashes).map(|_| '#'))
                .collect();
            let start = i + 2 + hashes;
            let rest: String = c[start..].iter().collect();
            let len = rest.find(&close).map_or(rest.len(), |at| at + close.len());
            let end = start + rest[..len].chars().count();
            for &ch in &c[i..end.min(c.len())] {
                blank(&mut out, ch);
            }
            i = end;
        } else if c[i] == '"' {
            blank(&mut out, c[i]);
            i += 1;
            while i < c.len() && c[i] != '"' {
                if c[i] == '\\' {
                    blank(&mut out, c[i]);
                    i += 1;
                }
                if i < c.len() {
                    blank(&mut out, c[i]);
                    i += 1;
                }
            }
            if i < c.len() {
                blank(&mut out, c[i]);
                i += 1;
            }
        } else if c[i] == '\'' {
            // A char literal ('x', '\n', '\u{7b}') or a lifetime ('a).
            let len = if next == Some('\\') {
                c[i + 2..].iter().position(|&ch| ch == '\'').map(|p| p + 3)
            } else if c.get(i + 2) == Some(&'\'') {
                Some(3)
            } else {
                None
            };
            match len {
                Some(n) => {
                    for &ch in &c[i..(i + n).min(c.len())] {
                        blank(&mut out, ch);
                    }
                    i += n;
                }
                None => {
                    out.push(c[i]);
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

/// Whether `r` at `i` starts a raw string (`r"`, `r#"`), not an identifier ending in `r`.
fn is_raw_start(c: &[char], i: usize) -> bool {
    let after_ident = i > 0 && (c[i - 1].is_alphanumeric() || c[i - 1] == '_');
    let hashes = c[i + 1..].iter().take_while(|&&h| h == '#').count();
    !after_ident && c.get(i + 1 + hashes) == Some(&'"')
}

/// The name of the function a code line declares (`pub(crate) async fn name<...>(`), if any.
fn fn_name(line: &str) -> Option<String> {
    let mut words = line.split_whitespace().peekable();
    while let Some(w) = words.next() {
        if w == "fn" {
            let name: String = words
                .peek()?
                .chars()
                .take_while(|ch| ch.is_alphanumeric() || *ch == '_')
                .collect();
            return (!name.is_empty()).then_some(name);
        }
        let qualifier = w.starts_with("pub")
            || ["const", "async", "unsafe", "extern", "\"C\"", "default"].contains(&w);
        if !qualifier {
            return None;
        }
    }
    None
}

/// Every function of `text` before its `#[cfg(test)]` module: name -> lines (the longest of
/// that name in the file).
fn function_lengths(text: &str) -> BTreeMap<String, usize> {
    let library = text.split("#[cfg(test)]").next().unwrap_or(text);
    let code = code_only(library);
    let lines: Vec<&str> = code.lines().collect();
    let mut out = BTreeMap::new();
    for (start, line) in lines.iter().enumerate() {
        let Some(name) = fn_name(line) else { continue };
        let mut depth = 0usize;
        let mut opened = false;
        let mut end = None;
        'scan: for (k, l) in lines.iter().enumerate().skip(start) {
            for ch in l.chars() {
                match ch {
                    ';' if !opened => break 'scan, // a declaration without a body
                    '{' => {
                        depth += 1;
                        opened = true;
                    }
                    '}' if opened => {
                        depth -= 1;
                        if depth == 0 {
                            end = Some(k);
                            break 'scan;
                        }
                    }
                    _ => {}
                }
            }
        }
        if let Some(end) = end {
            let len = end - start + 1;
            let longest = out.entry(name).or_insert(0);
            *longest = (*longest).max(len);
        }
    }
    out
}

/// Every `(file, function)` over [`MAX_LINES`], with its length.
fn long_functions() -> BTreeMap<(String, String), usize> {
    let mut out = BTreeMap::new();
    for dir in CRATES {
        let mut files = vec![];
        library_files(&workspace().join(dir), &mut files);
        for file in files {
            let text = std::fs::read_to_string(&file).expect("a source file");
            let rel = file.strip_prefix(workspace()).unwrap_or(&file);
            for (name, len) in function_lengths(&text) {
                if len > MAX_LINES {
                    out.insert((rel.to_string_lossy().into_owned(), name), len);
                }
            }
        }
    }
    out
}

#[test]
fn no_function_is_over_100_lines_but_the_known_ones() {
    let found = long_functions();
    let new: Vec<String> = found
        .iter()
        .filter(|((f, n), _)| !KNOWN_LONG.contains(&(f.as_str(), n.as_str())))
        .map(|((f, n), len)| format!("{f}: {n} ({len} lines)"))
        .collect();
    assert!(
        new.is_empty(),
        "functions over {MAX_LINES} lines (split them): {new:#?}"
    );
    let gone: Vec<_> = KNOWN_LONG
        .iter()
        .filter(|(f, n)| !found.contains_key(&(f.to_string(), n.to_string())))
        .collect();
    assert!(
        gone.is_empty(),
        "these are {MAX_LINES} lines or shorter now, take them off KNOWN_LONG: {gone:?}"
    );
}

/// The counter reads through strings, chars, comments and lifetimes, skips bodiless
/// declarations and test modules.
#[test]
fn the_counter_sees_bodies_not_braces_in_literals() {
    let text = "pub(crate) fn a<'x>(s: &'x str) -> char {\n    let _ = \"}}\";\n    // }\n    \
                let _ = r#\"{\"#;\n    '}'\n}\nfn decl();\nasync fn b() {\n    if x { y }\n}\n\
                #[cfg(test)]\nfn in_tests() {\n}\n";
    let got = function_lengths(text);
    let want = BTreeMap::from([("a".to_string(), 6), ("b".to_string(), 3)]);
    assert_eq!(got, want);
    let long = format!("fn long() {{\n{}}}\n", "    x;\n".repeat(MAX_LINES - 1));
    assert_eq!(function_lengths(&long)["long"], MAX_LINES + 1);
}
