//! Zero-copy proof: a publisher in another process writes a frame in place; the subscriber
//! here reads it, and both sides' payload addresses resolve (through /proc/<pid>/maps) to the
//! same offset of the same shared-memory file. Same file and offset means the same physical
//! bytes: the transport made no copy.
//!
//! Also: a subscriber that falls behind counts the frames it lost, and malformed frames are
//! dropped with a reason while later good frames still arrive.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use wmwatch_proto::shm::{FrameHeader, FrameShape};
use wmwatch_proto::{EpisodeId, FleetId, RobotId};
use wmwatch_shm::frames::{FrameMeta, FramePublisher, FrameSubscriber, ShmConfig, SubscriberMetrics};

const SHAPE: FrameShape = FrameShape { views: 2, height: 128, width: 128, state_dim: 2, action_dim: 2 };

/// (file path, offset within the file) of an address in this process.
fn mapping_of(addr: usize) -> Option<(String, u64)> {
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    for line in maps.lines() {
        let mut f = line.split_whitespace();
        let range = f.next()?;
        let _perms = f.next()?;
        let offset = u64::from_str_radix(f.next()?, 16).ok()?;
        let (_dev, _inode) = (f.next()?, f.next()?);
        let path = f.next().unwrap_or("").to_string();
        let (a, b) = range.split_once('-')?;
        let (a, b) = (usize::from_str_radix(a, 16).ok()?, usize::from_str_radix(b, 16).ok()?);
        if (a..b).contains(&addr) {
            return Some((path, offset + (addr - a) as u64));
        }
    }
    None
}

fn checksum(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf29ce484222325u64, |h, b| (h ^ *b as u64).wrapping_mul(0x100000001b3))
}

/// Limits of the zero-copy proof's service: a queue longer than the child's 5 frames, so that a
/// subscriber descheduled for a while on a loaded machine loses none of them. Both processes
/// ask for the same.
fn roomy() -> ShmConfig {
    ShmConfig { subscriber_buffer: 8, ..ShmConfig::default() }
}

fn unique_fleet(tag: &str) -> FleetId {
    FleetId::new(format!("t{}-{tag}-{}", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000)).unwrap()
}

/// Runs only as the child of `subscriber_reads_the_publishers_bytes_in_place`.
#[test]
fn child_publisher() {
    let Ok(fleet) = std::env::var("WMWATCH_ZC_FLEET") else { return };
    let fleet: FleetId = fleet.parse().unwrap();
    let robot: RobotId = "zc-robot".parse().unwrap();
    let episode: EpisodeId = "ep-0".parse().unwrap();
    let mut publisher = FramePublisher::create(&fleet, &robot, SHAPE, &roomy()).unwrap();
    let mut delivered = 0;
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    let mut step = 0u64;
    while delivered < 5 && std::time::Instant::now() < deadline {
        let sent = publisher
            .publish_with::<()>(|w| {
                for v in 0..SHAPE.views as usize {
                    for (i, b) in w.view_mut(v).iter_mut().enumerate() {
                        b.write((i as u64 * 31 + step * 7 + v as u64) as u8);
                    }
                }
                w.write_vectors(&[step as f32, 1.0], &[0.5, -0.5]);
                Ok(Some(FrameMeta { episode: episode.clone(), step, capture_time_ns: 1 }))
            })
            .unwrap()
            .unwrap();
        if sent.subscribers > 0 {
            // Checksum what this process wrote, read back through its own mapping.
            // SAFETY: `payload_addr` and `bytes` describe the slot this publisher just filled; the
            // publisher (and its data segment) lives to the end of this function and nothing
            // writes the slot while it is read here.
            let bytes = unsafe { std::slice::from_raw_parts(sent.payload_addr as *const u8, sent.bytes) };
            let (path, off) = mapping_of(sent.payload_addr).expect("payload is mapped");
            println!("SENT {} {} {} {}", sent.sequence, path, off, checksum(bytes));
            delivered += 1;
        }
        step += 1;
        std::thread::sleep(Duration::from_millis(20));
    }
    // The publisher (and its segment) lives until the parent has read every frame and closes
    // this process's stdin.
    std::io::copy(&mut std::io::stdin(), &mut std::io::sink()).unwrap();
}

#[test]
fn subscriber_reads_the_publishers_bytes_in_place() {
    let fleet = unique_fleet("zc");
    let mut sub = FrameSubscriber::open(&fleet, &roomy(), None).unwrap();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_publisher", "--nocapture", "--test-threads=1"])
        .env("WMWATCH_ZC_FLEET", fleet.as_str())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();

    let mut seen = std::collections::HashMap::new();
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    while seen.len() < 5 && std::time::Instant::now() < deadline {
        if let Some(r) = sub.receive_timeout(Duration::from_millis(100), Duration::from_millis(1)).unwrap() {
            let view = r.view();
            let (path, off) = mapping_of(r.payload_addr()).expect("received payload is mapped");
            assert!(path.starts_with("/dev/shm/"), "payload lives in {path:?}, not in shared memory");
            assert_eq!(view.state().next(), Some(r.header().step as f32));
            seen.insert(r.header().sequence, (path, off, checksum(view.payload())));
        }
    }
    drop(child.stdin.take());
    let out = child.stdout.take().unwrap();
    let lines: Vec<String> = BufReader::new(out)
        .lines()
        .map(|l| l.unwrap())
        .filter_map(|l| l.find("SENT ").map(|at| l[at..].to_string()))
        .collect();
    assert!(child.wait().unwrap().success());
    assert_eq!(lines.len(), 5, "child output: {lines:?}");
    let mut matched = 0;
    for l in &lines {
        let p: Vec<&str> = l.split_whitespace().collect();
        let seq: u64 = p[1].parse().unwrap();
        let theirs = (p[2].to_string(), p[3].parse::<u64>().unwrap(), p[4].parse::<u64>().unwrap());
        if let Some(ours) = seen.get(&seq) {
            assert_eq!(ours, &theirs, "sequence {seq}: subscriber and publisher see different memory");
            matched += 1;
        }
    }
    assert_eq!(matched, 5, "only {matched} of the child's frames were seen here: {seen:?}");
}

#[test]
fn slow_subscriber_counts_overflow_and_malformed_frames_are_dropped() {
    let fleet = unique_fleet("of");
    let cfg = ShmConfig { subscriber_buffer: 2, ..ShmConfig::default() };
    let mut registry = prometheus_client::registry::Registry::default();
    let metrics = SubscriberMetrics::register(&mut registry, "wmwatch_test", "frames");
    let mut sub = FrameSubscriber::open(&fleet, &cfg, Some(metrics)).unwrap();
    let robot: RobotId = "of-robot".parse().unwrap();
    let episode: EpisodeId = "ep".parse().unwrap();
    let mut publisher = FramePublisher::create(&fleet, &robot, SHAPE, &cfg).unwrap();
    let send = |publisher: &mut FramePublisher, step: u64| {
        publisher
            .publish_with::<()>(|w| {
                for v in 0..2 {
                    wmwatch_shm::frames::fill_uninit(w.view_mut(v), step as u8);
                }
                w.write_vectors(&[0.0, 0.0], &[0.0, 0.0]);
                Ok(Some(FrameMeta { episode: episode.clone(), step, capture_time_ns: 0 }))
            })
            .unwrap()
            .unwrap()
    };
    // 10 frames while nobody reads: the buffer of 2 keeps the newest two.
    for step in 0..10 {
        send(&mut publisher, step);
    }
    let mut got = vec![];
    while let Some(r) = sub.receive().unwrap() {
        got.push((r.header().sequence, r.gap));
    }
    assert_eq!(got, vec![(8, 0), (9, 0)], "first receipt has no history to compare");
    for step in 10..15 {
        send(&mut publisher, step);
    }
    let mut gaps = 0;
    while let Some(r) = sub.receive().unwrap() {
        gaps += r.gap;
    }
    assert_eq!(gaps, 3, "frames 10..13 were overwritten: 3 lost (10, 11, 12), 13 and 14 read");
    assert_eq!(sub.counts()["of-robot"].overflow, 3);

    // A header that declares more bytes than its slot holds, then a good frame.
    let mut bad = FrameHeader::new(&robot, &episode, 15, 15, SHAPE);
    bad.height = 4096;
    publisher.publish_raw_for_tests(bad, &[0u8; 64]).unwrap();
    assert!(sub.receive().unwrap().is_none(), "the oversized declaration is dropped");
    let mut short = FrameHeader::new(&robot, &episode, 16, 16, SHAPE);
    short.views = 3;
    publisher.publish_raw_for_tests(short, &vec![0u8; SHAPE.payload_len()]).unwrap();
    send(&mut publisher, 17);
    let r = sub.receive().unwrap().expect("the good frame after the bad ones");
    assert_eq!(r.view().image(0)[0], 17);
    assert_eq!(sub.counts()["of-robot"].invalid, 2);
    let mut text = String::new();
    prometheus_client::encoding::text::encode(&mut text, &registry).unwrap();
    assert!(text.contains(r#"wmwatch_test_frames_dropped_total{robot="of-robot",reason="bad_shape"} 1"#), "{text}");
    assert!(text.contains(r#"wmwatch_test_frames_dropped_total{robot="of-robot",reason="size_mismatch"} 1"#), "{text}");
    assert!(text.contains(r#"wmwatch_test_frames_dropped_total{robot="of-robot",reason="overflow"} 3"#), "{text}");
}

/// The shared memory a publisher reserves is what `ShmConfig::publisher_segment_bytes` says
/// (the config validation relies on that estimate), plus a small management overhead.
#[test]
fn publisher_segment_is_the_estimated_size() {
    let shape = FrameShape { views: 1, height: 100, width: 100, state_dim: 0, action_dim: 0 };
    for (max_subscribers, subscriber_buffer, subscriber_max_borrowed) in [(4, 4, 2), (1, 1, 1), (2, 8, 2)] {
        let fleet = unique_fleet("seg");
        let cfg = ShmConfig { max_subscribers, subscriber_buffer, subscriber_max_borrowed, ..ShmConfig::default() };
        let before: std::collections::HashSet<_> =
            std::fs::read_dir("/dev/shm").unwrap().map(|e| e.unwrap().file_name()).collect();
        let _p = FramePublisher::create(&fleet, &"seg".parse().unwrap(), shape, &cfg).unwrap();
        let sizes: Vec<u64> = std::fs::read_dir("/dev/shm")
            .unwrap()
            .map(|e| e.unwrap())
            .filter(|e| !before.contains(&e.file_name()) && e.file_name().to_string_lossy().ends_with(".data"))
            .map(|e| e.metadata().unwrap().len())
            .collect();
        let want = cfg.publisher_segment_bytes(&shape);
        assert!(
            sizes.iter().any(|&s| s >= want && s < want + 64 * 1024),
            "expected one new segment of about {want} bytes, found {sizes:?}"
        );
    }
}
