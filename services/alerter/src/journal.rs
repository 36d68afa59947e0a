//! The durable alarm journal: every alarm is appended and synced to disk before it is
//! published, so a crash loses nothing that anyone was told about; and its bounds, so that a
//! fleet that alarms for months neither fills the disk nor the alerter's memory.
//!
//! Layout: a directory of segment files `alarms-000001.journal`, `alarms-000002.journal`, ...,
//! read in the order of their numbers. A segment is records back to back, each a `u32`
//! little-endian length then the alarm in its wire encoding ([`wmwatch_proto::encode`];
//! version-1 alarms of older journals are read too). A new segment starts once the current one
//! has reached [`JournalOptions::segment_bytes`]; the oldest are deleted once all of them
//! together pass [`JournalOptions::max_bytes`]. The directory is synced after a segment is
//! created or deleted, and each record with `fdatasync` before [`Journal::append`] returns.
//!
//! A torn last record (a crash, or a full disk, mid-write) is cut off; anything else that does
//! not decode is an error. A file at the journal's path (the single-file layout of before) is
//! moved into the directory as its first segment. `alerter.lock` in the directory is locked
//! (`flock`, exclusive) for the journal's life, so that a second alerter cannot write it too.
//!
//! A write that fails (`ENOSPC`, any I/O error) is undone (the segment cut back to its last
//! good record) and reported; the alarm is kept in memory, marked not journalled, and the next
//! append tries the disk again. The newest [`JournalOptions::memory_alarms`] alarms are kept in
//! memory; a history query that reaches further back reads the segments ([`History::read`]).

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use wmwatch_proto::DecodeError;
use wmwatch_proto::messages::{Alarm, AlarmV1};

/// The lock file in the journal directory.
pub const LOCK_FILE: &str = "alerter.lock";
const SEGMENT_PREFIX: &str = "alarms-";
const SEGMENT_SUFFIX: &str = ".journal";
/// Where a single-file journal is moved to while it becomes a directory (a crash in between
/// resumes from here).
const MIGRATING_SUFFIX: &str = "single-file";

/// Where the journal lives and how much of it is kept.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JournalOptions {
    /// The journal directory.
    pub dir: PathBuf,
    /// A new segment starts once the current one has this many bytes.
    pub segment_bytes: u64,
    /// The oldest segments are deleted once all of them together have more (the current one
    /// is never deleted).
    pub max_bytes: u64,
    /// Alarms kept in memory for history queries (the newest; older ones are read from disk).
    pub memory_alarms: usize,
}

impl JournalOptions {
    /// The defaults: 8 MiB segments, 64 MiB in all, 10 000 alarms in memory.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into(), segment_bytes: 8 << 20, max_bytes: 64 << 20, memory_alarms: 10_000 }
    }
}

/// Problems with the journal.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum JournalError {
    /// A file or the directory could not be read, written, synced, created or deleted.
    #[error("journal {}: {source}", file.display())]
    Io {
        /// The file or directory.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Another process holds the journal directory's lock.
    #[error(
        "journal directory {} is in use by another alerter ({}{} holds {LOCK_FILE})",
        dir.display(),
        if holder.is_empty() { "another process" } else { "process " },
        holder
    )]
    Locked {
        /// The directory.
        dir: PathBuf,
        /// The process id written in the lock file by its holder (empty if unknown).
        holder: String,
    },
    /// A record in the middle does not decode.
    #[error("journal {}: record at byte {offset} does not decode: {source}", file.display())]
    Corrupt {
        /// The file.
        file: PathBuf,
        /// Its offset.
        offset: usize,
        /// The cause.
        source: DecodeError,
    },
    /// An alarm could not be encoded.
    #[error("cannot encode alarm {seq}: {source}")]
    Encode {
        /// Its sequence number.
        seq: u64,
        /// The cause.
        source: wmwatch_proto::EncodeError,
    },
}

fn io_error(file: &Path) -> impl FnOnce(std::io::Error) -> JournalError + '_ {
    move |source| JournalError::Io { file: file.to_path_buf(), source }
}

/// A segment on disk.
#[derive(Debug, Clone)]
struct Segment {
    number: u64,
    bytes: u64,
}

/// An alarm as [`Journal::append`] took it.
#[derive(Debug)]
pub struct Appended {
    /// The alarm, `journaled` saying whether it reached the disk.
    pub alarm: Alarm,
    /// Its encoding (what the alerter publishes).
    pub bytes: Vec<u8>,
    /// Why it did not reach the disk, if it did not.
    pub failed: Option<JournalError>,
}

/// An open journal: the lock, the segments, the newest alarms.
#[derive(Debug)]
pub struct Journal {
    options: JournalOptions,
    /// Held (flocked) for the journal's life.
    _lock: File,
    /// On disk, oldest first; the last is the one appended to.
    segments: VecDeque<Segment>,
    /// The last segment, open for appending; `None` before the first segment, and after a
    /// write that could not be undone (the next append starts a new segment).
    current: Option<File>,
    /// The newest alarms, journalled or not, at most `options.memory_alarms`.
    recent: VecDeque<Alarm>,
    next_seq: u64,
}

impl Journal {
    /// Opens (or creates) the journal directory: takes its lock, moves a single-file journal
    /// in, deletes segments beyond the bound, reads every alarm (keeping the newest in
    /// memory) and cuts a torn tail off the last segment.
    pub fn open(options: &JournalOptions) -> Result<Self, JournalError> {
        let dir = options.dir.as_path();
        migrate_single_file(dir)?;
        if !dir.is_dir() {
            std::fs::create_dir_all(dir).map_err(io_error(dir))?;
            if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
                sync_dir(parent)?;
            }
        }
        let lock = take_lock(dir)?;
        let mut j = Self {
            options: options.clone(),
            _lock: lock,
            segments: list_segments(dir)?,
            current: None,
            recent: VecDeque::new(),
            next_seq: 1,
        };
        j.prune()?;
        let last = j.segments.len().saturating_sub(1);
        for (i, segment) in j.segments.clone().into_iter().enumerate() {
            let path = j.segment_path(segment.number);
            let bytes = std::fs::read(&path).map_err(io_error(&path))?;
            let good = read_records(&path, &bytes, |a| j.remember(a))?;
            if good != bytes.len() {
                tracing::warn!(segment = %path.display(), kept = good, dropped = bytes.len() - good, "a torn record at the end of a journal segment");
                if i == last {
                    let f = OpenOptions::new().write(true).open(&path).map_err(io_error(&path))?;
                    f.set_len(good as u64).map_err(io_error(&path))?;
                    f.sync_all().map_err(io_error(&path))?;
                    j.segments[i].bytes = good as u64;
                }
            }
        }
        if let Some(s) = j.segments.back() {
            let path = j.segment_path(s.number);
            j.current = Some(OpenOptions::new().append(true).open(&path).map_err(io_error(&path))?);
        }
        Ok(j)
    }

    /// The journal directory.
    pub fn dir(&self) -> &Path {
        &self.options.dir
    }

    /// The next sequence number.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// The bytes on disk, all segments together.
    pub fn disk_bytes(&self) -> u64 {
        self.segments.iter().map(|s| s.bytes).sum()
    }

    /// The segments' paths, oldest first.
    pub fn segment_paths(&self) -> Vec<PathBuf> {
        self.segments.iter().map(|s| self.segment_path(s.number)).collect()
    }

    /// Every alarm on disk, oldest first, read from the segments (for rebuilding state).
    pub fn replay(&self) -> impl Iterator<Item = Result<Alarm, JournalError>> + use<> {
        SegmentReader::new(self.segment_paths())
    }

    /// Appends an alarm (its `journaled` set here) and syncs it to disk; returns it with its
    /// encoding. A write that fails is undone as far as it can be, and reported in
    /// [`Appended::failed`]: the alarm is then marked not journalled, kept in memory all the
    /// same, and the next append tries the disk again. `Err` only if the alarm cannot be
    /// encoded at all.
    pub fn append(&mut self, mut alarm: Alarm) -> Result<Appended, JournalError> {
        alarm.journaled = true;
        let encode = |a: &Alarm| wmwatch_proto::encode(a).map_err(|source| JournalError::Encode { seq: a.seq, source });
        let mut bytes = encode(&alarm)?;
        let failed = self.write_record(&bytes).err();
        if failed.is_some() {
            alarm.journaled = false;
            bytes = encode(&alarm)?;
        }
        self.remember(alarm.clone());
        Ok(Appended { alarm, bytes, failed })
    }

    /// What a history query asks for: alarms with `seq > since_seq` and `time_ns >= since_ns`,
    /// optionally of one robot. The newest are taken from memory now; [`History::read`] reads
    /// older ones from the segments, without the journal (so not under its lock).
    pub fn since(&self, since_seq: u64, since_ns: u64, robot: Option<&str>) -> History {
        let filter = Filter { since_seq, since_ns, robot: robot.map(str::to_string) };
        let recent: Vec<Alarm> = self.recent.iter().filter(|a| filter.wants(a)).cloned().collect();
        let older = match self.recent.front() {
            Some(first) if since_seq.saturating_add(1) < first.seq => Some((self.segment_paths(), first.seq)),
            _ => None,
        };
        History { filter, older, recent }
    }

    fn segment_path(&self, number: u64) -> PathBuf {
        segment_file(&self.options.dir, number)
    }

    fn remember(&mut self, alarm: Alarm) {
        self.next_seq = self.next_seq.max(alarm.seq.saturating_add(1));
        if self.recent.len() >= self.options.memory_alarms.max(1) {
            self.recent.pop_front();
        }
        self.recent.push_back(alarm);
    }

    /// Writes one record (length, then `body`) to the current segment and syncs it, starting a
    /// new segment first when the current one is full (or unusable).
    fn write_record(&mut self, body: &[u8]) -> Result<(), JournalError> {
        let full = self.segments.back().is_none_or(|s| s.bytes >= self.options.segment_bytes);
        if full || self.current.is_none() {
            self.start_segment()?;
        }
        let (Some(file), Some(segment)) = (self.current.as_mut(), self.segments.back_mut()) else {
            unreachable!("start_segment leaves a current segment");
        };
        let path = segment_file(&self.options.dir, segment.number);
        let mut rec = Vec::with_capacity(4 + body.len());
        rec.extend_from_slice(&(body.len() as u32).to_le_bytes());
        rec.extend_from_slice(body);
        let written = file.write_all(&rec).and_then(|()| file.sync_data());
        if let Err(source) = written {
            // Undo a partial record, so that the segment stays readable and later records do
            // not land behind garbage; if even that fails, leave the segment for a new one.
            if file.set_len(segment.bytes).is_err() {
                self.current = None;
            }
            return Err(JournalError::Io { file: path, source });
        }
        segment.bytes += rec.len() as u64;
        Ok(())
    }

    /// Starts the next segment (synced into the directory), then deletes the oldest beyond
    /// the bound.
    fn start_segment(&mut self) -> Result<(), JournalError> {
        let number = self.segments.back().map_or(1, |s| s.number + 1);
        let path = self.segment_path(number);
        // (Not `create_new`: a segment created before a failed directory sync is empty and
        // is simply taken again.)
        let file = OpenOptions::new().create(true).append(true).open(&path).map_err(io_error(&path))?;
        let bytes = file.metadata().map_err(io_error(&path))?.len();
        sync_dir(&self.options.dir)?;
        self.segments.push_back(Segment { number, bytes });
        self.current = Some(file);
        tracing::debug!(segment = %path.display(), "new journal segment");
        if let Err(e) = self.prune() {
            // The alarm is safe either way; the next segment tries again.
            tracing::warn!(error = %e, "cannot delete an old journal segment");
        }
        Ok(())
    }

    /// Deletes the oldest segments while all of them together pass `max_bytes` (never the
    /// last), then syncs the directory.
    fn prune(&mut self) -> Result<(), JournalError> {
        let mut deleted = false;
        while self.segments.len() > 1 && self.disk_bytes() > self.options.max_bytes {
            let path = self.segment_path(self.segments[0].number);
            match std::fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(JournalError::Io { file: path, source: e }),
            }
            tracing::info!(segment = %path.display(), "deleted the oldest journal segment (journal_max_bytes)");
            self.segments.pop_front();
            deleted = true;
        }
        if deleted {
            sync_dir(&self.options.dir)?;
        }
        Ok(())
    }
}

/// Reads the records of one segment, calling `each` per alarm; returns the length of the good
/// prefix (shorter than `bytes` when the last record is torn).
fn read_records(path: &Path, bytes: &[u8], mut each: impl FnMut(Alarm)) -> Result<usize, JournalError> {
    let mut at = 0;
    while at + 4 <= bytes.len() {
        let n = u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes")) as usize;
        if at + 4 + n > bytes.len() {
            break; // torn tail
        }
        let alarm = decode_record(&bytes[at + 4..at + 4 + n]).map_err(|source| JournalError::Corrupt {
            file: path.to_path_buf(),
            offset: at,
            source,
        })?;
        each(alarm);
        at += 4 + n;
    }
    Ok(at)
}

/// An alarm of either wire version.
fn decode_record(body: &[u8]) -> Result<Alarm, DecodeError> {
    match wmwatch_proto::decode::<Alarm>(body) {
        Err(DecodeError::WrongKind { found, .. }) if found == wmwatch_proto::messages::MessageKind::AlarmV1 as u8 => {
            wmwatch_proto::decode::<AlarmV1>(body).map(Alarm::from)
        }
        other => other,
    }
}

/// `dir/alarms-<number, six digits or more>.journal`.
fn segment_file(dir: &Path, number: u64) -> PathBuf {
    dir.join(format!("{SEGMENT_PREFIX}{number:06}{SEGMENT_SUFFIX}"))
}

fn parse_segment_name(name: &str) -> Option<u64> {
    let digits = name.strip_prefix(SEGMENT_PREFIX)?.strip_suffix(SEGMENT_SUFFIX)?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// The segments in `dir`, in the order of their numbers.
fn list_segments(dir: &Path) -> Result<VecDeque<Segment>, JournalError> {
    let mut segments = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io_error(dir))? {
        let entry = entry.map_err(io_error(dir))?;
        let Some(number) = entry.file_name().to_str().and_then(parse_segment_name) else { continue };
        let bytes = entry.metadata().map_err(io_error(&entry.path()))?.len();
        segments.push(Segment { number, bytes });
    }
    segments.sort_by_key(|s| s.number);
    Ok(segments.into())
}

fn sync_dir(dir: &Path) -> Result<(), JournalError> {
    File::open(dir).and_then(|d| d.sync_all()).map_err(io_error(dir))
}

/// Takes the directory's lock (non-blocking) and writes this process's id into it.
fn take_lock(dir: &Path) -> Result<File, JournalError> {
    let path = dir.join(LOCK_FILE);
    let mut file =
        OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(io_error(&path))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let holder = std::fs::read_to_string(&path).unwrap_or_default().trim().to_string();
            return Err(JournalError::Locked { dir: dir.to_path_buf(), holder });
        }
        Err(std::fs::TryLockError::Error(source)) => return Err(JournalError::Io { file: path, source }),
    }
    // For the message of the next one that tries; best effort (a full disk must not stop
    // the alerter from starting).
    let pid = std::process::id().to_string();
    if let Err(e) = file.set_len(0).and_then(|()| file.write_all(pid.as_bytes())) {
        tracing::debug!(error = %e, lock = %path.display(), "cannot write the process id into the lock file");
    }
    Ok(file)
}

/// Turns a single-file journal at `dir` (the layout before segments) into a directory with
/// that file as its first segment. Each step is one rename, so a crash at any point leaves the
/// alarms in one place and the next start finishes the move.
fn migrate_single_file(dir: &Path) -> Result<(), JournalError> {
    let mut parked = dir.as_os_str().to_owned();
    parked.push(".");
    parked.push(MIGRATING_SUFFIX);
    let parked = PathBuf::from(parked);
    let parent = dir.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if dir.is_file() {
        std::fs::rename(dir, &parked).map_err(io_error(dir))?;
        sync_dir(parent)?;
    }
    if parked.is_file() {
        std::fs::create_dir_all(dir).map_err(io_error(dir))?;
        let first = segment_file(dir, 1);
        if first.exists() {
            // Never overwrite a segment: someone must look.
            return Err(JournalError::Io {
                file: parked,
                source: std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    format!("a single-file journal waits to be moved in, but {} exists", first.display()),
                ),
            });
        }
        std::fs::rename(&parked, &first).map_err(io_error(&parked))?;
        sync_dir(dir)?;
        sync_dir(parent)?;
        tracing::info!(journal = %dir.display(), "moved the single-file journal into the journal directory as its first segment");
    }
    Ok(())
}

/// Streams the alarms of segment files, oldest first. A segment deleted meanwhile (pruned) is
/// skipped, a torn tail ends its segment (the one being appended to may have one for a
/// moment).
#[derive(Debug)]
struct SegmentReader {
    paths: VecDeque<PathBuf>,
    alarms: std::vec::IntoIter<Alarm>,
}

impl SegmentReader {
    fn new(paths: Vec<PathBuf>) -> Self {
        Self { paths: paths.into(), alarms: Vec::new().into_iter() }
    }
}

impl Iterator for SegmentReader {
    type Item = Result<Alarm, JournalError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(a) = self.alarms.next() {
                return Some(Ok(a));
            }
            let path = self.paths.pop_front()?;
            let bytes = match std::fs::read(&path) {
                Ok(b) => b,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => return Some(Err(JournalError::Io { file: path, source: e })),
            };
            let mut alarms = Vec::new();
            if let Err(e) = read_records(&path, &bytes, |a| alarms.push(a)) {
                return Some(Err(e));
            }
            self.alarms = alarms.into_iter();
        }
    }
}

#[derive(Debug, Clone)]
struct Filter {
    since_seq: u64,
    since_ns: u64,
    robot: Option<String>,
}

impl Filter {
    fn wants(&self, a: &Alarm) -> bool {
        a.seq > self.since_seq
            && a.time_ns >= self.since_ns
            && self.robot.as_deref().is_none_or(|r| a.robot.as_str() == r)
    }
}

/// The answer to a history query, from [`Journal::since`].
#[derive(Debug)]
pub struct History {
    filter: Filter,
    /// The segments to read for alarms older than the first in memory (its seq), if the query
    /// reaches back that far.
    older: Option<(Vec<PathBuf>, u64)>,
    recent: Vec<Alarm>,
}

impl History {
    /// Whether [`read`](Self::read) reads the disk.
    pub fn reads_disk(&self) -> bool {
        self.older.is_some()
    }

    /// The alarms asked for, oldest first: those on disk older than memory (read as the
    /// iterator goes, a segment at a time), then memory's.
    pub fn alarms(self) -> impl Iterator<Item = Result<Alarm, JournalError>> {
        let History { filter, older, recent } = self;
        let (paths, first_in_memory) = older.unwrap_or_default();
        SegmentReader::new(paths)
            .filter(move |a| match a {
                Ok(a) => a.seq < first_in_memory && filter.wants(a),
                Err(_) => true,
            })
            .chain(recent.into_iter().map(Ok))
    }

    /// [`alarms`](Self::alarms), all at once.
    pub fn read(self) -> Result<Vec<Alarm>, JournalError> {
        self.alarms().collect()
    }
}

#[cfg(test)]
mod tests;
