//! Black-box tests of the ingest service: `run` on loopback ports and a unique fleet.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::time::Duration;

use wmwatch_ingest::source::{FrameSource, SourceError};
use wmwatch_ingest::{FrameSubscriber, IngestConfig, Pacing, SourceSpec, StreamConfig, StreamReport};
use wmwatch_proto::keys::{self, Leaf};
use wmwatch_proto::messages::StreamStatus;
use wmwatch_proto::shm::{FrameShape, FrameWriter};
use wmwatch_proto::{FleetId, RobotId};
use wmwatch_runtime::metrics::{new_registry, render, sample};
use wmwatch_runtime::{Shutdown, zenoh_session};
use wmwatch_shm::frames::{FrameMeta, ShmConfig};
use wmwatch_test_support::free_port;

const SMALL: FrameShape = FrameShape { views: 2, height: 32, width: 48, state_dim: 3, action_dim: 2 };

fn fleet(tag: &str) -> FleetId {
    FleetId::new(format!("it{}-{tag}-{}", std::process::id(), wmwatch_runtime::monotonic_ns() % 1_000_000)).unwrap()
}

/// Shared-memory limits whose subscriber queue is longer than any stream of these tests: a
/// reader descheduled for a while on a loaded machine cannot lose a frame to overflow, so every
/// loss a test sees is the service's own. The reader and the service ask for the same limits.
fn roomy_shm() -> ShmConfig {
    ShmConfig { subscriber_buffer: 64, ..ShmConfig::default() }
}

/// The frames a real-time stream skipped because it fell behind (`source_behind`: a slot whose
/// time had fully passed), printed so that the figure shows in the test output. Every other
/// reason (bad input, no free slot, a failed send) must be zero.
fn overload_drops(s: &StreamReport) -> u64 {
    let behind = s.dropped.get("source_behind").copied().unwrap_or(0);
    eprintln!("{}: {} published, {behind} skipped as source_behind", s.robot, s.published);
    let other: Vec<_> = s.dropped.iter().filter(|(reason, _)| *reason != "source_behind").collect();
    assert!(other.is_empty(), "drops other than overload: {other:?} in {s:?}");
    behind
}

/// Checks that a real-time stream lost frames only to overload, and not many.
///
/// On a busy 2-core machine a stream's thread may wake a period late now and then and skip
/// that slot. Such skips are allowed up to 2% of the stream's slots, and at least 2 slots so
/// that one late wake-up of a short stream is no failure; a pacing that loses frames on an
/// idle machine, or a stream that cannot keep its rate, still fails.
fn assert_only_overload_drops(s: &StreamReport) {
    let behind = overload_drops(s);
    let allowed = ((s.published + behind) as f64 * 0.02).ceil().max(2.0) as u64;
    assert!(behind <= allowed, "{behind} slots skipped, more than the {allowed} a loaded machine explains: {s:?}");
}

fn config(fleet: &FleetId, zenoh_port: u16, streams: Vec<StreamConfig>) -> IngestConfig {
    let mut c = IngestConfig { streams, status_interval_ms: 100, shm: roomy_shm(), ..IngestConfig::default() };
    c.service.fleet = fleet.clone();
    c.service.metrics_listen = None;
    c.service.zenoh = zenoh_session::loopback(None, &[zenoh_port]);
    c
}

fn stream(robot: &str, fps: f64, max_frames: u64) -> StreamConfig {
    StreamConfig {
        robot: robot.parse().unwrap(),
        source: SourceSpec::pattern(SMALL),
        fps: Some(fps),
        pacing: Pacing::Realtime,
        max_frames: Some(max_frames),
        episode_steps: 0,
        phase: 0.0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_robots_at_their_own_rates_reach_a_subscriber_with_status_and_liveliness() {
    let fleet = fleet("two");
    let port = free_port();
    let observer = zenoh_session::loopback(Some(port), &[]).open().await.unwrap();
    let status_sub = observer.declare_subscriber(keys::fleet_key(&fleet, Leaf::Status)).await.unwrap();
    let alive_sub =
        observer.liveliness().declare_subscriber(keys::fleet_liveliness(&fleet)).history(true).await.unwrap();

    // Subscriber first, on its own thread (iceoryx2 ports are not Send).
    let sub_fleet = fleet.clone();
    let (ready, subscribed) = std::sync::mpsc::channel::<()>();
    let reader = std::thread::spawn(move || {
        let mut sub = FrameSubscriber::open(&sub_fleet, &roomy_shm(), None).unwrap();
        ready.send(()).unwrap();
        let mut per_robot = std::collections::BTreeMap::<String, Vec<u64>>::new();
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        while per_robot.values().map(Vec::len).sum::<usize>() < 350 && std::time::Instant::now() < deadline {
            if let Some(r) = sub.receive_timeout(Duration::from_millis(50), Duration::from_micros(200)).unwrap() {
                let v = r.view();
                assert_eq!(v.shape(), SMALL);
                per_robot.entry(r.header().robot().unwrap().to_string()).or_default().push(r.header().sequence);
            }
        }
        (per_robot, sub.counts())
    });
    // The subscriber exists before the first frame is published (no history on this path).
    subscribed.recv_timeout(Duration::from_secs(60)).unwrap();

    let registry = new_registry();
    // Rates a loaded 2-core machine keeps (a slot is skipped only if its thread wakes a whole
    // period late), for 5 s each: long enough that the 2% allowance covers one stall of about
    // 100 ms, short of a pacing that loses every tenth frame.
    let cfg = config(&fleet, port, vec![stream("fast-bot", 50.0, 250), stream("slow-bot", 20.0, 100)]);
    let report =
        tokio::time::timeout(Duration::from_secs(60), wmwatch_ingest::run(cfg, registry.clone(), Shutdown::new()))
            .await
            .unwrap()
            .unwrap();
    let (per_robot, counts) = reader.join().unwrap();

    assert_eq!(report.streams.len(), 2);
    for s in &report.streams {
        assert_eq!(s.ended, "max_frames", "{s:?}");
        assert_only_overload_drops(s);
    }
    assert_eq!(per_robot["fast-bot"], (0..250).collect::<Vec<_>>());
    assert_eq!(per_robot["slow-bot"], (0..100).collect::<Vec<_>>());
    assert!(counts.values().all(|c| c.overflow == 0 && c.invalid == 0), "{counts:?}");

    let text = render(&registry);
    assert_eq!(sample(&text, r#"wmwatch_ingest_frames_published_total{robot="fast-bot"}"#), Some(250.0), "{text}");
    assert_eq!(
        sample(&text, r#"wmwatch_ingest_published_bytes_total{robot="slow-bot"}"#),
        Some(100.0 * SMALL.payload_len() as f64)
    );

    // Liveliness: both robots announced themselves.
    let mut alive = std::collections::BTreeSet::new();
    while alive.len() < 2 {
        let s = tokio::time::timeout(Duration::from_secs(10), alive_sub.recv_async()).await.unwrap().unwrap();
        alive.insert(keys::robot_of(s.key_expr().as_str()).unwrap().to_string());
    }
    assert_eq!(alive.into_iter().collect::<Vec<_>>(), vec!["fast-bot", "slow-bot"]);

    // Status: decodable, and the last one per robot has the counts so far (drops: only the
    // overload skips the report allowed above).
    let skipped: std::collections::BTreeMap<_, _> = report
        .streams
        .iter()
        .map(|s| (s.robot.clone(), s.dropped.get("source_behind").copied().unwrap_or(0)))
        .collect();
    let mut last = std::collections::BTreeMap::new();
    while let Ok(Some(s)) = status_sub.try_recv() {
        let st: StreamStatus = wmwatch_proto::decode(&s.payload().to_bytes()).unwrap();
        last.insert(st.robot.to_string(), st);
    }
    assert!(!last.is_empty(), "no status message arrived");
    for st in last.values() {
        assert!(st.frames_published > 0 && st.frames_dropped <= skipped[st.robot.as_str()], "{st:?}");
    }
}

/// A source that refuses every third input, as a replay of a corrupt file would.
struct Flaky {
    n: u64,
}

impl FrameSource for Flaky {
    fn shape(&self) -> FrameShape {
        SMALL
    }

    fn native_fps(&self) -> f64 {
        1000.0
    }

    fn fill(&mut self, out: &mut FrameWriter<'_>) -> Result<Option<FrameMeta>, SourceError> {
        self.n += 1;
        if self.n.is_multiple_of(3) {
            return Err(SourceError::BadInput {
                reason: "wrong_size",
                source: format!("record {} has a 10x10 image", self.n).into(),
            });
        }
        for v in 0..2 {
            wmwatch_shm::frames::fill_uninit(out.view_mut(v), 7);
        }
        out.write_vectors(&[0.0; 3], &[0.0; 2]);
        Ok(Some(FrameMeta { episode: "ep".parse().unwrap(), step: self.n, capture_time_ns: 0 }))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_inputs_are_counted_and_the_stream_keeps_going_and_shutdown_stops_it() {
    let fleet = fleet("bad");
    let registry = new_registry();
    let mut s = stream("flaky", 1000.0, 1_000_000);
    s.pacing = Pacing::Fast;
    let mut good = stream("steady", 50.0, 1_000_000);
    good.max_frames = None;
    let cfg = config(&fleet, free_port(), vec![s, good]);
    let robot: RobotId = "steady".parse().unwrap();
    let sources: Vec<Box<dyn FrameSource>> =
        vec![Box::new(Flaky { n: 0 }), Box::new(wmwatch_ingest::source::PatternSource::new(&robot, SMALL, 0))];
    let shutdown = Shutdown::new();
    let run = tokio::spawn(wmwatch_ingest::run_with_sources(cfg, sources, registry.clone(), shutdown.clone()));
    // Let both streams publish a while, judged by the metrics, not by the clock.
    tokio::time::timeout(Duration::from_secs(30), async {
        while sample(&render(&registry), r#"wmwatch_ingest_frames_published_total{robot="steady"}"#).unwrap_or(0.0)
            < 10.0
        {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .unwrap();
    shutdown.trigger();
    let report = tokio::time::timeout(Duration::from_secs(30), run).await.unwrap().unwrap().unwrap();
    let flaky = &report.streams[0];
    let steady = &report.streams[1];
    assert_eq!(flaky.ended, "shutdown");
    assert!(flaky.published > 10, "{flaky:?}");
    let bad = flaky.dropped["wrong_size"];
    // n fills: every third refused, so published = n - floor(n / 3) and bad = floor(n / 3).
    assert!(bad * 2 + 2 >= flaky.published && bad * 2 <= flaky.published, "{flaky:?}");
    assert!(flaky.dropped.keys().all(|r| r == "wrong_size"), "a fast stream skips nothing: {flaky:?}");
    assert!(steady.published >= 10, "{steady:?}");
    assert_only_overload_drops(steady);
    let text = render(&registry);
    assert_eq!(
        sample(&text, r#"wmwatch_ingest_frames_dropped_total{robot="flaky",reason="wrong_size"}"#),
        Some(bad as f64)
    );
}

/// A source that stalls for `stall` on every fourth frame, as a slow disk or decoder would.
struct Stalling {
    n: u64,
    stall: Duration,
}

impl FrameSource for Stalling {
    fn shape(&self) -> FrameShape {
        SMALL
    }

    fn native_fps(&self) -> f64 {
        100.0
    }

    fn fill(&mut self, out: &mut FrameWriter<'_>) -> Result<Option<FrameMeta>, SourceError> {
        if self.n % 4 == 3 {
            std::thread::sleep(self.stall);
        }
        for v in 0..2 {
            wmwatch_shm::frames::fill_uninit(out.view_mut(v), 7);
        }
        out.write_vectors(&[0.0; 3], &[0.0; 2]);
        self.n += 1;
        Ok(Some(FrameMeta { episode: "ep".parse().unwrap(), step: self.n - 1, capture_time_ns: 0 }))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_paced_stream_sends_every_frame_late_where_a_realtime_one_skips() {
    // 100 fps with a 50 ms stall every fourth frame: a real-time stream must skip slots, a
    // paced one sends each of its 24 frames (late).
    let mut reports = Vec::new();
    for pacing in [Pacing::Realtime, Pacing::Paced] {
        let fleet = fleet(&format!("pace-{pacing:?}").to_lowercase());
        let mut s = stream("slow", 100.0, 24);
        s.pacing = pacing;
        let cfg = config(&fleet, free_port(), vec![s]);
        let sources: Vec<Box<dyn FrameSource>> = vec![Box::new(Stalling { n: 0, stall: Duration::from_millis(50) })];
        let report = tokio::time::timeout(
            Duration::from_secs(60),
            wmwatch_ingest::run_with_sources(cfg, sources, new_registry(), Shutdown::new()),
        )
        .await
        .unwrap()
        .unwrap();
        reports.push(report.streams[0].clone());
    }
    let (realtime, paced) = (&reports[0], &reports[1]);
    eprintln!("realtime: {realtime:?}\npaced: {paced:?}");
    assert!(realtime.dropped.get("source_behind").copied().unwrap_or(0) > 0, "{realtime:?}");
    assert_eq!((paced.published, paced.dropped.len()), (24, 0), "{paced:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_config_fails_before_anything_is_opened() {
    let fleet = fleet("cfg");
    let mut s = stream("huge", 10.0, 1);
    s.source = SourceSpec::pattern(FrameShape { views: 9, ..SMALL });
    let err =
        wmwatch_ingest::run(config(&fleet, free_port(), vec![s]), new_registry(), Shutdown::new()).await.unwrap_err();
    // The cause, under the stream's name.
    let err = format!("{err:#}");
    assert!(err.contains("views = 9"), "{err}");
    // Nothing was created for this fleet: asked of iceoryx2 itself (its files in /dev/shm are
    // named by hashes, not by service names).
    use iceoryx2::prelude::*;
    let exists = |fleet: &FleetId| {
        let name = ServiceName::new(&keys::shm_frames_service(fleet)).unwrap();
        ipc::Service::does_exist(&name, iceoryx2::config::Config::global_config(), MessagingPattern::PublishSubscribe)
            .unwrap()
    };
    assert!(!exists(&fleet), "the refused config left a frames service behind");
    // The check can see a service: one made here under another fleet's name exists while it lives.
    let control = self::fleet("cfg-control");
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let service = node
        .service_builder(&ServiceName::new(&keys::shm_frames_service(&control)).unwrap())
        .publish_subscribe::<u64>()
        .create()
        .unwrap();
    assert!(exists(&control));
    drop(service);
    assert!(!exists(&control));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fault_scheduled_into_the_live_simulator_shows_from_its_frame_on() {
    use wmwatch_ingest::sim::{ScheduledFault, SimSourceConfig};
    let fleet = fleet("sim");
    let sub_fleet = fleet.clone();
    let (ready, subscribed) = std::sync::mpsc::channel::<()>();
    let reader = std::thread::spawn(move || {
        let mut sub = FrameSubscriber::open(&sub_fleet, &roomy_shm(), None).unwrap();
        ready.send(()).unwrap();
        let mut frames = vec![];
        let deadline = std::time::Instant::now() + Duration::from_secs(60);
        while frames.len() < 60 && std::time::Instant::now() < deadline {
            if let Some(r) = sub.receive_timeout(Duration::from_millis(50), Duration::from_micros(200)).unwrap() {
                let orange = r.view().image(0).chunks(3).filter(|p| *p == wmwatch_sim::FAULT_ORANGE).count();
                frames.push((r.header().sequence, r.header().step, r.header().episode().unwrap().to_string(), orange));
            }
        }
        frames
    });
    subscribed.recv_timeout(Duration::from_secs(60)).unwrap();
    let sim = SimSourceConfig {
        seed: 11,
        image_size: 64,
        steps: 25,
        fault: Some(ScheduledFault {
            mode: "recolor-orange".parse().unwrap(),
            at_seconds: 0.3,
            strength: None,
            persist: true,
        }),
        ..SimSourceConfig::default()
    };
    let s = StreamConfig {
        robot: "pusht-live".parse().unwrap(),
        source: SourceSpec::Sim(sim),
        fps: Some(100.0),
        pacing: Pacing::Realtime,
        max_frames: Some(60),
        episode_steps: 0,
        phase: 0.0,
    };
    let report = tokio::time::timeout(
        Duration::from_secs(60),
        wmwatch_ingest::run(config(&fleet, free_port(), vec![s]), new_registry(), Shutdown::new()),
    )
    .await
    .unwrap()
    .unwrap();
    assert_eq!(report.streams[0].published, 60);
    // Drawing the simulator may not keep 100 fps on a loaded machine; the frames are numbered
    // by what was published, so skipped slots change nothing below.
    overload_drops(&report.streams[0]);
    let frames = reader.join().unwrap();
    assert_eq!(frames.len(), 60);
    // Frame 30 (0.3 s at 100 fps) is step 5 of the second 25-step episode: the block turns
    // orange in the frames rendered after that step, and stays orange (persist) in episode 3.
    for (seq, step, episode, orange) in &frames {
        if *seq <= 30 {
            assert_eq!(*orange, 0, "frame {seq} ({episode} step {step}) is before the fault");
        } else if *seq >= 32 && *step > 0 {
            assert!(*orange > 0, "frame {seq} ({episode} step {step}) should show the orange block");
        }
    }
    let episodes: std::collections::BTreeSet<_> = frames.iter().map(|f| f.2.clone()).collect();
    assert_eq!(episodes.len(), 3, "{episodes:?}");
    assert_eq!(frames[25].1, 0, "a new episode starts at step 0");
}
