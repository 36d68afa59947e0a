//! `wmwatch run --ingest-config FILE`: the ingest stage's streams come from a config file (here
//! a GStreamer `videotestsrc` camera at 10 fps, as a real camera would be configured) and the
//! tokenizer encodes them; a file the ingest would refuse is refused before anything starts.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod support;

use std::process::{Command, Output};

use support::{ShmRoot, free_ports};

const CAMERA: &str = r#"
[[streams]]
robot = "cam-0"
pacing = "fast"
[streams.source]
kind = "gstreamer"
pipelines = ["videotestsrc is-live=true pattern=ball ! video/x-raw,framerate=10/1"]
width = 128
height = 128
"#;

fn run(dir: &std::path::Path, args: &[&str]) -> Output {
    let port = free_ports(2);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_wmwatch"));
    cmd.current_dir(dir).env_remove("RUST_LOG").arg("run").args(args);
    cmd.args(["--metrics-port", &port.to_string()]);
    cmd.output().unwrap()
}

#[test]
fn a_camera_from_an_ingest_config_is_encoded_by_the_tokenizer() {
    let dir = tempfile::tempdir().unwrap();
    let _shm = ShmRoot::create(dir.path(), true);
    let file = dir.path().join("camera.toml");
    std::fs::write(&file, CAMERA).unwrap();
    let out = run(dir.path(), &["--ingest-config", file.to_str().unwrap(), "--no-detection", "--seconds", "6"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    // The summary: robot, frames, latents, lost, fps in, fps out.
    let row: Vec<&str> = stdout
        .lines()
        .find(|l| l.starts_with("cam-0 "))
        .unwrap_or_else(|| panic!("no summary row for cam-0:\n{stdout}"))
        .split_whitespace()
        .collect();
    let n = |i: usize| row[i].parse::<f64>().unwrap();
    // 10 fps for about 6 s, less the start-up of the stages.
    assert!(n(1) >= 20.0 && n(2) >= 10.0 && n(3) == 0.0, "{row:?}");
    assert!((n(4) - 10.0).abs() < 1.5, "the camera's rate: {row:?}");
    assert!(stdout.contains("restarts: ingest 0, tokenizer 0"), "{stdout}");
}

#[test]
fn a_bad_ingest_config_is_refused_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("ros2.toml");
    // A ros2 stream without `fps`: no step clock.
    std::fs::write(
        &file,
        concat!(
            "[[streams]]\nrobot = \"arm-0\"\n[streams.source]\nkind = \"ros2\"\nwidth = 64\nheight = 64\n",
            "state = \"/joint_states:position[a,b]\"\naction = \"/cmd:data[0..2]\"\n",
            "action_type = \"std_msgs/msg/Float64MultiArray\"\n[[streams.source.cameras]]\ntopic = \"/cam\"\n",
        ),
    )
    .unwrap();
    let out = run(dir.path(), &["--ingest-config", file.to_str().unwrap(), "--seconds", "5"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    let line = stderr.lines().last().unwrap();
    assert!(line.contains("ros2.toml") && line.contains("streams[0] (robot arm-0): fps"), "{stderr}");
    assert!(!String::from_utf8_lossy(&out.stdout).contains("pid"), "a stage was started");

    let out = run(dir.path(), &["--source", "gstreamer", "--seconds", "5"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("--ingest-config FILE"), "{stderr}");
}
