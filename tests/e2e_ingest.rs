//! The ingest service as its own process: frames reach a subscriber in this process through
//! shared memory, metrics are served over HTTP, and after a `kill -9` and a restart the
//! subscriber picks the new stream up (its sequence starts again) without being restarted.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::process::{Command, Stdio};
use std::time::Duration;

use wmwatch_runtime::metrics::sample;
use wmwatch_shm::frames::{FrameSubscriber, ShmConfig};
use wmwatch_tests::{ChildGuard, bin, free_port, scrape, unique_fleet, wait_for};

fn spawn_ingest(fleet: &str, metrics_port: u16, zenoh_port: u16) -> ChildGuard {
    let child = Command::new(bin("wmwatch"))
        .args(["ingest", "--source", "pattern", "--robots", "2", "--fps", "50", "--fleet", fleet])
        .args(["--metrics-listen", &format!("127.0.0.1:{metrics_port}")])
        .args(["--zenoh-connect", &format!("tcp/127.0.0.1:{zenoh_port}"), "--zenoh-listen", "tcp/127.0.0.1:0"])
        .stdin(Stdio::null())
        .spawn()
        .expect("spawn wmwatch ingest");
    ChildGuard(child)
}

#[test]
fn ingest_process_feeds_shared_memory_survives_kill_9_and_restart() {
    let fleet = unique_fleet("ingest");
    // This subscriber creates the service, with a queue of 2.5 s at 50 fps instead of the
    // default 80 ms: a test thread descheduled for a while on a loaded machine loses no frame,
    // so a gap below is the ingest's (the ingest process asks for the default, which is less).
    let mut sub =
        FrameSubscriber::open(&fleet, &ShmConfig { subscriber_buffer: 128, ..ShmConfig::default() }, None).unwrap();
    let (metrics_port, zenoh_port) = (free_port(), free_port());
    let mut ingest = spawn_ingest(fleet.as_str(), metrics_port, zenoh_port);

    let mut seen = std::collections::BTreeMap::<String, Vec<u64>>::new();
    let take = |sub: &mut FrameSubscriber, seen: &mut std::collections::BTreeMap<String, Vec<u64>>, n: usize| {
        let start: usize = seen.values().map(Vec::len).sum();
        wait_for("frames from the ingest process", Duration::from_secs(60), || {
            while let Some(r) = sub.receive().unwrap() {
                assert_eq!(r.view().shape().height, 128);
                seen.entry(r.header().robot().unwrap().to_string()).or_default().push(r.header().sequence);
            }
            (seen.values().map(Vec::len).sum::<usize>() >= start + n).then_some(())
        });
    };
    take(&mut sub, &mut seen, 40);
    assert_eq!(seen.keys().collect::<Vec<_>>(), vec!["pattern-0", "pattern-1"]);
    for seqs in seen.values() {
        assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "no gaps at 50 fps: {seqs:?}");
    }
    let text = wait_for("metrics endpoint", Duration::from_secs(30), || scrape(metrics_port));
    assert!(sample(&text, r#"wmwatch_ingest_frames_published_total{robot="pattern-0"}"#).unwrap() >= 1.0, "{text}");

    // kill -9: no clean-up happens in the child.
    // SAFETY: kill(2) on the pid of a child we own.
    unsafe { libc::kill(ingest.0.id() as i32, libc::SIGKILL) };
    ingest.0.wait().unwrap();
    seen.clear();
    let _restarted = spawn_ingest(fleet.as_str(), metrics_port, zenoh_port);
    take(&mut sub, &mut seen, 20);
    for (robot, seqs) in &seen {
        assert!(seqs.contains(&0) || seqs[0] < 30, "{robot}: restarted stream starts again near 0: {seqs:?}");
    }
}
