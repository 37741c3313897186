//! Every relative link and image in the repository's Markdown points at a
//! file or folder the repository holds.
//!
//! The Markdown files are those git tracks or would track (`git ls-files
//! --cached --others --exclude-standard`), or, where git or its metadata
//! is missing (an exported tree), every `*.md` under the root outside
//! `target/` and hidden folders. Links are found by plain
//! string scanning: inline links and images (`[text](path)`,
//! `[text](path#anchor)`, `![alt](path "title")`, `<path>` in the
//! parentheses) and reference definitions (`[label]: path`), outside fenced
//! code blocks and inline code spans. URLs with a scheme (`https:`,
//! `mailto:`, …) and pure `#anchor` links are not checked; a path is taken
//! relative to the file it is in, or to the repository root when it starts
//! with `/`.

use std::path::{Path, PathBuf};

/// One link found in a Markdown text: its 1-based line and its target as
/// written (anchor and title removed).
#[derive(Debug, PartialEq)]
struct Link {
    line: usize,
    target: String,
}

/// The relative links of a Markdown text (see the module's doc for which).
fn relative_links(text: &str) -> Vec<Link> {
    let mut links = Vec::new();
    let mut fence: Option<String> = None;
    for (i, raw) in text.lines().enumerate() {
        let trimmed = raw.trim_start();
        if let Some(marker) = &fence {
            if trimmed.starts_with(marker.as_str()) {
                fence = None;
            }
            continue;
        }
        if let Some(c) = trimmed.chars().next().filter(|&c| c == '`' || c == '~') {
            let run = trimmed.chars().take_while(|&x| x == c).count();
            if run >= 3 {
                fence = Some(c.to_string().repeat(run));
                continue;
            }
        }
        let line = strip_code_spans(raw);
        let mut targets = inline_targets(&line);
        if let Some(t) = reference_definition(&line) {
            targets.push(t);
        }
        for target in targets {
            if let Some(path) = relative_path(&target) {
                links.push(Link {
                    line: i + 1,
                    target: path,
                });
            }
        }
    }
    links
}

/// The line with every inline code span (`` `…` ``, any number of
/// backticks) blanked out, so that code such as `` `a[i](x)` `` is not
/// read as a link.
fn strip_code_spans(line: &str) -> String {
    let chars: Vec<char> = line.chars().collect();
    let mut out = String::with_capacity(line.len());
    let mut i = 0;
    while i < chars.len() {
        if chars[i] != '`' {
            out.push(chars[i]);
            i += 1;
            continue;
        }
        let run = chars[i..].iter().take_while(|&&c| c == '`').count();
        // Find the closing run of the same length.
        let mut j = i + run;
        let mut close = None;
        while j < chars.len() {
            if chars[j] == '`' {
                let r = chars[j..].iter().take_while(|&&c| c == '`').count();
                if r == run {
                    close = Some(j);
                    break;
                }
                j += r;
            } else {
                j += 1;
            }
        }
        match close {
            Some(j) => {
                out.push(' ');
                i = j + run;
            }
            None => {
                // An unmatched backtick run is literal text.
                out.extend(&chars[i..i + run]);
                i += run;
            }
        }
    }
    out
}

/// The targets of the inline links and images of one line: what stands in
/// the parentheses after `](`, without a `<…>` wrapper or a title.
fn inline_targets(line: &str) -> Vec<String> {
    let mut targets = Vec::new();
    let mut rest = line;
    while let Some(pos) = rest.find("](") {
        let after = &rest[pos + 2..];
        let (target, used) = if let Some(inner) = after.strip_prefix('<') {
            match inner.find('>') {
                Some(end) => (inner[..end].to_string(), end + 2),
                None => (String::new(), 1),
            }
        } else {
            // Up to the parenthesis that closes this one, or a space
            // (a title follows).
            let mut depth = 0usize;
            let mut end = after.len();
            for (k, c) in after.char_indices() {
                match c {
                    '(' => depth += 1,
                    ')' if depth == 0 => {
                        end = k;
                        break;
                    }
                    ')' => depth -= 1,
                    c if c.is_whitespace() => {
                        end = k;
                        break;
                    }
                    _ => {}
                }
            }
            (after[..end].to_string(), end.max(1))
        };
        if !target.is_empty() {
            targets.push(target);
        }
        rest = &after[used.min(after.len())..];
    }
    targets
}

/// The target of a reference definition `[label]: target`, if the line is
/// one.
fn reference_definition(line: &str) -> Option<String> {
    let t = line.trim_start();
    if line.len() - t.len() > 3 {
        return None;
    }
    let t = t.strip_prefix('[')?;
    let close = t.find("]:")?;
    if close == 0 || t[..close].contains('[') {
        return None;
    }
    let target = t[close + 2..].split_whitespace().next()?;
    let target = target
        .strip_prefix('<')
        .and_then(|s| s.strip_suffix('>'))
        .unwrap_or(target);
    Some(target.to_string())
}

/// The path part of a link target, or `None` for a URL with a scheme or a
/// pure anchor.
fn relative_path(target: &str) -> Option<String> {
    if target.starts_with('#') {
        return None;
    }
    if let Some(colon) = target.find(':') {
        let scheme = &target[..colon];
        if !scheme.is_empty()
            && scheme
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "+-.".contains(c))
            && !scheme.contains('/')
        {
            return None;
        }
    }
    let path = target.split(['#', '?']).next().unwrap_or("");
    if path.is_empty() {
        return None;
    }
    Some(path.replace("%20", " "))
}

/// The repository's Markdown files, relative to `root`.
fn markdown_files(root: &Path) -> Vec<PathBuf> {
    let tracked = std::process::Command::new("git")
        .args([
            "ls-files",
            "-z",
            "--cached",
            "--others",
            "--exclude-standard",
            "--",
            "*.md",
        ])
        .current_dir(root)
        .output()
        .ok()
        .filter(|o| o.status.success() && !o.stdout.is_empty());
    if let Some(out) = tracked {
        return out
            .stdout
            .split(|&b| b == 0)
            .filter(|p| !p.is_empty())
            .map(|p| PathBuf::from(String::from_utf8_lossy(p).into_owned()))
            .filter(|p| !p.starts_with("target") && root.join(p).is_file())
            .collect();
    }
    let mut files = Vec::new();
    let mut stack = vec![PathBuf::new()];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(root.join(&dir)) else {
            continue;
        };
        for entry in entries.flatten() {
            let name = entry.file_name();
            let name = name.to_string_lossy();
            let rel = dir.join(&*name);
            let Ok(kind) = entry.file_type() else {
                continue;
            };
            if kind.is_dir() {
                let hidden = name.starts_with('.');
                let build_output = dir.as_os_str().is_empty() && name == "target";
                if !hidden && !build_output {
                    stack.push(rel);
                }
            } else if name.ends_with(".md") {
                files.push(rel);
            }
        }
    }
    files.sort();
    files
}

/// Every broken relative link of the Markdown file `file` (relative to
/// `root`) with its text `text`, as `file:line: target`.
fn broken_links(root: &Path, file: &Path, text: &str) -> Vec<String> {
    let dir = file.parent().unwrap_or(Path::new(""));
    relative_links(text)
        .into_iter()
        .filter(|link| {
            let within = match link.target.strip_prefix('/') {
                Some(from_root) => PathBuf::from(from_root),
                None => dir.join(&link.target),
            };
            !root.join(lexical(&within)).exists()
        })
        .map(|link| format!("{}:{}: {}", file.display(), link.line, link.target))
        .collect()
}

/// `path` with `.` and `..` resolved by its text alone (as a browser does
/// with a URL), so that `a/missing/../b.md` is `a/b.md`.
fn lexical(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for part in path.components() {
        match part {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                out.pop();
            }
            other => out.push(other),
        }
    }
    out
}

#[test]
fn every_relative_link_resolves() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let files = markdown_files(root);
    assert!(
        files.iter().any(|f| f == Path::new("README.md")),
        "no README.md among the Markdown files found: {files:?}"
    );
    let mut broken = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(root.join(file))
            .unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        broken.extend(broken_links(root, file, &text));
    }
    assert!(
        broken.is_empty(),
        "links to files that do not exist:\n{}",
        broken.join("\n")
    );
}

#[test]
fn finds_links_and_images_and_skips_the_rest() {
    let md = "\
# Title
See [the runtime](docs/runtime.md#checks) and ![a plot](figures/a.png \"title\").
A URL [x](https://example.org/y.md), a mail [m](mailto:a@b.c), an [anchor](#title).
Code `a[i](x)` is not a link, nor is ``b[j](y)``.
```sh
[inside](a/fence.md)
```
[ref]: ./notes/NOTES.md
Nested [p](dir/a(b).md) and <[w](<with space.md>)>.
";
    let links = relative_links(md);
    let got: Vec<(usize, &str)> = links.iter().map(|l| (l.line, l.target.as_str())).collect();
    assert_eq!(
        got,
        vec![
            (2, "docs/runtime.md"),
            (2, "figures/a.png"),
            (8, "./notes/NOTES.md"),
            (9, "dir/a(b).md"),
            (9, "with space.md"),
        ]
    );
}

#[test]
fn a_broken_link_is_named_with_its_file_and_line() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let md = "\
[fine](../../README.md) and [folder](../../src) from docs/sub/,
[also fine](/Cargo.toml)

[missing](no/such/file.md#part) ![gone](missing.png)
";
    let broken = broken_links(root, Path::new("docs/sub/x.md"), md);
    assert_eq!(
        broken,
        vec![
            "docs/sub/x.md:4: no/such/file.md",
            "docs/sub/x.md:4: missing.png"
        ]
    );
}
