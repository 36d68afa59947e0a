//! rosbag2 bags with MCAP storage, read message by message.
//!
//! A bag is a folder holding `metadata.yaml` and one or more `*.mcap` files (rosbag2 splits a
//! long recording into `<name>_0.mcap`, `<name>_1.mcap`, …), or a single `.mcap` file. The
//! files are read in the order `metadata.yaml`'s `relative_file_paths` lists them (else by
//! the number at the end of their name), each from start to end ([`read`]): memory holds one
//! chunk at a time, never the bag, and no length in a file is trusted before it is checked
//! against the bytes there. rosbag2 writes messages in the order it receives them, which is
//! log-time order.
//!
//! A file without a footer (a recorder killed mid-way leaves no summary and no footer) is read
//! as far as its records are whole, and where it was cut comes back as a [`CutShort`]. A file
//! with a footer that does not read to its end is corrupt ([`BagError::Corrupt`]).
//!
//! Refused with a one-line reason: a folder with no MCAP file (an `sqlite3` bag names
//! `ros2 bag convert`), a file-compressed bag (`.mcap.zstd`), a file that is not MCAP, a
//! corrupt file.

use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};
use std::sync::Arc;

pub mod read;

pub use read::Corruption;

/// Why a bag could not be opened or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BagError {
    /// The path does not exist or could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The folder holds no MCAP file.
    #[error("{}: no .mcap file in the bag{hint}", path.display())]
    NoMcap {
        /// The folder.
        path: PathBuf,
        /// What the folder seems to hold instead.
        hint: String,
    },
    /// The file does not start with the MCAP magic.
    #[error("{}: not an MCAP file (it does not start with the MCAP magic bytes)", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// The file's bytes are not a whole MCAP file: a length past the end, a chunk that does
    /// not decompress or fails its CRC, a message on an undefined channel, ...
    #[error("{}: corrupt MCAP at byte {at}: {what}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Where the record concerned starts.
        at: u64,
        /// What is wrong.
        what: Corruption,
    },
    /// A chunk compressed with something other than zstd or lz4.
    #[error("{}: the chunk at byte {at} is compressed with {compression:?}; wmwatch reads zstd, lz4 and none", path.display())]
    Compression {
        /// The file.
        path: PathBuf,
        /// Where the chunk starts.
        at: u64,
        /// Its compression.
        compression: String,
    },
}

/// A file without a footer: a recorder killed mid-way leaves no data end record, no summary
/// and no footer. Its whole records before the cut are read; this says where the cut is and
/// what is not read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CutShort {
    /// The file.
    pub file: PathBuf,
    /// Its length.
    pub file_len: u64,
    /// Where the record the file ends in starts (for [`CutAt::Between`], the file's length;
    /// for [`CutAt::Summary`], the end of the data end record).
    pub at: u64,
    /// What the file ends in.
    pub cut: CutAt,
}

/// Where in its records a file cut short ends ([`CutShort`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CutAt {
    /// Between two records, before the data end record.
    Between,
    /// Inside a record's 9-byte opcode and length.
    Frame,
    /// Inside a record: its kind (`chunk`, `message`, ...) and declared body length.
    Record {
        /// The record's kind.
        kind: &'static str,
        /// Its declared body length.
        len: u64,
    },
    /// At bytes that are no MCAP record (opcode 0x00: zeros, as some file systems leave
    /// after a crash).
    NotARecord,
    /// In the summary section, after the data end record: every message was read.
    Summary,
}

impl CutShort {
    /// Bytes after the last whole record, not read.
    pub fn unread(&self) -> u64 {
        self.file_len.saturating_sub(self.at)
    }
}

impl std::fmt::Display for CutShort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cut short (steps before it kept): {}: no footer; ", self.file.display())?;
        let (at, unread) = (self.at, self.unread());
        match self.cut {
            CutAt::Between => write!(f, "the file ends after a whole record at byte {at}, before its data end record"),
            CutAt::Frame => {
                write!(f, "the file ends inside a record's opcode and length at byte {at} ({unread} bytes, not read)")
            }
            CutAt::Record { kind, len } => write!(
                f,
                "the file ends inside a {kind} record at byte {at} ({unread} of its {} bytes there, not read)",
                len.saturating_add(9)
            ),
            CutAt::NotARecord => write!(f, "the bytes from {at} on are no MCAP record ({unread} bytes, not read)"),
            CutAt::Summary => write!(f, "the file ends in its summary section, after every message (nothing lost)"),
        }
    }
}

/// One topic of a bag, from the MCAP summaries.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    /// The topic, e.g. `/joint_states`.
    pub topic: String,
    /// The ROS type (the MCAP schema name), e.g. `sensor_msgs/msg/JointState`.
    pub ros_type: String,
    /// The message encoding (`cdr` for ROS 2).
    pub message_encoding: String,
    /// Messages on the topic, over all files (when every file has statistics).
    pub messages: Option<u64>,
}

/// The topics of a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    /// Sorted by topic.
    pub topics: Vec<TopicInfo>,
    /// Whether every file had a summary (a recording cut short has none: its topics are known
    /// only by reading it).
    pub complete: bool,
}

impl Topics {
    /// The topic named `topic`.
    pub fn get(&self, topic: &str) -> Option<&TopicInfo> {
        self.topics.iter().find(|t| t.topic == topic)
    }

    /// The topic names, for error messages.
    pub fn names(&self) -> Vec<String> {
        self.topics.iter().map(|t| t.topic.clone()).collect()
    }
}

/// A rosbag2 bag with MCAP storage.
#[derive(Debug, Clone)]
pub struct Bag {
    /// The path given.
    pub path: PathBuf,
    /// The bag's name: the folder's name, or a lone file's stem.
    pub name: String,
    /// Its MCAP files, in reading order.
    pub files: Vec<PathBuf>,
}

/// One message of a bag.
#[derive(Debug, Clone)]
pub struct BagMessage {
    /// The topic.
    pub topic: Arc<str>,
    /// The ROS type (schema name; empty if the channel has no schema).
    pub ros_type: Arc<str>,
    /// The message encoding.
    pub message_encoding: Arc<str>,
    /// Receive time, ns.
    pub log_time: u64,
    /// Publish time, ns (rosbag2 may write 0 or the log time).
    pub publish_time: u64,
    /// The serialized message.
    pub data: Vec<u8>,
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> BagError + '_ {
    move |source| BagError::Io { path: path.to_path_buf(), source }
}

/// The `relative_file_paths` list of a rosbag2 `metadata.yaml` (the few lines of YAML it
/// needs; rosbag2 writes them as `relative_file_paths:` followed by `  - name` lines).
fn relative_file_paths(yaml: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut lines = yaml.lines().skip_while(|l| l.trim_start() != "relative_file_paths:").skip(1);
    for l in lines.by_ref() {
        let Some(item) = l.trim_start().strip_prefix("- ") else { break };
        out.push(item.trim().trim_matches(['"', '\'']).to_string());
    }
    out
}

/// `name_12.mcap` → 12, for ordering split files.
fn split_number(p: &Path) -> u64 {
    let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    stem.rsplit('_').next().and_then(|n| n.parse().ok()).unwrap_or(0)
}

impl Bag {
    /// Opens a bag folder or a single `.mcap` file (checks only that the files exist).
    pub fn open(path: &Path) -> Result<Self, BagError> {
        let meta = std::fs::metadata(path).map_err(io(path))?;
        let file_name = |p: &Path| p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        if meta.is_file() {
            let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            return Ok(Self { path: path.to_path_buf(), name, files: vec![path.to_path_buf()] });
        }
        let yaml_path = path.join("metadata.yaml");
        let listed = match std::fs::read_to_string(&yaml_path) {
            Ok(text) => relative_file_paths(&text),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(io(&yaml_path)(e)),
        };
        let mut files: Vec<PathBuf> = Vec::new();
        // Whether the folder holds sqlite3 files, for the hint when it has no MCAP file.
        let mut has_db3 = false;
        for entry in std::fs::read_dir(path).map_err(io(path))? {
            let p = entry.map_err(io(path))?.path();
            let n = file_name(&p);
            if n.ends_with(".mcap") {
                files.push(p);
            } else {
                has_db3 |= n.ends_with(".db3");
            }
        }
        if !listed.is_empty() {
            let mut ordered = Vec::new();
            for rel in &listed {
                let p = path.join(rel);
                if !p.exists() {
                    let hint = if rel.ends_with(".zstd") || rel.ends_with(".lz4") {
                        format!(
                            " (metadata.yaml lists {rel}, a file-compressed bag: decompress it, or record with \
                             storage-level compression)"
                        )
                    } else {
                        format!(" (metadata.yaml lists {rel}, which does not exist)")
                    };
                    return Err(BagError::NoMcap { path: path.to_path_buf(), hint });
                }
                if !rel.ends_with(".mcap") {
                    let hint = if rel.ends_with(".db3") {
                        format!(
                            " (metadata.yaml lists {rel}: sqlite3 storage; convert with `ros2 bag convert` or \
                             `rosbags-convert` to MCAP)"
                        )
                    } else {
                        format!(" (metadata.yaml lists {rel}, which is not MCAP)")
                    };
                    return Err(BagError::NoMcap { path: path.to_path_buf(), hint });
                }
                ordered.push(p);
            }
            files = ordered;
        } else {
            files.sort_by_key(|p| (split_number(p), p.clone()));
        }
        if files.is_empty() {
            let hint = if has_db3 {
                " (it holds .db3 files: sqlite3 storage; convert with `ros2 bag convert` or `rosbags-convert` to MCAP)"
                    .to_string()
            } else {
                String::new()
            };
            return Err(BagError::NoMcap { path: path.to_path_buf(), hint });
        }
        let name = file_name(path);
        Ok(Self { path: path.to_path_buf(), name, files })
    }

    /// The topics, from each file's MCAP summary.
    pub fn topics(&self) -> Result<Topics, BagError> {
        let mut by_topic: std::collections::BTreeMap<String, TopicInfo> = Default::default();
        let mut complete = true;
        let mut counts_known = true;
        for path in &self.files {
            let Some(topics) = read::summary_topics(path)? else {
                complete = false;
                continue;
            };
            for t in topics {
                counts_known &= t.messages.is_some();
                let n = t.messages.unwrap_or(0);
                let e = by_topic.entry(t.topic.clone()).or_insert_with(|| TopicInfo { messages: Some(0), ..t });
                e.messages = e.messages.map(|m| m + n);
            }
        }
        let mut topics: Vec<TopicInfo> = by_topic.into_values().collect();
        if !(complete && counts_known) {
            for t in &mut topics {
                t.messages = None;
            }
        }
        Ok(Topics { topics, complete })
    }

    /// Total bytes of the bag's files (for progress).
    pub fn bytes(&self) -> u64 {
        self.files.iter().filter_map(|p| std::fs::metadata(p).ok()).map(|m| m.len()).sum()
    }

    /// Every message, file after file, each file in its own order; a file cut short ends
    /// where its records stop ([`Messages::cut_short`]), and reading goes on with the next.
    pub fn messages(&self) -> Messages {
        Messages { files: self.files.clone().into_iter(), current: None, done: 0, cut_short: Vec::new(), failed: false }
    }
}

/// The messages of a bag ([`Bag::messages`]). After an error (a corrupt file) it ends.
pub struct Messages {
    files: std::vec::IntoIter<PathBuf>,
    current: Option<read::FileMessages<BufReader<File>>>,
    /// Bytes of the files finished.
    done: u64,
    cut_short: Vec<CutShort>,
    failed: bool,
}

impl std::fmt::Debug for Messages {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Messages").field("file", &self.current).finish()
    }
}

impl Messages {
    /// Bytes of the bag's files read so far.
    pub fn bytes_read(&self) -> u64 {
        self.done + self.current.as_ref().map_or(0, |c| c.bytes_read())
    }

    /// The files found cut short so far, in reading order.
    pub fn cut_short(&self) -> &[CutShort] {
        &self.cut_short
    }

    fn open(path: PathBuf) -> Result<read::FileMessages<BufReader<File>>, BagError> {
        let io = |source| BagError::Io { path: path.clone(), source };
        let file = File::open(&path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        read::FileMessages::new(BufReader::new(file), &path, len)
    }
}

impl Iterator for Messages {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if self.failed {
                return None;
            }
            let current = match &mut self.current {
                Some(c) => c,
                None => match Self::open(self.files.next()?) {
                    Ok(c) => self.current.insert(c),
                    Err(e) => {
                        self.failed = true;
                        return Some(Err(e));
                    }
                },
            };
            match current.next() {
                Some(Ok(m)) => return Some(Ok(m)),
                Some(Err(e)) => {
                    self.failed = true;
                    return Some(Err(e));
                }
                None => {
                    self.cut_short.extend(current.cut_short().cloned());
                    self.done += current.file_len();
                    self.current = None;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests fail loudly
    use super::*;

    #[test]
    fn metadata_yaml_file_list() {
        let yaml = "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  \
                    relative_file_paths:\n  - run_0.mcap\n  - 'run_1.mcap'\n  duration:\n    nanoseconds: 5\n";
        assert_eq!(relative_file_paths(yaml), ["run_0.mcap", "run_1.mcap"]);
        assert!(relative_file_paths("x: 1\n").is_empty());
        assert_eq!(split_number(Path::new("a/run_12.mcap")), 12);
    }

    #[test]
    fn folders_without_mcap_say_why() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("bag_0.db3"), b"").unwrap();
        let e = Bag::open(dir.path()).unwrap_err().to_string();
        assert!(e.contains("no .mcap file") && e.contains("sqlite3"), "{e}");
        let e = Bag::open(&dir.path().join("nope")).unwrap_err().to_string();
        assert!(e.contains("nope"), "{e}");
    }
}
