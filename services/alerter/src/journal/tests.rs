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
        journaled: false,
    }
}

/// Removed when the test ends.
fn scratch() -> tempfile::TempDir {
    tempfile::Builder::new().prefix("wmwatch-journal-").tempdir().unwrap()
}

fn seqs<'a>(alarms: impl IntoIterator<Item = &'a Alarm>) -> Vec<u64> {
    alarms.into_iter().map(|a| a.seq).collect()
}

fn replayed(j: &Journal) -> Vec<u64> {
    j.replay().map(|a| a.unwrap().seq).collect()
}

#[test]
fn survives_reopening_and_a_torn_tail() {
    let scratch_dir = scratch();
    let options = JournalOptions::new(scratch_dir.path().join("j"));
    let mut j = Journal::open(&options).unwrap();
    assert_eq!(j.next_seq(), 1);
    for s in 1..=3 {
        let a = j.append(alarm(s)).unwrap();
        assert!(a.failed.is_none() && a.alarm.journaled);
        assert_eq!(wmwatch_proto::decode::<Alarm>(&a.bytes).unwrap(), a.alarm);
    }
    drop(j);
    let path = options.dir.join("alarms-000001.journal");
    // A crash mid-write: half a record at the end.
    let mut bytes = std::fs::read(&path).unwrap();
    let good = bytes.len();
    bytes.extend_from_slice(&[40, 0, 0, 0, 1, 2, 3]);
    std::fs::write(&path, &bytes).unwrap();
    let mut j = Journal::open(&options).unwrap();
    assert_eq!(replayed(&j), vec![1, 2, 3]);
    assert_eq!(std::fs::metadata(&path).unwrap().len() as usize, good);
    j.append(alarm(4)).unwrap();
    assert_eq!(seqs(&j.since(2, 0, None).read().unwrap()), vec![3, 4]);
    assert_eq!(j.since(0, 30, Some("r")).read().unwrap().len(), 2);
    // Another robot's alarm is not "r"'s.
    j.append(Alarm { robot: "other".parse().unwrap(), ..alarm(5) }).unwrap();
    assert_eq!(j.since(0, 30, Some("r")).read().unwrap().len(), 2);
    drop(j);
    assert_eq!(Journal::open(&options).unwrap().next_seq(), 6);
    // A corrupt record in the middle is an error, not silently skipped.
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[5] ^= 0xff;
    std::fs::write(&path, &bytes).unwrap();
    assert!(matches!(Journal::open(&options), Err(JournalError::Corrupt { offset: 0, .. })));
}

#[test]
fn segments_rotate_the_oldest_go_and_history_reads_the_disk_past_memory() {
    let scratch_dir = scratch();
    let record = 4 + wmwatch_proto::encode(&alarm(1)).unwrap().len() as u64;
    // Two records a segment, at most seven records in all: three full segments and the one
    // being written.
    let options = JournalOptions {
        segment_bytes: 2 * record,
        max_bytes: 7 * record,
        memory_alarms: 3,
        ..JournalOptions::new(scratch_dir.path().join("j"))
    };
    let mut j = Journal::open(&options).unwrap();
    for s in 1..=20 {
        j.append(alarm(s)).unwrap();
    }
    let names: Vec<String> =
        j.segment_paths().iter().map(|p| p.file_name().unwrap().to_string_lossy().into()).collect();
    // 20 records, two a segment: segments 1..=10; 7 records' worth kept: 7, 8, 9 (full) and 10.
    assert_eq!(
        names,
        ["alarms-000007.journal", "alarms-000008.journal", "alarms-000009.journal", "alarms-000010.journal"]
    );
    let mut on_disk: Vec<_> = std::fs::read_dir(&options.dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    on_disk.sort();
    assert_eq!(on_disk.len(), 5, "four segments and the lock file: {on_disk:?}");
    assert_eq!(j.disk_bytes(), 8 * record);
    assert_eq!(replayed(&j), (13..=20).collect::<Vec<_>>());
    // Memory holds the newest three; asking further back reads the segments.
    let h = j.since(17, 0, None);
    assert!(!h.reads_disk());
    assert_eq!(seqs(&h.read().unwrap()), vec![18, 19, 20]);
    let h = j.since(0, 0, None);
    assert!(h.reads_disk());
    assert_eq!(seqs(&h.read().unwrap()), (13..=20).collect::<Vec<_>>());
    assert_eq!(seqs(&j.since(14, 0, None).read().unwrap()), (15..=20).collect::<Vec<_>>());
    assert_eq!(seqs(&j.since(0, 160, None).read().unwrap()), (16..=20).collect::<Vec<_>>());
    // While running, the bound is kept at each new segment, so the total passes it by up to a
    // segment; opening keeps it at once (the oldest segment goes). Numbering goes on.
    drop(j);
    let mut j = Journal::open(&options).unwrap();
    assert_eq!(j.next_seq(), 21);
    assert_eq!(seqs(&j.since(0, 0, None).read().unwrap()), (15..=20).collect::<Vec<_>>());
    j.append(alarm(21)).unwrap();
    assert_eq!(j.segment_paths().len(), 4);
    // A smaller bound takes effect at the next open.
    drop(j);
    let j = Journal::open(&JournalOptions { max_bytes: 2 * record, ..options }).unwrap();
    assert_eq!(replayed(&j), vec![21]);
}

#[test]
fn a_single_file_journal_of_before_is_moved_in_and_read() {
    let scratch_dir = scratch();
    let path = scratch_dir.path().join("alarms.journal");
    // The layout before segments: version-1 records in one file at the journal's path.
    let mut old = Vec::new();
    for s in 1..=3 {
        let a = alarm(s);
        let v1 = AlarmV1 {
            seq: a.seq,
            kind: a.kind,
            robot: a.robot,
            episode: a.episode,
            score: a.score,
            filtered: a.filtered,
            threshold: a.threshold,
            alpha: a.alpha,
            step: a.step,
            capture_time_ns: a.capture_time_ns,
            time_ns: a.time_ns,
        };
        let body = wmwatch_proto::encode(&v1).unwrap();
        old.extend_from_slice(&(body.len() as u32).to_le_bytes());
        old.extend_from_slice(&body);
    }
    std::fs::write(&path, &old).unwrap();
    let options = JournalOptions::new(&path);
    let mut j = Journal::open(&options).unwrap();
    assert!(path.is_dir());
    assert_eq!(std::fs::read(path.join("alarms-000001.journal")).unwrap(), old);
    let history = j.since(0, 0, None).read().unwrap();
    assert_eq!(seqs(&history), vec![1, 2, 3]);
    assert!(history.iter().all(|a| a.journaled), "version-1 alarms were journalled");
    assert_eq!(j.next_seq(), 4);
    j.append(alarm(4)).unwrap();
    drop(j);
    assert_eq!(replayed(&Journal::open(&options).unwrap()), vec![1, 2, 3, 4]);

    // A crash between the two renames: the file is parked beside the directory-to-be.
    let path = scratch_dir.path().join("other.journal");
    std::fs::write(scratch_dir.path().join("other.journal.single-file"), &old).unwrap();
    let j = Journal::open(&JournalOptions::new(&path)).unwrap();
    assert_eq!(replayed(&j), vec![1, 2, 3]);
    assert!(!scratch_dir.path().join("other.journal.single-file").exists());
}

#[test]
fn a_second_journal_on_the_directory_is_refused_while_the_first_is_open() {
    let scratch_dir = scratch();
    let options = JournalOptions::new(scratch_dir.path().join("j"));
    let first = Journal::open(&options).unwrap();
    match Journal::open(&options) {
        Err(e @ JournalError::Locked { .. }) => {
            let text = e.to_string();
            assert!(text.contains(&options.dir.display().to_string()), "{text}");
            assert!(text.contains(&format!("process {}", std::process::id())), "{text}");
        }
        other => panic!("a second journal opened: {other:?}"),
    }
    drop(first);
    Journal::open(&options).unwrap();
}

#[test]
fn a_failed_write_is_reported_and_kept_in_memory_and_the_next_goes_to_a_new_segment() {
    let scratch_dir = scratch();
    let record = 4 + wmwatch_proto::encode(&alarm(1)).unwrap().len() as u64;
    let options = JournalOptions { segment_bytes: record, ..JournalOptions::new(scratch_dir.path().join("j")) };
    let mut j = Journal::open(&options).unwrap();
    j.append(alarm(1)).unwrap();
    // The next segment is a full disk: /dev/full refuses every write with ENOSPC, and cannot
    // be cut back either.
    let full = options.dir.join("alarms-000002.journal");
    std::os::unix::fs::symlink("/dev/full", &full).unwrap();
    let a = j.append(alarm(2)).unwrap();
    let e = a.failed.expect("the write to /dev/full failed");
    assert!(matches!(&e, JournalError::Io { source, .. } if source.raw_os_error() == Some(28)), "{e}");
    assert!(!a.alarm.journaled);
    assert!(!wmwatch_proto::decode::<Alarm>(&a.bytes).unwrap().journaled, "the published bytes say so too");
    // The disk "recovers": the next alarm goes to a new segment.
    std::fs::remove_file(&full).unwrap();
    let a = j.append(alarm(3)).unwrap();
    assert!(a.failed.is_none() && a.alarm.journaled);
    assert!(options.dir.join("alarms-000003.journal").exists());
    let history = j.since(0, 0, None).read().unwrap();
    assert_eq!(history.iter().map(|a| (a.seq, a.journaled)).collect::<Vec<_>>(), [(1, true), (2, false), (3, true)]);
    assert_eq!(replayed(&j), vec![1, 3]);
    drop(j);
    let j = Journal::open(&options).unwrap();
    assert_eq!((replayed(&j), j.next_seq()), (vec![1, 3], 4));
}
