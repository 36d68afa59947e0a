//! The `wmwatch` binary: help, bad configs exit with a one-line message and a non-zero code.

use std::process::Command;

fn wmwatch() -> Command {
    Command::new(env!("CARGO_BIN_EXE_wmwatch"))
}

#[test]
fn help_lists_the_subcommands() {
    let out = wmwatch().arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for cmd in ["run", "ingest", "frames"] {
        assert!(text.contains(cmd), "{text}");
    }
}

#[test]
fn bad_config_is_one_line_naming_file_and_field() {
    let dir = std::env::temp_dir().join(format!("wmwatch-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "[[streams]]\nrobot = \"r\"\nfsp = 3\n").unwrap();
    let out = wmwatch().args(["ingest", "--config"]).arg(&path).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    let line = err.lines().find(|l| l.starts_with("wmwatch:")).unwrap_or_else(|| panic!("{err}"));
    assert!(line.contains("bad.toml:3:1") && line.contains("unknown field `fsp`"), "{err}");

    let out = wmwatch().args(["ingest", "--source", "pattern", "--views", "9"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("views = 9 is out of range 1..=8"), "{err}");
}
