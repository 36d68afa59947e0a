//! Every relative link and image of the README and of the pages under docs/, deploy/ and
//! models/ names a file that is there: a report removed or moved takes its links with it.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// The Markdown files under `dir`, recursively.
fn markdown_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let path = e.unwrap().path();
        if path.is_dir() {
            markdown_under(&path, out);
        } else if path.extension().is_some_and(|x| x == "md") {
            out.push(path);
        }
    }
}

/// The targets of `[text](target)` and `![alt](target)` in `text`, outside fenced code blocks
/// and inline code.
fn link_targets(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (i, block) in text.split("```").enumerate() {
        if i % 2 == 1 {
            continue; // a fenced code block
        }
        for (j, span) in block.split('`').enumerate() {
            if j % 2 == 1 {
                continue; // inline code
            }
            for part in span.split("](").skip(1) {
                if let Some(end) = part.find([')', ' ']) {
                    out.push(part[..end].to_string());
                }
            }
        }
    }
    out
}

#[test]
fn every_relative_link_of_the_docs_names_a_file_that_is_there() {
    let root = root();
    let mut pages = vec![root.join("README.md")];
    for dir in ["docs", "deploy", "models"] {
        markdown_under(&root.join(dir), &mut pages);
    }
    assert!(pages.len() > 10, "{pages:?}");
    let mut broken = Vec::new();
    for page in &pages {
        for target in link_targets(&std::fs::read_to_string(page).unwrap()) {
            let file = target.split('#').next().unwrap();
            if file.is_empty() || file.contains("://") || file.starts_with("mailto:") {
                continue;
            }
            if !page.parent().unwrap().join(file).exists() {
                broken.push(format!("{}: {target}", page.strip_prefix(&root).unwrap().display()));
            }
        }
    }
    assert!(broken.is_empty(), "links to nothing:\n{}", broken.join("\n"));
}
