//! What a SIGKILLed process leaves in iceoryx2's files, and `reclaim_dead_nodes` removing it:
//! a whole dead node (its directory, monitor, data segment), and the two states iceoryx2's own
//! cleanup never removes, made from a killed node the way `wmwatch run` killed at start left
//! them: a node directory with its details file alone (no monitor), and a dead node with a tag
//! it was writing when it died.
//!
//! Each test has its own iceoryx2 root and file prefix, so that no other process (another test,
//! a stage on this host) creates a node there and reclaims the dead node first.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, SystemTime};

use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use wmwatch_shm::reclaim::{Left, reclaim_dead_nodes_with};

/// An iceoryx2 config of its own: root `<dir>/`, files prefixed `<prefix>`.
fn config(dir: &Path, prefix: &str) -> Config {
    let mut c = Config::default();
    c.global.set_root_path(&SemanticString::new(format!("{}/", dir.display()).as_bytes()).unwrap());
    c.global.prefix = SemanticString::new(prefix.as_bytes()).unwrap();
    // iceoryx2's own cleanup off: what goes, `reclaim_dead_nodes` removed.
    c.global.node.cleanup_dead_nodes_on_creation = false;
    c.global.node.cleanup_dead_nodes_on_destruction = false;
    c.global.service.cleanup_dead_nodes_on_open = false;
    c
}

/// Runs only as the child of the tests below: creates a node (and, asked to, a publisher) under
/// the given root and prefix, says so, and waits to be killed.
#[test]
fn child_node() {
    let Ok(root) = std::env::var("WMWATCH_RECLAIM_ROOT") else { return };
    let prefix = std::env::var("WMWATCH_RECLAIM_PREFIX").unwrap();
    let cfg = config(Path::new(&root), &prefix);
    wmwatch_shm::quiet_iceoryx2();
    let node = NodeBuilder::new()
        .name(&"reclaim-child".try_into().unwrap())
        .config(&cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let mut _ports = None;
    if std::env::var_os("WMWATCH_RECLAIM_PUBLISHER").is_some() {
        let name: ServiceName = "wmwatch/reclaim/test".try_into().unwrap();
        let service = node.service_builder(&name).publish_subscribe::<u64>().open_or_create().unwrap();
        let publisher = service.publisher_builder().create().unwrap();
        _ports = Some((service, publisher));
    }
    println!("ready pid {}", std::process::id());
    std::thread::sleep(Duration::from_secs(120));
}

/// A child with a node under `dir`/`prefix`, SIGKILLed once it is up; returns its pid.
fn killed_child(dir: &Path, prefix: &str, publisher: bool) -> i32 {
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args(["--exact", "child_node", "--nocapture", "--test-threads", "1"])
        .env("WMWATCH_RECLAIM_ROOT", dir)
        .env("WMWATCH_RECLAIM_PREFIX", prefix)
        .stdout(Stdio::piped())
        .stderr(Stdio::null());
    if publisher {
        cmd.env("WMWATCH_RECLAIM_PUBLISHER", "1");
    }
    let mut child = cmd.spawn().unwrap();
    let out = BufReader::new(child.stdout.take().unwrap());
    let ready = out.lines().map_while(Result::ok).find(|l| l.contains("ready pid")).expect("the child never got ready");
    let pid: i32 = ready.rsplit(' ').next().unwrap().parse().unwrap();
    child.kill().unwrap(); // SIGKILL: no destructor runs
    child.wait().unwrap();
    pid
}

/// The node directories (under `<root>/nodes/`) whose details name process `pid`.
fn node_dirs_of(root: &Path, prefix: &str, pid: i32) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(root.join("nodes")).unwrap().flatten() {
        let details = e.path().join(format!("{prefix}node.details"));
        if let Ok(text) = std::fs::read_to_string(details)
            && text.lines().any(|l| l.replace(' ', "") == format!("process={pid}"))
        {
            out.push(e.path());
        }
    }
    out
}

/// Every file of ours in /dev/shm (POSIX shared memory is flat: the prefix tells ours apart).
fn shm_files(prefix: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect();
    v.sort();
    v
}

/// The monitor files of node `id`.
fn monitor_files(root: &Path, prefix: &str, id: &str) -> Vec<PathBuf> {
    ["", "_context", "_owner_lock"]
        .iter()
        .map(|s| root.join("nodes").join(format!("{prefix}{id}.node_monitor{s}")))
        .collect()
}

/// iceoryx2 lets one thread of a process clean up dead nodes at a time (another gets
/// `AnotherInstanceIsCleaningUpTheNode`): the tests that clean take turns.
fn one_cleanup_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static TURN: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TURN.lock().unwrap_or_else(|p| p.into_inner())
}

/// A file prefix of the test's own; its files in /dev/shm go when it is dropped (iceoryx2 keeps
/// a global segment per prefix).
struct Prefix(String);

impl Drop for Prefix {
    fn drop(&mut self) {
        for e in std::fs::read_dir("/dev/shm").unwrap().flatten() {
            if e.file_name().to_string_lossy().starts_with(&self.0) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

fn unique_prefix(tag: &str) -> Prefix {
    Prefix(format!("wmr{tag}{}x{}_", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000))
}

#[test]
fn a_killed_publishers_node_is_left_whole_and_reclaimed() {
    let _one = one_cleanup_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let prefix_files = unique_prefix("d");
    let prefix = prefix_files.0.clone();
    let cfg = config(dir.path(), &prefix);
    let pid = killed_child(dir.path(), &prefix, true);

    // What the SIGKILL left, by name: the node's directory with its details and tags, its
    // monitor, and in /dev/shm the publisher's data segment (named after its port id).
    let dirs = node_dirs_of(dir.path(), &prefix, pid);
    assert_eq!(dirs.len(), 1, "{dirs:?}");
    let id = dirs[0].file_name().unwrap().to_string_lossy().into_owned();
    let mut tags: Vec<String> =
        std::fs::read_dir(&dirs[0]).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    tags.sort();
    assert!(tags.iter().any(|t| t.ends_with(".service_tag")), "{tags:?}");
    let port = tags.iter().find_map(|t| t.strip_suffix(".port_tag")?.strip_prefix(&prefix)).unwrap().to_string();
    let monitors = monitor_files(dir.path(), &prefix, &id);
    assert!(monitors.iter().all(|m| m.exists()), "{monitors:?}");
    let segments = shm_files(&prefix);
    assert!(
        segments.iter().any(|f| f.ends_with(&format!("_{port}.data"))),
        "no data segment of port {port}: {segments:?}"
    );

    // The dead publisher counts in its service (against its max_publishers).
    let (_me, service) = open_test_service(&cfg);
    assert_eq!(service.dynamic_config().number_of_publishers(), 1);

    let r = reclaim_dead_nodes_with(&cfg);
    assert!(r.errors.is_empty(), "{:?}", r.errors);
    assert_eq!(r.nodes.len(), 1, "{:?}", r.nodes);
    let n = &r.nodes[0];
    assert_eq!(
        (n.id.to_string(), n.name.as_deref(), n.pid, n.left),
        (id, Some("reclaim-child"), Some(pid), Left::Dead)
    );
    assert_eq!(service.dynamic_config().number_of_publishers(), 0, "the dead publisher still counts");
    assert!(!dirs[0].exists());
    assert!(monitors.iter().all(|m| !m.exists()), "{monitors:?}");
    let left: Vec<String> = shm_files(&prefix).into_iter().filter(|f| f.contains(&port)).collect();
    assert!(left.is_empty(), "the dead publisher's segments are still there: {left:?}");
    // Nothing left to do.
    assert!(reclaim_dead_nodes_with(&cfg).nodes.is_empty());
}

#[test]
fn a_node_killed_while_being_created_is_reclaimed_once_its_process_is_gone() {
    let _one = one_cleanup_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let prefix_files = unique_prefix("h");
    let prefix = prefix_files.0.clone();
    let cfg = config(dir.path(), &prefix);
    let pid = killed_child(dir.path(), &prefix, false);
    let node = node_dirs_of(dir.path(), &prefix, pid).pop().unwrap();
    let id = node.file_name().unwrap().to_string_lossy().into_owned();
    // Killed between its details and its monitor: no monitor files.
    for m in monitor_files(dir.path(), &prefix, &id) {
        std::fs::remove_file(m).unwrap();
    }
    let details = node.join(format!("{prefix}node.details"));
    let text = std::fs::read_to_string(&details).unwrap();
    // iceoryx2 lists nodes by their monitors: it does not see this one at all.
    let mut seen = 0;
    Node::<ipc::Service>::list(&cfg, |_| {
        seen += 1;
        CallbackProgression::Continue
    })
    .unwrap();
    assert_eq!(seen, 0);

    // Just created (it may be another pid namespace's node, being created now): kept.
    assert!(reclaim_dead_nodes_with(&cfg).nodes.is_empty());
    assert!(details.exists());
    // A live process's (this one's), old: kept.
    let live = dir.path().join("nodes").join("1");
    std::fs::create_dir(&live).unwrap();
    let live_details = live.join(format!("{prefix}node.details"));
    let mine = text.replace(&format!("process = {pid}"), &format!("process = {}", std::process::id()));
    assert_ne!(mine, text);
    std::fs::write(&live_details, mine).unwrap();
    let old = SystemTime::now() - Duration::from_secs(60);
    for f in [&details, &live_details] {
        std::fs::File::options().write(true).open(f).unwrap().set_modified(old).unwrap();
    }

    let r = reclaim_dead_nodes_with(&cfg);
    assert!(r.errors.is_empty(), "{:?}", r.errors);
    assert_eq!(r.nodes.len(), 1, "{:?}", r.nodes);
    let n = &r.nodes[0];
    assert_eq!(
        (n.id.to_string(), n.name.as_deref(), n.pid, n.left),
        (id, Some("reclaim-child"), Some(pid), Left::HalfCreated)
    );
    assert!(!node.exists());
    assert!(live_details.exists(), "a live process's node was removed");
}

/// The dead child's service tag, set back to how it is while iceoryx2 writes it (empty, 0600,
/// which iceoryx2's listing skips): as `wmwatch run` killed at start left one.
fn half_write_service_tag(node: &Path) -> PathBuf {
    let tag = std::fs::read_dir(node)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "service_tag"))
        .unwrap();
    std::fs::set_permissions(&tag, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    tag
}

/// The test's publish-subscribe service, opened by a node of this process.
fn open_test_service(cfg: &Config) -> (Node<ipc::Service>, PortFactoryOf) {
    let me = NodeBuilder::new()
        .config(cfg)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let name: ServiceName = "wmwatch/reclaim/test".try_into().unwrap();
    let service = me.service_builder(&name).publish_subscribe::<u64>().open().unwrap();
    (me, service)
}

type PortFactoryOf = iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, u64, ()>;

#[test]
fn a_dead_node_with_a_half_written_tag_is_reclaimed_and_leaves_its_service() {
    let _one = one_cleanup_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let prefix_files = unique_prefix("t");
    let prefix = prefix_files.0.clone();
    let cfg = config(dir.path(), &prefix);
    let pid = killed_child(dir.path(), &prefix, true);
    let node = node_dirs_of(dir.path(), &prefix, pid).pop().unwrap();
    let id = node.file_name().unwrap().to_string_lossy().into_owned();
    half_write_service_tag(&node);
    // The dead publisher counts in its service (against its max_publishers).
    let (_me, service) = open_test_service(&cfg);
    assert_eq!(service.dynamic_config().number_of_publishers(), 1);

    let r = reclaim_dead_nodes_with(&cfg);
    assert!(r.errors.is_empty(), "{:?}", r.errors);
    assert_eq!(r.nodes.len(), 1, "{:?}", r.nodes);
    assert_eq!((r.nodes[0].id.to_string(), r.nodes[0].left), (id.clone(), Left::HalfWrittenTag));
    assert!(!node.exists());
    assert!(monitor_files(dir.path(), &prefix, &id).iter().all(|m| !m.exists()));
    assert_eq!(service.dynamic_config().number_of_publishers(), 0, "the dead publisher still counts");
}

#[test]
fn iceoryx2_alone_stops_at_a_half_written_tag_and_reclaim_removes_what_it_left() {
    let _one = one_cleanup_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let prefix_files = unique_prefix("g");
    let prefix = prefix_files.0.clone();
    let cfg = config(dir.path(), &prefix);
    // iceoryx2 cleans a node whose details are gone under its global config: make it this
    // test's (the only test here that uses the global config).
    let file = dir.path().join("iceoryx2.toml");
    let toml = format!(
        "[global]\nroot-path = \"{}/\"\nprefix = \"{prefix}\"\n[global.node]\ncleanup-dead-nodes-on-creation = false\n\
         cleanup-dead-nodes-on-destruction = false\n[global.service]\ncleanup-dead-nodes-on-open = false\n",
        dir.path().display()
    );
    std::fs::write(&file, toml).unwrap();
    let global =
        Config::setup_global_config_from_file(&SemanticString::new(file.to_str().unwrap().as_bytes()).unwrap())
            .unwrap();
    assert_eq!(global, &cfg, "the global iceoryx2 config was set up before this test");
    let pid = killed_child(dir.path(), &prefix, true);
    let node = node_dirs_of(dir.path(), &prefix, pid).pop().unwrap();
    let id = node.file_name().unwrap().to_string_lossy().into_owned();
    let tag = half_write_service_tag(&node);

    // iceoryx2's own cleanup (what a process without `reclaim_dead_nodes` does at every node
    // creation) removes the details, then fails at the directory, and would again every time.
    for _ in 0..2 {
        let mut own = Vec::new();
        Node::<ipc::Service>::list(&cfg, |s| {
            if let NodeState::Dead(view) = s {
                own.push((view.id().value().to_string(), view.try_remove_stale_resources()));
            }
            CallbackProgression::Continue
        })
        .unwrap();
        assert_eq!(own.len(), 1);
        assert_eq!(own[0].0, id);
        assert!(own[0].1.is_err(), "{own:?}");
        assert!(tag.exists());
        assert!(!node.join(format!("{prefix}node.details")).exists());
    }

    let r = reclaim_dead_nodes_with(&cfg);
    assert!(r.errors.is_empty(), "{:?}", r.errors);
    assert_eq!(r.nodes.len(), 1, "{:?}", r.nodes);
    assert_eq!((r.nodes[0].id.to_string(), r.nodes[0].pid, r.nodes[0].left), (id.clone(), None, Left::HalfWrittenTag));
    assert!(!node.exists());
    assert!(monitor_files(dir.path(), &prefix, &id).iter().all(|m| !m.exists()));
}
