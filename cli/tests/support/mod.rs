//! For the tests that SIGKILL stages under `wmwatch run`: the run with its output lines (stdout
//! and the stages' logs on stderr) as they come, the pids it prints, and a shared-memory root
//! of the run's own.

// Each test uses part of it.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use rustix::process::{Pid, Signal, kill_process};

/// `wmwatch run` (or another command) with every line of its stdout and stderr, in order of
/// arrival, each with the time it arrived.
pub struct Running {
    child: Child,
    lines: mpsc::Receiver<(Instant, String)>,
    /// Every line so far, for the failure messages.
    pub seen: Vec<String>,
}

impl Running {
    /// Starts `cmd` with its stdout and stderr piped; stops it on drop.
    pub fn start(mut cmd: Command) -> Self {
        let mut child = cmd.stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
        let (tx, lines) = mpsc::channel();
        let out: Box<dyn std::io::Read + Send> = Box::new(child.stdout.take().unwrap());
        let err: Box<dyn std::io::Read + Send> = Box::new(child.stderr.take().unwrap());
        for stream in [out, err] {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    if tx.send((Instant::now(), line)).is_err() {
                        break;
                    }
                }
            });
        }
        Self { child, lines, seen: Vec::new() }
    }

    /// The process id.
    pub fn pid(&self) -> Pid {
        Pid::from_raw(self.child.id() as i32).unwrap()
    }

    /// The next line that contains `needle` (and when it arrived), within `within`.
    pub fn until(&mut self, needle: &str, within: Duration) -> (Instant, String) {
        self.until_line(needle, within, |l| l.contains(needle))
    }

    /// The next line for which `f` holds (and when it arrived), within `within`; `what` names it.
    pub fn until_line(&mut self, what: &str, within: Duration, f: impl Fn(&str) -> bool) -> (Instant, String) {
        let deadline = Instant::now() + within;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let Ok((at, line)) = self.lines.recv_timeout(left) else {
                panic!("no line with {what:?} within {within:?}; saw:\n{}", self.seen.join("\n"))
            };
            self.seen.push(line.clone());
            if f(&line) {
                return (at, line);
            }
        }
    }

    /// Takes in the lines that have arrived, without waiting.
    pub fn drain(&mut self) {
        while let Ok((_, line)) = self.lines.try_recv() {
            self.seen.push(line);
        }
    }

    /// Waits for the exit, within `within`, taking in the remaining lines.
    pub fn wait(&mut self, within: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + within;
        loop {
            self.drain();
            if let Some(status) = self.child.try_wait().unwrap() {
                // The readers end with the pipes: the last lines.
                while let Ok((_, line)) = self.lines.recv_timeout(Duration::from_secs(2)) {
                    self.seen.push(line);
                }
                return status;
            }
            assert!(Instant::now() < deadline, "no exit within {within:?}; saw:\n{}", self.seen.join("\n"));
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Sends a signal.
    pub fn signal(&self, signal: Signal) {
        kill_process(self.pid(), signal).unwrap();
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        // SIGKILL: its stages get their parent-death signal.
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The pid after `<name> pid ` in a line (`wmwatch run`'s start line, a restart line).
pub fn pid_of(line: &str, name: &str) -> i32 {
    let rest = line.split(&format!("{name} pid ")).nth(1).or_else(|| line.split("pid ").nth(1)).unwrap();
    rest.split(|c: char| !c.is_ascii_digit()).next().unwrap().parse().unwrap()
}

/// A free loopback port for this test's Zenoh session to be the run's rendezvous on, and a Zenoh
/// file (`dir/zenoh.json5`) for the run's stages to join it with.
pub fn rendezvous_file(dir: &Path) -> (u16, PathBuf) {
    let rendezvous = free_ports(1);
    let zenoh_file = dir.join("zenoh.json5");
    std::fs::write(
        &zenoh_file,
        format!(
            "{{ mode: \"peer\", listen: {{ endpoints: [\"tcp/127.0.0.1:0\"] }}, connect: {{ endpoints: [\"tcp/127.0.0.1:{rendezvous}\"] }}, \
             scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: true }} }} }}"
        ),
    )
    .unwrap();
    (rendezvous, zenoh_file)
}

/// The first of `n` consecutive free loopback ports (`wmwatch run` puts its stages' metrics
/// on consecutive ports).
pub use wmwatch_test_support::free_ports;

/// iceoryx2's files of a run in `dir`: `dir/config/iceoryx2.toml` (found by every process
/// started in `dir`) names the root `dir/iox2/` and a file prefix of its own, so that no other
/// process on the host creates or drops a node there (and so cleans up its dead nodes). Its
/// files in /dev/shm are removed on drop.
#[derive(Debug)]
pub struct ShmRoot {
    /// `<dir>/iox2`.
    pub root: PathBuf,
    /// The prefix of every file, in the root and in /dev/shm.
    pub prefix: String,
}

impl ShmRoot {
    /// Writes the config; with `own_cleanup` false, iceoryx2's own cleanup of dead nodes is
    /// off, so that what is reclaimed the stages' reclaim removed.
    pub fn create(dir: &Path, own_cleanup: bool) -> Self {
        let root = dir.join("iox2");
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
        let prefix = format!("wmk{}x{}_", std::process::id(), nanos % 1_000_000);
        std::fs::create_dir_all(dir.join("config")).unwrap();
        let toml = format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"{prefix}\"\n[global.node]\ncleanup-dead-nodes-on-creation = {own_cleanup}\n\
             cleanup-dead-nodes-on-destruction = {own_cleanup}\n[global.service]\ncleanup-dead-nodes-on-open = {own_cleanup}\n",
            root.display()
        );
        std::fs::write(dir.join("config/iceoryx2.toml"), toml).unwrap();
        Self { root, prefix }
    }

    /// The nodes of process `pid`: (directory, node name).
    pub fn nodes_of(&self, pid: i32) -> Vec<(PathBuf, String)> {
        let mut out = Vec::new();
        let Ok(entries) = std::fs::read_dir(self.root.join("nodes")) else { return out };
        for e in entries.flatten() {
            let Ok(text) = std::fs::read_to_string(e.path().join(format!("{}node.details", self.prefix))) else {
                continue;
            };
            let field = |key: &str| {
                text.lines().find_map(|l| l.split_once('=').filter(|(k, _)| k.trim() == key).map(|(_, v)| v.trim()))
            };
            if field("process") == Some(pid.to_string().as_str()) {
                out.push((e.path(), field("name").unwrap_or("").trim_matches('"').to_string()));
            }
        }
        out.sort();
        out
    }

    /// Every file of the node in directory `dir`, by name: the directory and the files in it,
    /// its monitor files beside it, and the /dev/shm segments and connections of its ports.
    pub fn files_of_node(&self, dir: &Path) -> Vec<PathBuf> {
        let id = dir.file_name().unwrap().to_string_lossy().into_owned();
        let mut files = vec![dir.to_path_buf()];
        let mut ports = Vec::new();
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if let Some(port) = name.strip_suffix(".port_tag").and_then(|n| n.strip_prefix(&self.prefix)) {
                ports.push(port.to_string());
            }
            files.push(e.path());
        }
        for suffix in ["", "_context", "_owner_lock"] {
            files.push(self.root.join("nodes").join(format!("{}{id}.node_monitor{suffix}", self.prefix)));
        }
        files.extend(self.shm_files().into_iter().filter(|f| {
            let name = f.file_name().unwrap().to_string_lossy();
            ports.iter().any(|p| name.contains(&format!("_{p}")))
        }));
        files
    }

    /// The run's files in /dev/shm.
    pub fn shm_files(&self) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(&self.prefix))
            .map(|e| e.path())
            .collect();
        v.sort();
        v
    }
}

impl Drop for ShmRoot {
    fn drop(&mut self) {
        for f in self.shm_files() {
            let _ = std::fs::remove_file(f);
        }
    }
}
