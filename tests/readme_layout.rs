//! The README's layout section names every crate of the workspace where it lives: each folder
//! with a Cargo.toml under `services/`, `crates/<group>/` and the top-level members appears in
//! the layout block, and the block names no crate folder that is gone.

use std::path::Path;

/// The layout block: the fenced block that starts with the workspace's Cargo.toml.
fn layout_block(readme: &str) -> Vec<String> {
    let start = readme.find("```\nCargo.toml").expect("README has a layout block starting with Cargo.toml");
    let block = &readme[start + 4..];
    let end = block.find("```").expect("the layout block ends");
    block[..end].lines().map(|l| l.split_whitespace().next().unwrap_or("").trim_end_matches('/').to_string()).collect()
}

/// Folders under `dir` (relative to the root) with a Cargo.toml.
fn crate_dirs(root: &Path, dir: &str) -> Vec<String> {
    let mut out: Vec<String> = std::fs::read_dir(root.join(dir))
        .unwrap_or_else(|e| panic!("{dir}: {e}"))
        .filter_map(Result::ok)
        .filter(|e| e.path().join("Cargo.toml").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    out.sort();
    out
}

#[test]
fn the_readme_layout_names_every_crate_folder() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ is in the repository");
    let readme = std::fs::read_to_string(root.join("README.md")).expect("README.md");
    let names = layout_block(&readme);
    let mut want: Vec<String> = crate_dirs(root, "services");
    assert_eq!(want, ["alerter", "ingest", "recorder", "scorer", "tokenizer"], "services/ holds the five services");
    for group in crate_dirs_any(root, "crates") {
        want.extend(crate_dirs(root, &format!("crates/{group}")).into_iter().map(|c| format!("{group}/{c}")));
    }
    want.extend(["proto", "cli", "benches", "tests"].map(String::from));
    for w in &want {
        assert!(names.contains(w), "README layout lacks {w} (it has {names:?})");
    }
    // Every `group/name` line in the block is a crate that exists.
    for n in names.iter().filter(|n| n.matches('/').count() == 1 && !n.contains('.')) {
        assert!(
            root.join("crates").join(n).join("Cargo.toml").is_file(),
            "README layout names crates/{n}, which is gone"
        );
    }
}

/// Every folder under `dir`.
fn crate_dirs_any(root: &Path, dir: &str) -> Vec<String> {
    let mut out: Vec<String> = std::fs::read_dir(root.join(dir))
        .unwrap_or_else(|e| panic!("{dir}: {e}"))
        .filter_map(Result::ok)
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    out.sort();
    out
}
