//! A full disk does not stop the alarms: with the journal on a 64 KiB tmpfs filled up, alarms
//! still arrive over Zenoh, marked not journalled, each failed write is counted and the
//! health gauge drops to 0; once space is freed, journalling resumes. The history serves
//! every alarm (the unjournalled ones from memory, saying so) and the journal on disk holds
//! exactly the journalled ones.
//!
//! Needs root (it mounts a tmpfs). Without root it fails when `CI` is set and is skipped, saying
//! so, otherwise.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod support;

use std::io::Write;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use wmwatch_alerter::AlerterConfig;
use wmwatch_proto::keys::{self, Leaf};
use wmwatch_proto::messages::{Alarm, AlarmKind};
use wmwatch_runtime::metrics::{new_registry, render, sample};
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_test_support::free_port;

/// A tmpfs mounted on a directory, unmounted when dropped (when the test fails, too).
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Self {
        let out = Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"]).arg(dir).output();
        match out {
            Ok(o) if o.status.success() => Self(dir.to_path_buf()),
            Ok(o) => panic!("mount -t tmpfs on {}: {}", dir.display(), String::from_utf8_lossy(&o.stderr)),
            Err(e) => panic!("cannot run mount: {e}"),
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let umount = |lazy: bool| {
            let mut c = Command::new("umount");
            if lazy {
                c.arg("-l");
            }
            c.arg(&self.0).status().is_ok_and(|s| s.success())
        };
        // On a failed test the alerter may still hold files there: detach it lazily then.
        if !umount(false) && !umount(true) {
            eprintln!("cannot unmount the tmpfs on {}", self.0.display());
        }
    }
}

fn journal_metrics(registry: &wmwatch_runtime::SharedRegistry) -> (f64, f64) {
    let text = render(registry);
    (
        sample(&text, "wmwatch_alerter_journal_errors_total").unwrap_or_else(|| panic!("{text}")),
        sample(&text, "wmwatch_alerter_journal_healthy").unwrap_or_else(|| panic!("{text}")),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn alarms_go_on_when_the_journal_disk_is_full_and_journalling_resumes() {
    if std::fs::metadata("/proc/self").unwrap().uid() != 0 {
        assert!(
            std::env::var_os("CI").is_none(),
            "full_disk needs root to mount a tmpfs for the journal, and CI is set: run the tests as root"
        );
        eprintln!("SKIPPED full_disk: needs root to mount a tmpfs for the journal");
        return;
    }
    // Removed when the test ends, after the tmpfs is unmounted (dropped in reverse order).
    let scratch = tempfile::Builder::new().prefix("wmwatch-alerter-full-").tempdir().unwrap();
    let dir = scratch.path();
    let journal_dir = dir.join("journal");
    std::fs::create_dir(&journal_dir).unwrap();
    let _tmpfs = Tmpfs::mount(&journal_dir, "64k");

    let port = free_port();
    let hub = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let fleet: wmwatch_proto::FleetId = format!("fd{}", std::process::id()).parse().unwrap();
    // Every score sample flips the alarm (window 1, no hold before a clear): one alarm each.
    let cfg = AlerterConfig {
        clear_after_s: 0.0,
        journal_segment_bytes: 4096,
        journal_max_bytes: 16384,
        ..support::config(dir, "journal", &fleet, port)
    };
    let registry = new_registry();
    let shutdown = Shutdown::new();
    let task = tokio::spawn(wmwatch_alerter::run(cfg.clone(), registry.clone(), shutdown.clone()));
    let alarms = hub.declare_subscriber(keys::fleet_key(&fleet, Leaf::Alarm)).await.unwrap();
    let key = keys::robot_key(&fleet, &"r1".parse().unwrap(), Leaf::Score);
    let mut step = 0u64;
    let mut published: Vec<Alarm> = Vec::new();
    // The next alarm: score samples on the other side of the threshold than the last alarm,
    // until the alerter (which may join late) answers with one.
    let mut next = async |published: &mut Vec<Alarm>| -> Alarm {
        let raise = published.last().is_none_or(|a| a.kind != AlarmKind::Raised);
        for _ in 0..100 {
            let sample = support::score("r1", step, if raise { 9.0 } else { 0.1 });
            hub.put(&key, wmwatch_proto::encode(&sample).unwrap()).await.unwrap();
            step += 1;
            if let Some(a) = support::next_alarm(&alarms, Duration::from_millis(200)).await {
                published.push(a.clone());
                return a;
            }
        }
        panic!("no alarm after 100 score samples");
    };

    let first = next(&mut published).await;
    assert!(first.journaled, "{first:?}");
    assert_eq!(journal_metrics(&registry), (0.0, 1.0));

    // Fill the disk.
    let filler_path = journal_dir.join("filler");
    let mut filler = std::fs::File::create(&filler_path).unwrap();
    let full = loop {
        if let Err(e) = filler.write_all(&[0xee; 4096]).and_then(|()| filler.sync_all()) {
            break e;
        }
    };
    assert_eq!(full.raw_os_error(), Some(28), "ENOSPC: {full}");
    drop(filler);
    // Alarms go on; once the journal's last page is used up, they are not journalled.
    let unjournaled = loop {
        let a = next(&mut published).await;
        assert!(published.len() < 200, "every alarm was journalled on a full disk");
        if !a.journaled {
            break a;
        }
    };
    let more = next(&mut published).await;
    assert!(!more.journaled, "still full: {more:?}");
    let failed = published.iter().filter(|a| !a.journaled).count();
    assert_eq!(failed, 2);
    assert_eq!(journal_metrics(&registry), (failed as f64, 0.0));

    // Space again: journalling resumes at the next alarm.
    std::fs::remove_file(&filler_path).unwrap();
    let resumed = next(&mut published).await;
    assert!(resumed.journaled, "{resumed:?}");
    assert_eq!(journal_metrics(&registry), (failed as f64, 1.0));
    let seqs: Vec<u64> = published.iter().map(|a| a.seq).collect();
    assert_eq!(seqs, (1..=published.len() as u64).collect::<Vec<_>>(), "one number each, in order");
    assert_eq!(unjournaled.seq + 1, more.seq);
    eprintln!(
        "{} alarms: the disk was full from #{} ({} not journalled, {failed} write errors counted)",
        published.len(),
        unjournaled.seq,
        failed
    );

    // The history has every alarm, each saying whether it is journalled.
    let replies = hub
        .get(format!("{}?since_seq=0", keys::alarm_history_key(&fleet)).as_str())
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(Duration::from_secs(10))
        .await
        .unwrap();
    let mut history = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        history.push(wmwatch_proto::decode::<Alarm>(&reply.result().unwrap().payload().to_bytes()).unwrap());
    }
    assert_eq!(history, published);

    shutdown.trigger();
    tokio::time::timeout(Duration::from_secs(20), task).await.unwrap().unwrap().unwrap();
    // On disk: exactly the journalled ones.
    let journal = wmwatch_alerter::journal::Journal::open(&cfg.journal_options()).unwrap();
    let on_disk: Vec<u64> = journal.replay().map(|a| a.unwrap().seq).collect();
    let journaled: Vec<u64> = published.iter().filter(|a| a.journaled).map(|a| a.seq).collect();
    assert_eq!(on_disk, journaled);
    drop(journal);
}
