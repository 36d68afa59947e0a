//! A stage SIGKILLed under `wmwatch run` leaves its iceoryx2 files behind, and the restarted
//! stage reclaims them before it creates its own: the tokenizer (a frame subscriber and the
//! latent publisher) is killed while the supervisor is stopped, so that nothing can restart it
//! or touch its files; every file of its two nodes, by name, is still there; once the
//! supervisor goes on and the tokenizer is restarted, its log names each dead node it reclaimed
//! and not one file of the dead process is left, and the latents flow again.
//!
//! The run has an iceoryx2 root of its own with iceoryx2's own cleanup of dead nodes off, so
//! that no other process on the host cleans the dead nodes first and what goes, the stage's
//! own reclaim removed.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod support;

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use rustix::process::Signal;
use support::{Running, ShmRoot, free_ports, pid_of};

#[test]
fn a_killed_stages_shared_memory_is_left_until_its_restart_reclaims_it() {
    let dir = tempfile::tempdir().unwrap();
    let shm = ShmRoot::create(dir.path(), false);
    let port = free_ports(2);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_wmwatch"));
    cmd.current_dir(dir.path()).env_remove("RUST_LOG").args([
        "run",
        "--robots",
        "1",
        "--no-detection",
        "--seconds",
        "60",
        "--metrics-port",
        &port.to_string(),
    ]);
    let mut run = Running::start(cmd);
    let (_, start) = run.until("tokenizer pid", Duration::from_secs(60));
    let tokenizer = pid_of(&start, "tokenizer");
    // Latents flow (a per-second line with a nonzero latent rate).
    let flowing = |l: &str| {
        l.contains("pusht-0")
            && l.split("latents").nth(1).and_then(|r| r.split_whitespace().next()).is_some_and(|n| n != "0/s")
    };
    run.until_line("latents flowing", Duration::from_secs(60), flowing);

    // The tokenizer's files, by name.
    let nodes = shm.nodes_of(tokenizer);
    let names: Vec<&str> = nodes.iter().map(|(_, n)| n.as_str()).collect();
    assert_eq!(names.len(), 2, "{nodes:?}");
    for want in ["wmwatch-sub-frames", "wmwatch-tokenizer"] {
        assert!(names.contains(&want), "no node {want}: {nodes:?}");
    }
    let files: Vec<PathBuf> = nodes.iter().flat_map(|(d, _)| shm.files_of_node(d)).collect();
    let has = |suffix: &str| files.iter().any(|f| f.to_string_lossy().ends_with(suffix));
    for suffix in [".details", ".service_tag", ".port_tag", ".node_monitor", ".data", ".connection"] {
        assert!(has(suffix), "no {suffix} among the tokenizer's files: {files:#?}");
    }
    eprintln!("the tokenizer's (pid {tokenizer}) iceoryx2 files:\n{files:#?}");
    // Its ports, by the ids their tags name.
    let ports: Vec<String> = files
        .iter()
        .filter_map(|f| {
            let name = f.file_name()?.to_string_lossy().into_owned();
            Some(name.strip_suffix(".port_tag")?.strip_prefix(&shm.prefix)?.to_string())
        })
        .collect();
    assert_eq!(ports.len(), 2, "{files:#?}");

    // SIGKILL with the supervisor stopped: nothing restarts the tokenizer meanwhile.
    run.signal(Signal::STOP);
    rustix::process::kill_process(rustix::process::Pid::from_raw(tokenizer).unwrap(), Signal::KILL).unwrap();
    let dead = Instant::now();
    while std::fs::read_to_string(format!("/proc/{tokenizer}/stat"))
        .is_ok_and(|s| s.rsplit_once(')').is_some_and(|(_, r)| !r.trim_start().starts_with('Z')))
    {
        assert!(dead.elapsed() < Duration::from_secs(10), "the tokenizer outlived SIGKILL");
        std::thread::sleep(Duration::from_millis(10));
    }
    let missing: Vec<&PathBuf> = files.iter().filter(|f| !f.exists()).collect();
    assert!(missing.is_empty(), "gone before any restart: {missing:#?}");
    run.signal(Signal::CONT);

    let (_, restarted) = run.until("tokenizer restarted (restart 1), pid", Duration::from_secs(10));
    let new = pid_of(&restarted, "pid");
    assert_ne!(new, tokenizer);
    // The new tokenizer reclaims before its first node: once that node exists, it is done.
    let deadline = Instant::now() + Duration::from_secs(60);
    while shm.nodes_of(new).is_empty() {
        assert!(Instant::now() < deadline, "the restarted tokenizer made no node; saw:\n{}", run.seen.join("\n"));
        std::thread::sleep(Duration::from_millis(20));
    }
    // Everything is gone, but for the connections of live publishers (ingest's frames) to the
    // dead subscriber: those are the publisher's, and go when it next sends (10 frames a second).
    let to_dead_subscriber = |f: &PathBuf| {
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        name.ends_with(".connection") && ports.iter().any(|p| name.ends_with(&format!("_{p}.connection")))
    };
    let left: Vec<&PathBuf> = files.iter().filter(|f| f.exists() && !to_dead_subscriber(f)).collect();
    assert!(left.is_empty(), "left after the restart: {left:#?}");
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let left: Vec<&PathBuf> = files.iter().filter(|f| f.exists()).collect();
        if left.is_empty() {
            break;
        }
        assert!(Instant::now() < deadline, "left 10 s after the restart: {left:#?}");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(shm.nodes_of(tokenizer).is_empty());
    // It was the restarted stage that reclaimed them, one log line per node.
    run.drain();
    for (_, name) in &nodes {
        let line = format!("node=\"{name}\" pid={tokenizer}");
        let reclaimed =
            |l: &str| l.contains("reclaimed the shared memory of a dead process's iceoryx2 node") && l.contains(&line);
        if !run.seen.iter().any(|l| reclaimed(l)) {
            run.until_line(&line, Duration::from_secs(5), reclaimed);
        }
    }

    // The latents flow again, and at the end every stage leaves nothing behind.
    run.until_line("latents flowing after the restart", Duration::from_secs(30), flowing);
    run.signal(Signal::TERM);
    assert!(run.wait(Duration::from_secs(30)).success(), "{}", run.seen.join("\n"));
    let nodes_left: Vec<_> =
        std::fs::read_dir(shm.root.join("nodes")).unwrap().flatten().map(|e| e.file_name()).collect();
    assert!(nodes_left.is_empty(), "{nodes_left:?}");
}
