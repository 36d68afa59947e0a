//! The committed bundled encoders and test fixtures are exactly what
//! `scripts/make_bundled_encoder.py` writes (run with the `onnx` package of `.local/venv`,
//! which `scripts/setup` installs).

mod common;

use std::process::Command;

#[test]
fn committed_models_equal_the_script_output() {
    let root = common::workspace();
    let python = root.join(".local/venv/bin/python");
    assert!(python.is_file(), "{} is missing: run scripts/setup", python.display());
    let out = std::env::temp_dir().join(format!("wmwatch-encoder-make-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = Command::new(&python)
        .arg(root.join("scripts/make_bundled_encoder.py"))
        .arg("--out")
        .arg(out.join("models"))
        .arg("--fixtures")
        .arg(out.join("fixtures"))
        .stdout(std::process::Stdio::null())
        .status()
        .expect("run scripts/make_bundled_encoder.py");
    assert!(status.success(), "make_bundled_encoder.py failed: {status}");
    let mut compared = 0;
    for (dir, committed) in [("models", root.join("models")), ("fixtures", common::fixture(""))] {
        for entry in std::fs::read_dir(out.join(dir)).unwrap() {
            let made = entry.unwrap().path();
            let name = made.file_name().unwrap();
            let kept = committed.join(name);
            let (made_bytes, kept_bytes) = (std::fs::read(&made).unwrap(), std::fs::read(&kept).unwrap_or_default());
            assert!(
                made_bytes == kept_bytes,
                "{} differs from what the script writes; rerun scripts/make_bundled_encoder.py --fixtures services/encoder/tests/fixtures",
                kept.display()
            );
            compared += 1;
        }
    }
    assert_eq!(compared, 2 + 9, "two encoders and nine fixtures");
    let _ = std::fs::remove_dir_all(out);
}
