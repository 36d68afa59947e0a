//! The durable alarm journal: every alarm is appended and synced to disk before it is
//! published, so a crash loses nothing that anyone was told about.
//!
//! File format: records back to back, each a `u32` little-endian length then the alarm in its
//! wire encoding ([`wmwatch_proto::encode`]). A torn last record (a crash mid-write) is cut
//! off when the journal is opened; anything else that does not decode is an error.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

use wmwatch_proto::messages::Alarm;

/// Problems with the journal.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum JournalError {
    /// The file could not be read, written or synced.
    #[error("journal {}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A record in the middle does not decode.
    #[error("journal {}: record at byte {offset} does not decode: {source}", file.display())]
    Corrupt {
        /// The file.
        file: PathBuf,
        /// Its offset.
        offset: usize,
        /// The cause.
        source: wmwatch_proto::DecodeError,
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

/// An open journal and every alarm in it.
#[derive(Debug)]
pub struct Journal {
    file: File,
    path: PathBuf,
    alarms: Vec<Alarm>,
}

impl Journal {
    /// Opens (or creates) the journal, reading every alarm; a torn tail is truncated.
    pub fn open(path: &Path) -> Result<Self, JournalError> {
        let io = |source| JournalError::Io { file: path.to_path_buf(), source };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(io(e)),
        };
        let mut alarms = Vec::new();
        let mut at = 0;
        while at + 4 <= bytes.len() {
            let n = u32::from_le_bytes(bytes[at..at + 4].try_into().expect("4 bytes")) as usize;
            if at + 4 + n > bytes.len() {
                break; // torn tail
            }
            let alarm = wmwatch_proto::decode::<Alarm>(&bytes[at + 4..at + 4 + n])
                .map_err(|source| JournalError::Corrupt { file: path.to_path_buf(), offset: at, source })?;
            alarms.push(alarm);
            at += 4 + n;
        }
        let mut file = OpenOptions::new().create(true).write(true).truncate(false).open(path).map_err(io)?;
        if at != bytes.len() {
            tracing::warn!(journal = %path.display(), kept = at, dropped = bytes.len() - at, "cutting a torn record off the journal's end");
        }
        file.set_len(at as u64).map_err(io)?;
        std::io::Seek::seek(&mut file, std::io::SeekFrom::End(0)).map_err(io)?;
        Ok(Self { file, path: path.to_path_buf(), alarms })
    }

    /// Every alarm, in sequence order.
    pub fn alarms(&self) -> &[Alarm] {
        &self.alarms
    }

    /// The next sequence number.
    pub fn next_seq(&self) -> u64 {
        self.alarms.last().map_or(1, |a| a.seq + 1)
    }

    /// Appends an alarm and syncs it to disk; returns its encoding (what the alerter publishes).
    pub fn append(&mut self, alarm: Alarm) -> Result<Vec<u8>, JournalError> {
        let body = wmwatch_proto::encode(&alarm).map_err(|source| JournalError::Encode { seq: alarm.seq, source })?;
        let mut rec = Vec::with_capacity(4 + body.len());
        rec.extend_from_slice(&(body.len() as u32).to_le_bytes());
        rec.extend_from_slice(&body);
        let io = |source| JournalError::Io { file: self.path.clone(), source };
        self.file.write_all(&rec).map_err(io)?;
        self.file.sync_data().map_err(io)?;
        self.alarms.push(alarm);
        rec.drain(..4);
        Ok(rec)
    }

    /// Alarms with `seq > since_seq` and `time_ns >= since_ns`, optionally of one robot.
    pub fn since(&self, since_seq: u64, since_ns: u64, robot: Option<&str>) -> impl Iterator<Item = &Alarm> {
        self.alarms
            .iter()
            .filter(move |a| a.seq > since_seq && a.time_ns >= since_ns && robot.is_none_or(|r| a.robot.as_str() == r))
    }
}

#[cfg(test)]
mod tests {
    use wmwatch_proto::messages::AlarmKind;

    use super::*;

    fn alarm(seq: u64) -> Alarm {
        Alarm {
            seq,
            kind: AlarmKind::Raised,
            robot: "r".parse().unwrap(),
            episode: "e".parse().unwrap(),
            score: "wm_uncertainty".into(),
            filtered: 1.0,
            threshold: 0.5,
            alpha: 0.15,
            step: seq,
            capture_time_ns: 0,
            time_ns: seq * 10,
        }
    }

    #[test]
    fn survives_reopening_and_a_torn_tail() {
        // Removed when the test ends.
        let scratch_dir = tempfile::Builder::new().prefix("wmwatch-journal-").tempdir().unwrap();
        let path = scratch_dir.path().join("j.bin");
        let mut j = Journal::open(&path).unwrap();
        assert_eq!(j.next_seq(), 1);
        for s in 1..=3 {
            j.append(alarm(s)).unwrap();
        }
        drop(j);
        // A crash mid-write: half a record at the end.
        let mut bytes = std::fs::read(&path).unwrap();
        let good = bytes.len();
        bytes.extend_from_slice(&[40, 0, 0, 0, 1, 2, 3]);
        std::fs::write(&path, &bytes).unwrap();
        let mut j = Journal::open(&path).unwrap();
        assert_eq!(j.alarms().iter().map(|a| a.seq).collect::<Vec<_>>(), vec![1, 2, 3]);
        assert_eq!(std::fs::metadata(&path).unwrap().len() as usize, good);
        j.append(alarm(4)).unwrap();
        assert_eq!(j.since(2, 0, None).map(|a| a.seq).collect::<Vec<_>>(), vec![3, 4]);
        assert_eq!(j.since(0, 30, Some("r")).count(), 2);
        // Another robot's alarm is not "r"'s.
        j.append(Alarm { robot: "other".parse().unwrap(), ..alarm(5) }).unwrap();
        assert_eq!(j.since(0, 30, Some("r")).count(), 2);
        drop(j);
        assert_eq!(Journal::open(&path).unwrap().next_seq(), 6);
        // A corrupt record in the middle is an error, not silently skipped.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[5] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap();
        assert!(matches!(Journal::open(&path), Err(JournalError::Corrupt { offset: 0, .. })));
    }
}
