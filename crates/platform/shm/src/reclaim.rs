//! Reclaiming what dead processes left in iceoryx2's files.
//!
//! Each iceoryx2 node of a process killed with SIGKILL leaves, under iceoryx2's root
//! (`/tmp/iceoryx2/` by default) and in `/dev/shm` (`<id>` is the node's decimal id):
//! - `nodes/<id>/`: `iox2_node.details` (executable, pid, node name, e.g. `wmwatch-tokenizer`),
//!   `iox2_<service hash>.service_tag` per service and `iox2_<port id>.port_tag` per port;
//! - `nodes/iox2_<id>.node_monitor` (with `_context` and `_owner_lock`): the file lock by which
//!   other processes tell that the node is dead;
//! - `/dev/shm/iox2_<hash>_<publisher port id>.data`: a publisher's data segment (the frames of
//!   a robot, the tokenizer's latents, the scorer's scores), and
//!   `/dev/shm/iox2_<hash>_<publisher port id>_<subscriber port id>.connection` per connection;
//! - its place in each service's dynamic segment, which counts against `max_nodes` and
//!   `max_publishers` until removed.
//!
//! iceoryx2 removes all of that when a process next creates a node (its default
//! `cleanup_dead_nodes_on_creation`), but not in two states that a SIGKILL at the wrong moment
//! leaves, both seen from `wmwatch run` killed while it started (kept for good, and the second
//! retried and failed by every node creation on the host):
//! - *half created*: killed between writing its details and creating its monitor, the node is a
//!   directory with `iox2_node.details` alone, which iceoryx2 never finds (it lists monitors);
//! - *half-written tag*: dead, with a tag in its directory that it was writing when it died
//!   (empty, at iceoryx2's initial permissions 0600, which iceoryx2's listing skips as not yet
//!   written), so iceoryx2's cleanup leaves the node in that tag's service (counted against its
//!   limits), removes the details and then fails to remove the directory, every time.
//!
//! [`reclaim_dead_nodes`] removes those too, and says what it reclaimed; [`crate::node`] calls it
//! once per process before its first node, so every stage reclaims at start, whatever iceoryx2's
//! own configuration says.

use std::path::{Path, PathBuf};
use std::time::Duration;

use iceoryx2::node::{NodeCleanupFailure, NodeListFailure, NodeView};
use iceoryx2::prelude::*;

/// A half-created node younger than this is left alone: its process, in another pid namespace,
/// may be creating it now (creation takes milliseconds).
const HALF_CREATED_GRACE: Duration = Duration::from_secs(5);

/// How a dead process left a node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Left {
    /// Whole: iceoryx2 sees it dead and removes its files.
    Dead,
    /// Killed while being created: its directory and details file, no monitor.
    HalfCreated,
    /// Dead, with a tag file it was writing, which iceoryx2's own cleanup does not see.
    HalfWrittenTag,
}

impl Left {
    /// A short name for logs.
    pub fn as_str(self) -> &'static str {
        match self {
            Left::Dead => "dead",
            Left::HalfCreated => "half_created",
            Left::HalfWrittenTag => "half_written_tag",
        }
    }
}

/// A node of a dead process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DeadNode {
    /// Its id: the name of its directory under iceoryx2's `nodes/`.
    pub id: u128,
    /// Its name (`wmwatch-tokenizer`, `wmwatch-pub-<robot>`, ...), where its details were left.
    pub name: Option<String>,
    /// The process that created it, where its details were left.
    pub pid: Option<i32>,
    /// How it was left.
    pub left: Left,
}

/// Why a dead node could not be reclaimed (it stays for the next process to try).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReclaimError {
    /// iceoryx2 could not list the nodes.
    #[error("cannot list the iceoryx2 nodes: {source}")]
    List {
        /// The cause.
        source: NodeListFailure,
    },
    /// iceoryx2 could not remove a dead node's resources.
    #[error("cannot remove the resources of dead iceoryx2 node {id} ({name:?}): {source}")]
    Cleanup {
        /// The node.
        id: u128,
        /// Its name, if known.
        name: Option<String>,
        /// The cause.
        source: NodeCleanupFailure,
    },
    /// A file or directory of a dead node could not be read, changed or removed.
    #[error("cannot reclaim {path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// What [`reclaim_dead_nodes`] did.
#[derive(Debug, Default)]
pub struct Reclaimed {
    /// Nodes whose resources were removed.
    pub nodes: Vec<DeadNode>,
    /// Nodes that could not be; the next process tries again.
    pub errors: Vec<ReclaimError>,
}

/// Removes the resources of every dead process's iceoryx2 node, under iceoryx2's global config.
pub fn reclaim_dead_nodes() -> Reclaimed {
    reclaim_dead_nodes_with(Config::global_config())
}

/// [`reclaim_dead_nodes`] under `config` (e.g. a test's own root).
pub fn reclaim_dead_nodes_with(config: &Config) -> Reclaimed {
    let layout = Layout::new(config);
    let mut out = Reclaimed::default();
    let mut dead = Vec::new();
    let listed = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    if let Err(source) = listed {
        out.errors.push(ReclaimError::List { source });
    }
    for view in dead {
        let details = view.details().as_ref();
        let mut node = DeadNode {
            id: view.id().value(),
            name: details.map(|d| d.name().to_string()),
            pid: details.map(|d| d.process_id().value()),
            left: Left::Dead,
        };
        // Tags it was writing when it died are invisible to iceoryx2: finish writing them first,
        // so that its cleanup takes the node out of their services.
        match layout.finish_half_written_tags(&layout.node_dir(node.id)) {
            Ok(0) => {}
            Ok(_) => node.left = Left::HalfWrittenTag,
            Err(e) => {
                out.errors.push(e);
                continue;
            }
        }
        match view.try_remove_stale_resources() {
            Ok(()) => out.nodes.push(node),
            // Another process is at it, or was: not ours to report.
            Err(
                NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode | NodeCleanupFailure::ResourcesAlreadyCleanedUp,
            ) => {}
            Err(source) => out.errors.push(ReclaimError::Cleanup { id: node.id, name: node.name, source }),
        }
    }
    layout.reclaim_half_created(&mut out);
    out
}

/// Where iceoryx2 keeps a node's files under a config.
#[derive(Debug)]
struct Layout {
    /// `<root>/nodes`.
    nodes: PathBuf,
    /// The files' prefix, `iox2_`.
    prefix: String,
    /// `.node_monitor`.
    monitor_suffix: String,
    /// The details file's name in a node's directory, `iox2_node.details`.
    details_file: String,
    /// `.service_tag`, `.port_tag`.
    tag_suffixes: [String; 2],
}

impl Layout {
    fn new(config: &Config) -> Self {
        let g = &config.global;
        let prefix = g.prefix.to_string();
        Self {
            nodes: PathBuf::from(g.node_dir().to_string()),
            details_file: format!("{prefix}node{}", g.node.static_config_suffix),
            monitor_suffix: g.node.monitor_suffix.to_string(),
            tag_suffixes: [g.node.service_tag_suffix.to_string(), g.node.port_tag_suffix.to_string()],
            prefix,
        }
    }

    fn node_dir(&self, id: u128) -> PathBuf {
        self.nodes.join(id.to_string())
    }

    fn monitor(&self, id: u128) -> PathBuf {
        self.nodes.join(format!("{}{id}{}", self.prefix, self.monitor_suffix))
    }

    /// Finishes the tag files of a dead node that are still being written (writable: iceoryx2
    /// makes a storage read-only once written, and its listing skips the others). A tag is
    /// empty, its name is all it says. Returns how many it finished.
    fn finish_half_written_tags(&self, dir: &Path) -> Result<usize, ReclaimError> {
        use std::os::unix::fs::PermissionsExt;
        let entries = match std::fs::read_dir(dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
            Err(source) => return Err(ReclaimError::Io { path: dir.to_path_buf(), source }),
        };
        let mut finished = 0;
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let tag = name.starts_with(&self.prefix) && self.tag_suffixes.iter().any(|s| name.ends_with(s.as_str()));
            let path = entry.path();
            let io = |source| ReclaimError::Io { path: path.clone(), source };
            let mode = entry.metadata().map_err(io)?.permissions().mode();
            if tag && mode & 0o222 != 0 {
                std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o400)).map_err(io)?;
                finished += 1;
            }
        }
        Ok(finished)
    }

    /// Removes the directories of nodes whose process died while creating them: a details file
    /// alone, no monitor, a process that no longer runs, older than [`HALF_CREATED_GRACE`].
    fn reclaim_half_created(&self, out: &mut Reclaimed) {
        let Ok(entries) = std::fs::read_dir(&self.nodes) else { return };
        for entry in entries.flatten() {
            let Some(id) = entry.file_name().to_str().and_then(|n| n.parse::<u128>().ok()) else { continue };
            let dir = entry.path();
            if !dir.is_dir() || self.monitor(id).exists() {
                continue;
            }
            let details = dir.join(&self.details_file);
            let Ok(mut names) = std::fs::read_dir(&dir).map(|d| d.flatten().map(|e| e.file_name()).collect::<Vec<_>>())
            else {
                continue;
            };
            names.sort();
            if names != [std::ffi::OsString::from(&self.details_file)] {
                continue;
            }
            let young = std::fs::metadata(&details)
                .and_then(|m| m.modified())
                .map_or(true, |t| t.elapsed().unwrap_or_default() < HALF_CREATED_GRACE);
            let Ok(text) = std::fs::read_to_string(&details) else { continue };
            let (name, pid) = parse_details(&text);
            if young || pid.is_none_or(process_runs) {
                continue;
            }
            let removed = std::fs::remove_file(&details).and_then(|()| std::fs::remove_dir(&dir));
            match removed {
                Ok(()) => out.nodes.push(DeadNode { id, name, pid, left: Left::HalfCreated }),
                // Another process reclaimed it first.
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(source) => out.errors.push(ReclaimError::Io { path: dir, source }),
            }
        }
    }
}

/// The node name and the pid in a node's details file (TOML: `process = 123`, `name = "..."`
/// before the first table).
fn parse_details(text: &str) -> (Option<String>, Option<i32>) {
    let (mut name, mut pid) = (None, None);
    for line in text.lines().take_while(|l| !l.trim_start().starts_with('[')) {
        let Some((key, value)) = line.split_once('=') else { continue };
        match key.trim() {
            "process" => pid = value.trim().parse().ok(),
            "name" => name = Some(value.trim().trim_matches('"').to_string()),
            _ => {}
        }
    }
    (name, pid)
}

/// Whether a process with this pid runs (or may: one we may not signal counts as running).
fn process_runs(pid: i32) -> bool {
    let Some(pid) = rustix::process::Pid::from_raw(pid) else { return false };
    !matches!(rustix::process::test_kill_process(pid), Err(rustix::io::Errno::SRCH))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn details_give_the_name_and_the_pid() {
        let text = "executable = \"wmwatch\"\nprocess = 12557\nname = \"wmwatch-sub-frames\"\n\n\
                    [config.global]\nroot-path = \"/tmp/iceoryx2/\"\nname = \"not this\"\n";
        assert_eq!(parse_details(text), (Some("wmwatch-sub-frames".to_string()), Some(12557)));
        assert_eq!(parse_details("[config]\nprocess = 1\n"), (None, None));
    }

    #[test]
    fn this_process_runs() {
        assert!(process_runs(std::process::id() as i32));
    }
}
