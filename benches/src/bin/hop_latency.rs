//! One-hop latency across processes: publish -> receive, for frame payloads of about 100 KB
//! (2 views of 128x128), 2.8 MB (one 720p view) and 22 MB (8 views of 720p), through the
//! iceoryx2 frame path and, in the same run, the same bytes through Zenoh over TCP on loopback
//! (the path a remote subscriber takes).
//!
//! The publisher runs in this process pinned to core 0, the subscriber in a child process
//! pinned to core 1. For iceoryx2 the source writes the frame into the loaned slot first; the
//! clock starts just before `send()` (CLOCK_MONOTONIC, stamped in the header) and stops when the
//! subscriber, busy-polling, holds the sample and has read its first and last byte. For Zenoh
//! the frame is already in a `Vec`; the clock starts just before `put()` (stamped in the first
//! 8 bytes) and stops when the subscriber has the contiguous payload and has read the same two
//! bytes. One frame is in flight at a time.
//!
//! Run: `cargo run --release -p wmwatch-benches --bin hop_latency [-- --quick]`.
//! Prints a Markdown table, also written to `target/bench-results/hop_latency.md`.

#![allow(clippy::unwrap_used)] // a measurement program: a failed unwrap stops a run nobody serves

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use wmwatch_proto::shm::FrameShape;
use wmwatch_proto::{EpisodeId, FleetId, RobotId};
use wmwatch_runtime::monotonic_ns;
use wmwatch_shm::frames::{FrameMeta, FramePublisher, FrameSubscriber, ShmConfig, fill_uninit};

const SIZES: [(&str, FrameShape); 3] = [
    ("2 x 128x128 (~100 KB)", FrameShape { views: 2, height: 128, width: 128, state_dim: 2, action_dim: 2 }),
    ("1 x 1280x720 (~2.8 MB)", FrameShape { views: 1, height: 720, width: 1280, state_dim: 52, action_dim: 41 }),
    ("8 x 1280x720 (~22 MB)", FrameShape::WR1),
];

fn pin_to_core(core: usize) {
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET writes inside it; the call only reads it.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(core % num_cores(), &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// Online cores of the machine (not of this process's affinity mask, which pinning narrows).
fn num_cores() -> usize {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n > 0 { n as usize } else { 1 }
}

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

fn stats(mut v: Vec<u64>) -> (f64, f64, f64) {
    v.sort_unstable();
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize] as f64 / 1e3;
    let mean = v.iter().sum::<u64>() as f64 / v.len() as f64 / 1e3;
    (q(0.5), q(0.99), mean)
}

// ---- child roles: subscribers --------------------------------------------------------------

fn iox_subscriber(fleet: &str, count: usize) {
    let fleet: FleetId = fleet.parse().unwrap();
    let mut sub = FrameSubscriber::open(&fleet, &ShmConfig::default(), None).unwrap();
    println!("READY");
    std::io::stdout().flush().unwrap();
    let mut lat = Vec::with_capacity(count);
    let idle = Instant::now();
    while lat.len() < count && idle.elapsed() < Duration::from_secs(120) {
        if let Some(r) = sub.receive().unwrap() {
            let p = r.view().payload();
            std::hint::black_box((p[0], p[p.len() - 1]));
            let now = monotonic_ns();
            if r.header().step != u64::MAX {
                lat.push(now.saturating_sub(r.header().publish_mono_ns));
            }
        } else {
            std::hint::spin_loop();
        }
    }
    for l in lat {
        println!("LAT {l}");
    }
}

fn zenoh_subscriber(port: u16, count: usize) {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    rt.block_on(async {
        let session = wmwatch_runtime::zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
        let sub = session.declare_subscriber("wmwatch/bench/hop").await.unwrap();
        println!("READY");
        std::io::stdout().flush().unwrap();
        let mut lat = Vec::with_capacity(count);
        while lat.len() < count {
            let Ok(Ok(s)) = tokio::time::timeout(Duration::from_secs(120), sub.recv_async()).await else { break };
            let bytes = s.payload().to_bytes();
            std::hint::black_box((bytes[0], bytes[bytes.len() - 1]));
            let now = monotonic_ns();
            let sent = u64::from_le_bytes(bytes[..8].try_into().unwrap());
            if sent != 0 {
                lat.push(now.saturating_sub(sent));
            }
        }
        for l in lat {
            println!("LAT {l}");
        }
        session.close().await.ok();
    });
}

// ---- parent: publishers ---------------------------------------------------------------------

fn spawn_child(
    role: &str,
    extra: &[&str],
    count: usize,
) -> (std::process::Child, BufReader<std::process::ChildStdout>) {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--role", role, "--count", &count.to_string()])
        .args(extra)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).unwrap();
    assert_eq!(line.trim(), "READY", "child said {line:?}");
    (child, out)
}

fn collect(mut child: std::process::Child, out: BufReader<std::process::ChildStdout>) -> Vec<u64> {
    let lat: Vec<u64> =
        out.lines().map_while(Result::ok).filter_map(|l| l.strip_prefix("LAT ").and_then(|v| v.parse().ok())).collect();
    child.wait().unwrap();
    lat
}

fn bench_iox(shape: FrameShape, count: usize, warmup: usize) -> Vec<u64> {
    let fleet = format!("bench{}-{}", std::process::id(), monotonic_ns() % 1_000_000);
    let (child, out) = spawn_child("iox-sub", &["--fleet", &fleet], count);
    let fleet: FleetId = fleet.parse().unwrap();
    let robot: RobotId = "bench".parse().unwrap();
    let episode: EpisodeId = "ep".parse().unwrap();
    let mut publisher = FramePublisher::create(&fleet, &robot, shape, &ShmConfig::default()).unwrap();
    let mut sent = 0;
    let mut i = 0u64;
    while sent < count {
        let warm = i < warmup as u64;
        let r = publisher
            .publish_with::<()>(|w| {
                for v in 0..shape.views as usize {
                    fill_uninit(w.view_mut(v), i as u8);
                }
                w.write_vectors(&vec![0.0; shape.state_dim as usize], &vec![0.0; shape.action_dim as usize]);
                // step = u64::MAX marks warm-up frames the child ignores.
                Ok(Some(FrameMeta {
                    episode: episode.clone(),
                    step: if warm { u64::MAX } else { i },
                    capture_time_ns: 0,
                }))
            })
            .unwrap()
            .unwrap();
        if r.subscribers > 0 && !warm {
            sent += 1;
        }
        i += 1;
        std::thread::sleep(Duration::from_millis(3));
    }
    collect(child, out)
}

fn bench_zenoh(shape: FrameShape, count: usize, warmup: usize) -> Vec<u64> {
    let port = wmwatch_test_support::free_port();
    let (child, out) = spawn_child("zenoh-sub", &["--port", &port.to_string()], count);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    rt.block_on(async {
        let session = wmwatch_runtime::zenoh_session::loopback(None, &[port]).open().await.unwrap();
        let publisher = session
            .declare_publisher("wmwatch/bench/hop")
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .unwrap();
        // Wait until the subscriber is matched.
        let deadline = Instant::now() + Duration::from_secs(30);
        while !publisher.matching_status().await.unwrap().matching() {
            assert!(Instant::now() < deadline, "zenoh subscriber never matched");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let frame = vec![7u8; shape.payload_len()];
        for i in 0..warmup + count {
            let mut bytes = frame.clone();
            let stamp = if i < warmup { 0 } else { monotonic_ns() };
            bytes[..8].copy_from_slice(&stamp.to_le_bytes());
            publisher.put(bytes).await.unwrap();
            // One frame in flight: give the receiver time to take it before the next.
            tokio::time::sleep(Duration::from_millis(3) + Duration::from_micros(shape.payload_len() as u64 / 200))
                .await;
        }
        drop(publisher);
        tokio::time::sleep(Duration::from_millis(200)).await;
        session.close().await.ok();
    });
    collect(child, out)
}

fn main() {
    wmwatch_shm::quiet_iceoryx2();
    if let Some(role) = arg("--role") {
        pin_to_core(1);
        let count: usize = arg("--count").unwrap().parse().unwrap();
        match role.as_str() {
            "iox-sub" => iox_subscriber(&arg("--fleet").unwrap(), count),
            "zenoh-sub" => zenoh_subscriber(arg("--port").unwrap().parse().unwrap(), count),
            other => panic!("unknown role {other}"),
        }
        return;
    }
    pin_to_core(0);
    let quick = std::env::args().any(|a| a == "--quick");
    let mut rows = Vec::new();
    let mut table = String::from(
        "| payload | bytes | iceoryx2 p50 (µs) | iceoryx2 p99 (µs) | Zenoh TCP p50 (µs) | Zenoh TCP p99 (µs) | Zenoh/iceoryx2 (p50) |\n|---|---:|---:|---:|---:|---:|---:|\n",
    );
    for (name, shape) in SIZES {
        let big = shape.payload_len() > 10_000_000;
        let count = match (quick, big) {
            (true, _) => 30,
            (false, true) => 200,
            (false, false) => 1000,
        };
        eprintln!("{name}: {count} samples each ...");
        let iox = stats(bench_iox(shape, count, 20));
        let zen = stats(bench_zenoh(shape, count, 10));
        table.push_str(&format!(
            "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.0}x |\n",
            shape.payload_len(),
            iox.0,
            iox.1,
            zen.0,
            zen.1,
            zen.0 / iox.0
        ));
        rows.push((iox, zen));
    }
    let size_ratio = rows[2].0.0 / rows[0].0.0;
    table.push_str(&format!(
        "\niceoryx2 p50 at 22 MB / at 100 KB: {size_ratio:.2}x (target <= 2x). Zenoh/iceoryx2 at 22 MB: {:.0}x (target >= 100x).\n",
        rows[2].1.0 / rows[2].0.0
    ));
    table.push_str(&format!(
        "Machine: {} cores; publisher on core 0, subscriber on core 1; iceoryx2 subscriber busy-polls.\n",
        num_cores()
    ));
    println!("{table}");
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/bench-results");
    std::fs::create_dir_all(&dir).ok();
    std::fs::write(dir.join("hop_latency.md"), &table).ok();
}
