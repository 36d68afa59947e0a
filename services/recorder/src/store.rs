//! The clips on disk: `<dir>/<robot>/<alarm seq>.mcap`, bounded in bytes, oldest removed first.
//!
//! Clips already in the folder when the recorder starts count against the bound (ordered by
//! modification time); temporary files a crash left (`*.mcap.tmp`) are removed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

/// The clip folder and what it holds.
#[derive(Debug)]
pub struct ClipStore {
    dir: PathBuf,
    max_bytes: u64,
    /// Oldest first: (order, robot, seq) -> bytes.
    clips: BTreeMap<(u128, u64), (String, u64, u64)>,
    next: u64,
    total: u64,
}

/// A clip the bound removed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Removed {
    /// Robot.
    pub robot: String,
    /// Alarm sequence number.
    pub seq: u64,
    /// Bytes freed.
    pub bytes: u64,
}

impl ClipStore {
    /// Opens (creating) `dir`, taking stock of the clips in it and applying the bound.
    pub fn open(dir: &Path, max_bytes: u64) -> anyhow::Result<(Self, Vec<Removed>)> {
        std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("clips folder {}: {e}", dir.display()))?;
        let mut store = Self { dir: dir.to_path_buf(), max_bytes, clips: BTreeMap::new(), next: 0, total: 0 };
        let mut found = Vec::new();
        for robot in std::fs::read_dir(dir).map_err(|e| anyhow::anyhow!("clips folder {}: {e}", dir.display()))? {
            // An entry that cannot be read is left out (and not counted), not a reason to stop.
            let Ok(robot) = robot else { continue };
            if !robot.file_type().is_ok_and(|t| t.is_dir()) {
                continue;
            }
            let Some(name) = robot.file_name().to_str().map(str::to_string) else { continue };
            let Ok(files) = std::fs::read_dir(robot.path()) else {
                tracing::warn!(folder = %robot.path().display(), "cannot read a robot's clip folder; its clips are not counted");
                continue;
            };
            for f in files {
                let Ok(f) = f else { continue };
                let path = f.path();
                let file = f.file_name().to_string_lossy().to_string();
                if file.ends_with(".mcap.tmp") {
                    let _ = std::fs::remove_file(&path);
                    continue;
                }
                let Some(seq) = file.strip_suffix(".mcap").and_then(|s| s.parse::<u64>().ok()) else { continue };
                let Ok(meta) = f.metadata() else { continue };
                let at = meta.modified().unwrap_or(SystemTime::UNIX_EPOCH);
                let at = at.duration_since(SystemTime::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
                found.push((at, name.clone(), seq, meta.len()));
            }
        }
        found.sort();
        for (at, robot, seq, bytes) in found {
            store.insert(at, robot, seq, bytes);
        }
        let removed = store.enforce();
        Ok((store, removed))
    }

    fn insert(&mut self, at: u128, robot: String, seq: u64, bytes: u64) {
        self.clips.insert((at, self.next), (robot, seq, bytes));
        self.next += 1;
        self.total += bytes;
    }

    /// Where the clip of `robot`'s alarm `seq` goes (its folder created).
    pub fn path_for(&self, robot: &str, seq: u64) -> std::io::Result<PathBuf> {
        let d = self.dir.join(robot);
        std::fs::create_dir_all(&d)?;
        Ok(d.join(format!("{seq}.mcap")))
    }

    /// Removes the oldest clips until `bytes` more fit within the bound (all of them, when
    /// `bytes` alone is more than the bound).
    pub fn make_room(&mut self, bytes: u64) -> Vec<Removed> {
        let mut removed = Vec::new();
        while self.total + bytes > self.max_bytes && !self.clips.is_empty() {
            removed.extend(self.remove_oldest());
        }
        removed
    }

    /// Stops counting `robot`'s clip `seq` (its file is about to be replaced: an alarm number
    /// given again, by a journal started over), so that it is not counted twice.
    pub fn forget(&mut self, robot: &str, seq: u64) {
        let key = self.clips.iter().find(|(_, (r, s, _))| r == robot && *s == seq).map(|(k, _)| *k);
        if let Some(k) = key
            && let Some((_, _, bytes)) = self.clips.remove(&k)
        {
            self.total -= bytes;
        }
    }

    /// Whether `bytes` fit within the bound at all.
    pub fn fits(&self, bytes: u64) -> bool {
        bytes <= self.max_bytes
    }

    /// Counts a clip just written, then removes the oldest while over the bound (the new one
    /// too, if it alone is larger).
    pub fn add(&mut self, robot: &str, seq: u64, bytes: u64) -> Vec<Removed> {
        let at = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
        // Never before a clip already counted.
        let at = self.clips.keys().next_back().map_or(at, |&(last, _)| at.max(last));
        self.insert(at, robot.to_string(), seq, bytes);
        self.enforce()
    }

    fn enforce(&mut self) -> Vec<Removed> {
        let mut removed = Vec::new();
        while self.total > self.max_bytes && !self.clips.is_empty() {
            removed.extend(self.remove_oldest());
        }
        removed
    }

    fn remove_oldest(&mut self) -> Option<Removed> {
        let (_, (robot, seq, bytes)) = self.clips.pop_first()?;
        self.total -= bytes;
        let path = self.dir.join(&robot).join(format!("{seq}.mcap"));
        if let Err(e) = std::fs::remove_file(&path)
            && e.kind() != std::io::ErrorKind::NotFound
        {
            tracing::warn!(file = %path.display(), error = %e, "cannot remove a clip past the disk bound");
        }
        Some(Removed { robot, seq, bytes })
    }

    /// Bytes of the clips held.
    pub fn bytes(&self) -> u64 {
        self.total
    }

    /// Clips held.
    pub fn len(&self) -> usize {
        self.clips.len()
    }

    /// Whether no clip is held.
    pub fn is_empty(&self) -> bool {
        self.clips.is_empty()
    }

    /// The file of `robot`'s clip `seq`, if it is held.
    pub fn path_if_held(&self, robot: &str, seq: u64) -> Option<PathBuf> {
        let held = self.clips.values().any(|(r, s, _)| r == robot && *s == seq);
        held.then(|| self.dir.join(robot).join(format!("{seq}.mcap")))
    }

    /// The bytes of `robot`'s clip `seq`, if it is held.
    pub fn read(&self, robot: &str, seq: u64) -> Option<std::io::Result<Vec<u8>>> {
        self.path_if_held(robot, seq).map(std::fs::read)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// As the recorder does: room first, then the file, then counted.
    fn put(store: &mut ClipStore, robot: &str, seq: u64, bytes: usize) -> Vec<Removed> {
        let mut removed = store.make_room(bytes as u64);
        let p = store.path_for(robot, seq).unwrap();
        std::fs::write(&p, vec![7u8; bytes]).unwrap();
        removed.extend(store.add(robot, seq, bytes as u64));
        removed
    }

    fn files(dir: &Path) -> usize {
        walk(dir).len()
    }

    fn walk(dir: &Path) -> Vec<PathBuf> {
        let mut out = Vec::new();
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() { out.extend(walk(&p)) } else { out.push(p) }
        }
        out
    }

    #[test]
    fn the_disk_bound_removes_the_oldest_clips_first_and_holds_across_a_restart() {
        let d = tempfile::tempdir().unwrap();
        let (mut s, removed) = ClipStore::open(d.path(), 1000).unwrap();
        assert!(removed.is_empty() && s.is_empty());
        for seq in 1..=3 {
            assert!(put(&mut s, "a", seq, 300).is_empty());
        }
        assert_eq!(put(&mut s, "a", 4, 300).iter().map(|r| r.seq).collect::<Vec<_>>(), vec![1]);
        // 4 x 300 > 1000: the first went.
        assert_eq!(s.len(), 3);
        assert_eq!(s.bytes(), 900);
        assert!(s.read("a", 1).is_none());
        assert_eq!(s.read("a", 4).unwrap().unwrap().len(), 300);
        let removed = put(&mut s, "b", 9, 500);
        assert_eq!(removed.iter().map(|r| r.seq).collect::<Vec<_>>(), vec![2, 3]);
        assert_eq!(files(d.path()), 2);
        // A leftover temporary file, and a reopening with a smaller bound.
        std::fs::write(d.path().join("a").join("5.mcap.tmp"), b"half").unwrap();
        drop(s);
        let (s, removed) = ClipStore::open(d.path(), 600).unwrap();
        assert_eq!(removed.len(), 1, "{removed:?}");
        assert_eq!(s.len(), 1);
        assert_eq!(files(d.path()), 1, "the temporary file is gone too");
        // An alarm number given again (a journal started over) replaces its clip, counted once.
        let (mut s, _) = ClipStore::open(d.path(), 600).unwrap();
        let before = s.bytes();
        s.forget("b", 9);
        put(&mut s, "b", 9, 400);
        assert_eq!((s.len(), s.bytes()), (1, 400), "was {before}");
        assert_eq!(walk(d.path()).iter().map(|p| std::fs::metadata(p).unwrap().len()).sum::<u64>(), 400);
        // A flood of clips never holds more than the bound.
        let (mut s, _) = ClipStore::open(d.path(), 2000).unwrap();
        for seq in 100..300 {
            put(&mut s, "c", seq, 170);
            assert!(s.bytes() <= 2000);
            let on_disk: u64 = walk(d.path()).iter().map(|p| std::fs::metadata(p).unwrap().len()).sum();
            assert_eq!(on_disk, s.bytes());
        }
    }
}
