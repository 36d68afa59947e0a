//! `wmwatch load`: N robots through ingest, tokenizer, scorer and alerter, each stage its own
//! process as in `wmwatch run`, for each N of a sweep; what the pipeline sustains.
//!
//! By default it runs what `scripts/run` ships: the Push-T simulator's robots (one view of 128
//! px, realtime at `--fps`), the encoder the model was trained on (the int8 MobileNetV2), the
//! shipped world model `models/pusht-wm-fast` and its deployment thresholds; `--model`, `--thresholds`,
//! `--encoder`, `--source` and `--views` choose others. The robots run nominal episodes, so
//! alarms are what the detector raises on them (few): the capture-to-alarm figures need
//! `--fault` (the ingest's `[ROBOT=]MODE[@SECONDS]`, e.g. `camera-blackout@10`).
//!
//! `--paper-model` runs the configuration of before instead: the pattern source (moving
//! patterns, `--views` views, default 2) through the bundled encoder, one world model of the
//! paper's default configuration (`WorldModelConfig::default()`) for that latent shape, trained
//! one short epoch on synthetic data (a scoring step costs what a trained model's does: the
//! same layers on the same shapes), and an alerter threshold of 0 on `wm_uncertainty`, so that
//! each robot raises one alarm per episode (`--episode-steps`): a stream of alarms to time.
//! Neither says anything about detection; `wmwatch run` and `wmwatch eval` do.
//!
//! Measured per N, over `--seconds` after a warm-up, by a Zenoh subscriber in this process:
//! throughput (score samples per second), capture-to-score and capture-to-alarm latency (the
//! frame's capture time to the sample's arrival here; one host, one clock) p50/p99/max, CPU (%
//! of one core) and resident memory of each process, and drops: gaps in each robot's frame
//! sequence numbers among the scores received, and the stages' own drop counters. A level is
//! sustained when drops stay under 0.1 % and capture-to-score p99 under 100 ms.
//!
//! `--layout central` sends the latents over Zenoh (the tokenizer's `--zenoh-latents`, the
//! scorer's `--latents-from zenoh`) instead of shared memory: the central-scorer layout, with
//! every hop on this host's loopback.

use anyhow::Context;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use wmwatch_proto::FleetId;
use wmwatch_proto::keys::{self, Leaf};
use wmwatch_proto::messages::{Alarm, AlarmKind, ScoreSample};

use wmwatch_runtime::procstat::{CpuMeter, rss_mib};

/// Flags of `wmwatch load`.
#[derive(Debug, Clone, clap::Args)]
pub struct LoadArgs {
    /// Robots, or a sweep of robot counts, e.g. `1,2,4,8,16`.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8")]
    pub robots: Vec<usize>,
    /// Frames per second per robot.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Seconds measured per level (after the warm-up).
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Seconds of warm-up per level, not measured.
    #[arg(long, default_value_t = 5.0)]
    pub warmup: f64,
    /// World model folder (default: the shipped `models/pusht-wm-fast`, from the repository root).
    #[arg(long, value_name = "DIR", conflicts_with = "paper_model")]
    pub model: Option<PathBuf>,
    /// Thresholds file (default: the model's `thresholds.json`).
    #[arg(long, value_name = "FILE", conflicts_with = "paper_model")]
    pub thresholds: Option<PathBuf>,
    /// The tokenizer's encoder (`bundled`, `mobilenet`, `mobilenet-int8` or a path; default: the one the model was
    /// trained on).
    #[arg(long, conflicts_with = "paper_model")]
    pub encoder: Option<String>,
    /// The paper's single world model on synthetic latents of the bundled encoder, the pattern
    /// source, one alarm per episode (the configuration of before; see the module docs).
    #[arg(long)]
    pub paper_model: bool,
    /// Frame source (default: `sim` with a model, `pattern` with --paper-model; sim has one view).
    #[arg(long, value_enum)]
    pub source: Option<LoadSource>,
    /// Camera views per robot (default: 1, or 2 with --paper-model; the pattern source only).
    #[arg(long)]
    pub views: Option<u32>,
    /// Faults for the robots, the ingest's `[ROBOT=]MODE[@SECONDS]` (repeatable; the simulator only).
    #[arg(long, value_name = "[ROBOT=]MODE[@SECONDS]")]
    pub fault: Vec<String>,
    /// View side in pixels (the bundled encoder takes 96 or 128).
    #[arg(long, default_value_t = 128)]
    pub image_size: u32,
    /// Steps per episode of the pattern source (each robot raises one alarm per episode).
    #[arg(long, default_value_t = 50)]
    pub episode_steps: u64,
    /// `local`: latents through shared memory; `central`: latents over Zenoh.
    #[arg(long, value_enum, default_value = "local")]
    pub layout: Layout,
    /// Where each robot's frames fall in the frame period (the ingest's `--phases`): `aligned`
    /// (every robot captures at the same instant, so the fleet's frames arrive as one burst a
    /// period: the worst case), `random` (drawn per robot, as the free-running cameras of
    /// separate robots are) or `even` (robot i of N at i / N).
    #[arg(long, value_enum, default_value_t = wmwatch_ingest::cli::Phases::Aligned)]
    pub phases: wmwatch_ingest::cli::Phases,
    /// Stop the sweep at the first level that is not sustained.
    #[arg(long)]
    pub stop_when_unsustained: bool,
    /// Folder of the report (report.json, report.md, latency.png) and the load-test detector.
    #[arg(long, default_value = "out/load")]
    pub out: PathBuf,
    /// What runs beside the pipeline at each level, one run per entry, in this order: `none`,
    /// `recorder` (the alarm clip recorder), `viewer` (the Foxglove live view with frames, and a
    /// client subscribed to every channel) or `recorder+viewer`; e.g. `none,recorder+viewer`
    /// measures what the two cost the pipeline in one run.
    #[arg(long, value_delimiter = ',', default_value = "none", value_parser = parse_attach)]
    pub attach: Vec<Attach>,
    /// First metrics port (one per stage from it).
    #[arg(long, default_value_t = 9181)]
    pub metrics_port: u16,
    /// Frames per ONNX Runtime run inside a tokenizer batch (the tokenizer's `--run-frames`;
    /// default: the whole batch).
    #[arg(long)]
    pub encoder_run_frames: Option<usize>,
    /// Most views in one tokenizer batch (the tokenizer's `--max-batch`, default 8, one frame): a batch's
    /// latents are published when the whole batch is encoded, so smaller batches let the
    /// scorer start on the first robots while the tokenizer encodes the next.
    #[arg(long)]
    pub encoder_max_batch: Option<usize>,
    /// Threads the scorer scores a batch's robots on (its `--threads`).
    #[arg(long, default_value_t = 1)]
    pub scorer_threads: usize,
    /// How the scorer computes a step: `engine` (the default) or `candle` (the path before
    /// the scoring engine, to measure one against the other).
    #[arg(long, value_enum, default_value = "engine")]
    pub scoring_path: wmwatch_scorer::ScoringPath,
}

/// `--source` of `wmwatch load`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LoadSource {
    /// The Push-T simulator (one view).
    Sim,
    /// Moving patterns (any number of views).
    Pattern,
}

/// What a sweep runs: the model, its thresholds and encoder, the source.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Setup {
    /// The world model folder.
    pub model: PathBuf,
    /// Its hash (what the alerter checks thresholds against).
    pub model_hash: String,
    /// The thresholds file.
    pub thresholds: PathBuf,
    /// The tokenizer's encoder.
    pub encoder: String,
    /// The frame source.
    pub source: LoadSource,
    /// Views per robot.
    pub views: u32,
    /// The scorer's scoring threads.
    pub scorer_threads: usize,
    /// The scorer's scoring path.
    pub scoring_path: wmwatch_scorer::ScoringPath,
    /// The robots' capture phases (`--phases`).
    pub phases: String,
}

impl Setup {
    /// `model DIR (HASH), thresholds FILE, ENCODER encoder, SOURCE source, PHASES capture
    /// phases, N scoring thread(s) (PATH)`.
    pub fn describe(&self) -> String {
        format!(
            "model {} ({}), thresholds {}, {} encoder, {:?} source, {} capture phases, {} scoring thread{} ({:?})",
            self.model.display(),
            self.model_hash,
            self.thresholds.display(),
            self.encoder,
            self.source,
            self.phases,
            self.scorer_threads,
            if self.scorer_threads == 1 { "" } else { "s" },
            self.scoring_path
        )
    }

    /// The setup the flags ask for: the shipped detector, or `--paper-model`'s synthetic one
    /// (made once per shape under `--out`).
    pub fn resolve(args: &LoadArgs) -> anyhow::Result<Self> {
        anyhow::ensure!(
            (1..=wmwatch_model::MAX_SCORING_THREADS).contains(&args.scorer_threads),
            "--scorer-threads {} is out of range 1..={}",
            args.scorer_threads,
            wmwatch_model::MAX_SCORING_THREADS
        );
        let views = args.views.unwrap_or(if args.paper_model { 2 } else { 1 });
        anyhow::ensure!(views >= 1, "--views must be at least 1");
        let source = args.source.unwrap_or(if args.paper_model { LoadSource::Pattern } else { LoadSource::Sim });
        anyhow::ensure!(
            source == LoadSource::Pattern || views == 1,
            "--source sim has one view; --views {views} needs --source pattern"
        );
        anyhow::ensure!(source == LoadSource::Sim || args.fault.is_empty(), "--fault needs --source sim");
        let (model, thresholds, encoder) = if args.paper_model {
            let (m, t) = detector(&args.out, views, args.image_size)?;
            (m, t, "bundled".to_string())
        } else {
            let model = args.model.clone().unwrap_or_else(|| PathBuf::from(crate::run::DEFAULT_MODEL));
            anyhow::ensure!(
                model.is_dir(),
                "{}: no model folder (run from the repository root for the shipped one, or give --model DIR or --paper-model)",
                model.display()
            );
            let thresholds = args.thresholds.clone().unwrap_or_else(|| model.join("thresholds.json"));
            let encoder = match &args.encoder {
                Some(e) => e.clone(),
                None => crate::run::model_encoder(&model)?,
            };
            (model, thresholds, encoder)
        };
        let model_hash = wmwatch_pipeline::model_hash(&model)?;
        Ok(Self {
            model,
            model_hash,
            thresholds,
            encoder,
            source,
            views,
            scorer_threads: args.scorer_threads,
            scoring_path: args.scoring_path,
            phases: clap::ValueEnum::to_possible_value(&args.phases)
                .expect("every phase option has a flag value")
                .get_name()
                .to_string(),
        })
    }
}

/// Where the latents go between tokenizer and scorer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// iceoryx2 shared memory (scorer on the robots' host).
    Local,
    /// Zenoh (a central scorer).
    Central,
}

/// One level's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Level {
    /// Robots.
    pub robots: usize,
    /// What ran beside the pipeline.
    pub attached: Attach,
    /// Score samples per second received.
    pub scores_per_s: f64,
    /// What the robots sent per second (robots x fps).
    pub expected_per_s: f64,
    /// Capture to score, ms: p50, p99, max.
    pub capture_to_score_ms: [f64; 3],
    /// Capture to alarm, ms: p50, p99, max (NaN without alarms).
    pub capture_to_alarm_ms: [f64; 3],
    /// Alarms received.
    pub alarms: u64,
    /// Frames missing among the scores received (sequence gaps), over scores received + gaps.
    pub drop_fraction: f64,
    /// Sequence gaps.
    pub gaps: u64,
    /// The stages' drop counters (sum of every `*dropped*` and `*lost*` counter, by stage).
    pub stage_drops: Vec<(String, f64)>,
    /// Mean CPU over the window, % of one core, by process.
    pub cpu_percent: Vec<(String, f64)>,
    /// Resident memory at the end, MiB, by process.
    pub rss_mib: Vec<(String, f64)>,
    /// Drops < 0.1 % and capture-to-score p99 < 100 ms.
    pub sustained: bool,
}

/// What runs beside the pipeline at a level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Attach {
    /// The alarm clip recorder.
    pub recorder: bool,
    /// The Foxglove live view with a client.
    pub viewer: bool,
}

impl Attach {
    /// `none`, `recorder`, `viewer` or `recorder+viewer`.
    pub fn name(&self) -> &'static str {
        match (self.recorder, self.viewer) {
            (false, false) => "none",
            (true, false) => "recorder",
            (false, true) => "viewer",
            (true, true) => "recorder+viewer",
        }
    }
}

fn parse_attach(s: &str) -> Result<Attach, String> {
    let mut a = Attach::default();
    for part in s.split('+') {
        match part {
            "none" => {}
            "recorder" => a.recorder = true,
            "viewer" => a.viewer = true,
            other => return Err(format!("{other:?}: expected none, recorder, viewer or recorder+viewer")),
        }
    }
    Ok(a)
}

/// p50, p99 and max (NaN when empty).
fn quantiles(v: &mut [f64]) -> [f64; 3] {
    v.sort_by(f64::total_cmp);
    [crate::pct(v, 0.5), crate::pct(v, 0.99), crate::pct(v, 1.0)]
}

/// The load-test detector: one world model of the default configuration for the bundled encoder's latents of
/// `views` views, trained one short epoch on synthetic episodes, and a thresholds file with a
/// threshold of 0 on `wm_uncertainty`. Made once per shape under `out`.
fn detector(out: &Path, views: u32, image_size: u32) -> anyhow::Result<(PathBuf, PathBuf)> {
    use wmwatch_model::data::{DataShape, EpisodeSource, TrainData};
    let dir = out.join(format!("detector-{views}x{image_size}"));
    let thresholds = dir.join("thresholds.json");
    if thresholds.is_file() {
        return Ok((dir, thresholds));
    }
    let cfg = wmwatch_tokenizer::EncoderConfig {
        model: "bundled".into(),
        input_size: image_size,
        threads: 1,
        ..Default::default()
    };
    let encoder = wmwatch_tokenizer::load_encoder(&cfg, views as usize)?;
    let (c, h, w) = encoder.latent_shape();
    let model = wmwatch_model::WorldModelConfig {
        views: views as usize,
        channels: c,
        latent_height: h,
        latent_width: w,
        state_dim: 2,
        action_dim: 2,
        ..Default::default()
    };
    let shape = DataShape::of_config(&model);
    let ep = |seed| Box::new(wmwatch_model::synthetic::blob_episode(shape, 40, seed)) as Box<dyn EpisodeSource>;
    let data = TrainData {
        train: (0..4).map(ep).collect(),
        val: (100..101).map(ep).collect(),
        dataset: "synthetic blobs (wmwatch load)".into(),
        encoder: wmwatch_pipeline::encode::identity(&encoder),
    };
    let train = wmwatch_model::TrainConfig {
        model,
        max_epochs: 1,
        samples_per_epoch: Some(32),
        val_samples: Some(8),
        ..Default::default()
    };
    println!(
        "wmwatch load: making the load-test world model for {views} x {image_size} px views ({c}x{h}x{w} latents)"
    );
    let mut t = wmwatch_model::Trainer::new(train, &data, &wmwatch_model::Device::Cpu)?;
    t.run(&mut |_| {})?;
    t.save(&dir)?;
    let file = wmwatch_conformal::thresholds::ThresholdsFile {
        format_version: 1,
        dataset: "synthetic (wmwatch load: a threshold of 0, one alarm per episode)".into(),
        model: dir.display().to_string(),
        model_hash: wmwatch_pipeline::model_hash(&dir)?,
        thresholds: vec![wmwatch_conformal::thresholds::Threshold {
            score: "wm_uncertainty".into(),
            alpha: 0.5,
            threshold: 0.0,
            n: 1,
            window: wmwatch_conformal::FilterSpec::default().window,
            start: wmwatch_conformal::FilterSpec::default().start,
        }],
        detectors: vec![],
    };
    fs_err::write(&thresholds, serde_json::to_string_pretty(&file)? + "\n")?;
    Ok((dir, thresholds))
}

/// Runs one level.
async fn level(
    args: &LoadArgs,
    setup: &Setup,
    session: &zenoh::Session,
    robots: usize,
    (attached, repeat): (Attach, usize),
) -> anyhow::Result<Level> {
    let (model, thresholds) = (&setup.model, &setup.thresholds);
    let fleet = FleetId::new(format!("load-{}-{robots}", std::process::id()))?;
    let zerr = |e: zenoh::Error| anyhow::anyhow!("{e}");
    let scores = session.declare_subscriber(keys::fleet_key(&fleet, Leaf::Score)).await.map_err(zerr)?;
    let alarms = session.declare_subscriber(keys::fleet_key(&fleet, Leaf::Alarm)).await.map_err(zerr)?;
    // This level's files: the shared-memory limits and the alerter's journal.
    // A level asked for again in the same run (`--attach none,viewer,none`) keeps the files of
    // the first: `-2`, `-3`, ... after its name.
    let again = if repeat == 0 { String::new() } else { format!("-{}", repeat + 1) };
    let files = match attached.name() {
        "none" => args.out.join(format!("level-{robots}{again}")),
        other => args.out.join(format!("level-{robots}-{other}{again}")),
    };
    if files.exists() {
        fs_err::remove_dir_all(&files)?;
    }
    fs_err::create_dir_all(&files)?;
    let port = args.metrics_port;
    let common = |name: &str, p: u16| -> Vec<String> {
        vec![name.into(), "--fleet".into(), fleet.to_string(), "--metrics-listen".into(), format!("127.0.0.1:{p}")]
    };
    // Limits of the shared-memory services sized for the level (the same on every stage).
    let shm_cfg = files.join("shm.toml");
    let publishers = (robots + 8).max(32);
    let fan_in = (4 * robots).clamp(64, 4096);
    fs_err::write(
        &shm_cfg,
        format!("[shm]\nmax_publishers = {publishers}\nfan_in_buffer = {fan_in}\nmax_nodes = {}\n", publishers + 16),
    )?;
    let cfg = ["--config".to_string(), shm_cfg.display().to_string()];
    let size = args.image_size.to_string();
    let mut stages: Vec<(&str, Vec<String>)> = Vec::new();
    let mut tok = common("tokenizer", port + 1);
    tok.extend(cfg.clone());
    tok.extend(["--encoder", &setup.encoder, "--input-size", &size, "--threads", "1"].map(String::from));
    if let Some(r) = args.encoder_run_frames {
        tok.extend(["--run-frames".into(), r.to_string()]);
    }
    if let Some(b) = args.encoder_max_batch {
        tok.extend(["--max-batch".into(), b.to_string()]);
    }
    let mut scorer = common("scorer", port + 2);
    scorer.extend(cfg.clone());
    scorer.extend(["--model".into(), model.display().to_string(), "--encoder".into(), setup.encoder.clone()]);
    scorer.extend(["--input-size".into(), size.clone()]);
    scorer.extend(["--threads".into(), setup.scorer_threads.to_string()]);
    let path = clap::ValueEnum::to_possible_value(&setup.scoring_path).expect("every path has a flag value");
    scorer.extend(["--scoring-path".into(), path.get_name().into()]);
    if args.layout == Layout::Central {
        tok.push("--zenoh-latents".into());
        scorer.extend(["--latents-from".into(), "zenoh".into()]);
    }
    let mut alerter = common("alerter", port + 3);
    alerter.extend(["--thresholds".into(), thresholds.display().to_string()]);
    alerter.extend(["--journal".into(), files.join("journal").display().to_string()]);
    let mut ingest = common("ingest", port);
    ingest.extend(cfg.clone());
    let (robots_s, fps) = (robots.to_string(), args.fps.to_string());
    ingest.extend(["--robot-prefix", "load", "--robots", &robots_s, "--fps", &fps].map(String::from));
    ingest.extend(["--phases".to_string(), setup.phases.clone()]);
    match setup.source {
        LoadSource::Sim => {
            ingest.extend(["--source", "sim", "--image-size", &size].map(String::from));
            for f in &args.fault {
                ingest.extend(["--fault".to_string(), f.clone()]);
            }
        }
        LoadSource::Pattern => ingest.extend(
            [
                "--source",
                "pattern",
                "--views",
                &setup.views.to_string(),
                "--height",
                &size,
                "--width",
                &size,
                "--episode-steps",
                &args.episode_steps.to_string(),
            ]
            .map(String::from),
        ),
    }
    stages.push(("tokenizer", tok));
    stages.push(("scorer", scorer));
    stages.push(("alerter", alerter));
    if attached.recorder {
        let mut recorder = common("recorder", port + 4);
        recorder.extend(cfg.clone());
        recorder.extend(["--thresholds".into(), thresholds.display().to_string()]);
        recorder.extend(["--clips".into(), files.join("clips").display().to_string()]);
        stages.push(("recorder", recorder));
    }
    if attached.viewer {
        let mut view = common("view", port + 5);
        view.extend(cfg.clone());
        view.extend(["--thresholds".into(), thresholds.display().to_string(), "--frames".into()]);
        view.extend(["--listen".into(), format!("127.0.0.1:{}", port + 6)]);
        stages.push(("view", view));
    }
    stages.push(("ingest", ingest));
    let mut children = Vec::new();
    for (name, a) in &stages {
        let child = crate::stage::start_logged(a, Some(&files.join(format!("{name}.log"))))?;
        let pid = child.id().unwrap_or(0);
        children.push((*name, child, pid));
        if *name != "ingest" {
            // Each stage up before the next, ingest last, so the first frames find their path.
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    }
    // A viewer: the Foxglove ecosystem's client (tests/foxglove-client, node), subscribed to the
    // scores and camera of the first four robots, reading all the time.
    let mut viewer_client = None;
    if attached.viewer {
        let client = std::env::current_dir()?.join("tests/foxglove-client/client.js");
        if client.is_file() {
            let mut cmd = tokio::process::Command::new("node");
            cmd.arg(&client).args(["--url", &format!("ws://127.0.0.1:{}", port + 6)]);
            for i in 0..robots.min(4) {
                cmd.args(["--topic", &format!("/load-{i}/scores"), "--topic", &format!("/load-{i}/camera/0")]);
            }
            let timeout = (args.warmup + args.seconds + 60.0).to_string();
            cmd.args(["--count", "100000000", "--timeout-s", &timeout]).kill_on_drop(true);
            cmd.stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null());
            match cmd.spawn() {
                Ok(c) => viewer_client = Some(c),
                Err(e) => println!("  (no viewer client: node: {e}; the view runs without one)"),
            }
        } else {
            println!("  (no viewer client: {} is missing; the view runs without one)", client.display());
        }
    }
    let started = Instant::now();
    let warm_end = started + Duration::from_secs_f64(args.warmup);
    let end = warm_end + Duration::from_secs_f64(args.seconds);
    let (mut score_ms, mut alarm_ms) = (Vec::new(), Vec::new());
    let (mut received, mut gaps) = (0u64, 0u64);
    let mut last_seq: HashMap<String, u64> = HashMap::new();
    let mut cpu: Vec<(&str, CpuMeter)> = Vec::new();
    let mut measuring = false;
    loop {
        let now = Instant::now();
        if now >= end {
            break;
        }
        if !measuring && now >= warm_end {
            measuring = true;
            cpu = children.iter().map(|(n, _, pid)| (*n, CpuMeter::new(*pid))).collect();
        }
        for (name, child, _) in &mut children {
            if let Ok(Some(status)) = child.try_wait() {
                anyhow::bail!("the {name} stage exited ({status}) at {robots} robots");
            }
        }
        tokio::select! {
            s = scores.recv_async() => {
                let Ok(s) = s else { break };
                let Ok(sample) = wmwatch_proto::decode::<ScoreSample>(&s.payload().to_bytes()) else { continue };
                let robot = sample.robot.to_string();
                let prev = last_seq.insert(robot, sample.sequence);
                if measuring {
                    received += 1;
                    score_ms.push(wmwatch_runtime::unix_time_ns().saturating_sub(sample.capture_time_ns) as f64 * 1e-6);
                    if let Some(p) = prev {
                        gaps += sample.sequence.saturating_sub(p + 1);
                    }
                }
            }
            a = alarms.recv_async() => {
                let Ok(a) = a else { break };
                let Ok(alarm) = wmwatch_proto::decode::<Alarm>(&a.payload().to_bytes()) else { continue };
                if measuring && alarm.kind == AlarmKind::Raised {
                    alarm_ms.push(wmwatch_runtime::unix_time_ns().saturating_sub(alarm.capture_time_ns) as f64 * 1e-6);
                }
            }
            _ = tokio::time::sleep(Duration::from_millis(100)) => {}
        }
    }
    let window = args.seconds;
    let cpu_percent: Vec<(String, f64)> =
        cpu.iter_mut().map(|(n, m)| (n.to_string(), m.sample().unwrap_or(f64::NAN))).collect();
    let rss: Vec<(String, f64)> =
        children.iter().map(|(n, _, pid)| (n.to_string(), rss_mib(*pid).unwrap_or(f64::NAN))).collect();
    let mut stage_drops = Vec::new();
    for (i, name) in ["ingest", "tokenizer", "scorer", "alerter"].iter().enumerate() {
        if let Some(text) = crate::stage::scrape(port + i as u16).await {
            stage_drops.push((name.to_string(), wmwatch_runtime::exposition::dropped_total(&text)));
        }
    }
    if let Some(mut c) = viewer_client {
        c.kill().await.ok();
    }
    crate::stage::stop(&mut children.iter_mut().map(|(_, c, _)| c).collect::<Vec<_>>()).await;
    let capture_to_score_ms = quantiles(&mut score_ms);
    let drop_fraction = if received + gaps == 0 { 1.0 } else { gaps as f64 / (received + gaps) as f64 };
    let expected_per_s = robots as f64 * args.fps;
    let scores_per_s = received as f64 / window;
    let stage_dropped: f64 = stage_drops.iter().map(|(_, d)| d).sum();
    // Drops: the larger of the gaps seen here and what the stages counted (over the whole run,
    // warm-up included), against the frames the robots sent. (Throughput alone is not a drop
    // count: samples in flight at the window's edges make it a little under robots x fps.)
    let counted = stage_dropped / (expected_per_s * (window + args.warmup)).max(1.0);
    let drops = drop_fraction.max(counted);
    let sustained = drops < 1e-3 && capture_to_score_ms[1] < 100.0;
    Ok(Level {
        robots,
        attached,
        scores_per_s,
        expected_per_s,
        capture_to_score_ms,
        capture_to_alarm_ms: quantiles(&mut alarm_ms),
        alarms: alarm_ms.len() as u64,
        drop_fraction,
        gaps,
        stage_drops,
        cpu_percent,
        rss_mib: rss,
        sustained,
    })
}

fn table(levels: &[Level], args: &LoadArgs, setup: &Setup) -> String {
    let mut s = String::from(
        "| robots | beside | scores/s (of) | capture->score p50 / p99 / max ms | capture->alarm p50 / p99 / max ms | gaps | stage drops | CPU % (ingest, tokenizer, scorer, alerter[, recorder][, view]) | RSS MiB | sustained |\n|---:|---|---:|---|---|---:|---:|---|---|---|\n",
    );
    let by = |v: &[(String, f64)], name: &str| v.iter().find(|(n, _)| n == name).map_or(f64::NAN, |(_, x)| *x);
    for l in levels {
        let mut names = vec!["ingest", "tokenizer", "scorer", "alerter"];
        names.extend(l.attached.recorder.then_some("recorder"));
        names.extend(l.attached.viewer.then_some("view"));
        let cpu: Vec<String> = names.iter().map(|n| format!("{:.0}", by(&l.cpu_percent, n))).collect();
        let rss: Vec<String> = names.iter().map(|n| format!("{:.0}", by(&l.rss_mib, n))).collect();
        let [a, b, c] = l.capture_to_score_ms;
        let [d, e, f] = l.capture_to_alarm_ms;
        s.push_str(&format!(
            "| {} | {} | {:.1} ({:.0}) | {a:.1} / {b:.1} / {c:.1} | {d:.1} / {e:.1} / {f:.1} | {} | {:.0} | {} | {} | {} |\n",
            l.robots,
            l.attached.name(),
            l.scores_per_s,
            l.expected_per_s,
            l.gaps,
            l.stage_drops.iter().map(|(_, d)| d).sum::<f64>(),
            cpu.join(", "),
            rss.join(", "),
            if l.sustained { "yes" } else { "no" }
        ));
    }
    let best = levels.iter().filter(|l| l.sustained).map(|l| l.robots).max();
    s.push_str(&format!(
        "\nThe {}; layout {:?}, {} fps, {} view(s) of {} px, {} s measured after {} s of warm-up per level. Largest sustained N (drops < 0.1 %, capture->score p99 < 100 ms): {}.\n",
        setup.describe(),
        args.layout,
        args.fps,
        setup.views,
        args.image_size,
        args.seconds,
        args.warmup,
        best.map_or("none".to_string(), |n| n.to_string())
    ));
    s
}

fn plot(levels: &[Level], args: &LoadArgs, setup: &Setup) -> Vec<u8> {
    use wmwatch_plot::{Axes, Marker, PALETTE, Series, line_chart};
    let mut axes = Axes::new(
        &format!(
            "wmwatch load ({}, {:?} layout, {} fps, {} x {} px)",
            setup.model.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
            args.layout,
            args.fps,
            setup.views,
            args.image_size
        ),
        "robots",
        "capture -> score (ms)",
    );
    axes.log_y = true;
    let series = |name: &str, i: usize, color| Series {
        name: name.into(),
        color,
        points: levels.iter().map(|l| (l.robots as f64, l.capture_to_score_ms[i].max(1e-3))).collect(),
    };
    line_chart(
        &axes,
        &[series("p50", 0, PALETTE[0]), series("p99", 1, PALETTE[1]), series("max", 2, PALETTE[2])],
        &[],
        &[Marker { at: 100.0, label: "100 ms".into(), color: [120, 120, 120] }],
    )
}

/// Runs the sweep.
pub async fn run(args: LoadArgs) -> anyhow::Result<()> {
    anyhow::ensure!(!args.robots.is_empty() && args.robots.iter().all(|&n| n >= 1), "--robots: counts of at least 1");
    anyhow::ensure!(args.fps > 0.0 && args.fps.is_finite(), "--fps must be positive");
    fs_err::create_dir_all(&args.out)?;
    let setup = tokio::task::block_in_place(|| Setup::resolve(&args))?;
    println!("wmwatch load: {}, {} view(s)", setup.describe(), setup.views);
    // The host's rendezvous, as `wmwatch run` holds it (or joined: each level's fleet is its own).
    let session = wmwatch_runtime::zenoh_session::hold_or_join_rendezvous().await?;
    let mut levels = Vec::new();
    // How often each level has run so far.
    let mut runs: HashMap<(usize, &str), usize> = HashMap::new();
    for (&n, &attached) in args.robots.iter().flat_map(|n| args.attach.iter().map(move |a| (n, a))) {
        let beside =
            if attached == Attach::default() { String::new() } else { format!(", with the {}", attached.name()) };
        println!("wmwatch load: {n} robot(s), {:?} layout{beside}, {} s ...", args.layout, args.warmup + args.seconds);
        let repeat = runs.entry((n, attached.name())).or_insert(0usize);
        let l = level(&args, &setup, &session, n, (attached, *repeat)).await?;
        *repeat += 1;
        println!(
            "  {:.1} scores/s of {:.0}; capture->score p50 {:.1} p99 {:.1} max {:.1} ms; alarms {} (p99 {:.1} ms); gaps {}; {}",
            l.scores_per_s,
            l.expected_per_s,
            l.capture_to_score_ms[0],
            l.capture_to_score_ms[1],
            l.capture_to_score_ms[2],
            l.alarms,
            l.capture_to_alarm_ms[1],
            l.gaps,
            if l.sustained { "sustained" } else { "NOT sustained" }
        );
        let stop = args.stop_when_unsustained && !l.sustained;
        levels.push(l);
        let report = serde_json::json!({ "setup": &setup, "layout": args.layout, "fps": args.fps, "levels": &levels });
        fs_err::write(args.out.join("report.json"), serde_json::to_string_pretty(&report)? + "\n")?;
        if stop {
            break;
        }
    }
    let md = table(&levels, &args, &setup);
    fs_err::write(args.out.join("report.md"), &md)?;
    fs_err::write(args.out.join("latency.png"), plot(&levels, &args, &setup))?;
    println!("\n{md}\nwrote {}/report.md, report.json, latency.png", args.out.display());
    session.close().await.map_err(anyhow::Error::from_boxed).context("closing the Zenoh session")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        load: LoadArgs,
    }

    fn level(robots: usize, p99: f64, sustained: bool) -> Level {
        let by_stage = |v: f64| ["ingest", "tokenizer", "scorer", "alerter"].map(|n| (n.to_string(), v)).to_vec();
        Level {
            robots,
            attached: Attach::default(),
            scores_per_s: robots as f64 * 10.0,
            expected_per_s: robots as f64 * 10.0,
            capture_to_score_ms: [p99 / 2.0, p99, p99 * 2.0],
            capture_to_alarm_ms: [f64::NAN; 3],
            alarms: 0,
            drop_fraction: 0.0,
            gaps: 0,
            stage_drops: by_stage(0.0),
            cpu_percent: by_stage(12.0),
            rss_mib: by_stage(100.0),
            sustained,
        }
    }

    #[test]
    fn the_shipped_detector_is_the_default_and_sim_has_one_view() {
        let parse = |v: &[&str]| Cli::try_parse_from(std::iter::once("load").chain(v.iter().copied())).unwrap().load;
        // Tests run in the crate's folder, where the shipped model is not: the error says what to give.
        let e = Setup::resolve(&parse(&[])).unwrap_err();
        assert!(e.to_string().contains("--paper-model"), "{e}");
        let e = Setup::resolve(&parse(&["--model", ".", "--views", "2"])).unwrap_err();
        assert!(e.to_string().contains("--source pattern"), "{e}");
        let e = Setup::resolve(&parse(&["--source", "pattern", "--fault", "camera-blackout@1"])).unwrap_err();
        assert!(e.to_string().contains("--fault needs --source sim"), "{e}");
        assert!(Cli::try_parse_from(["load", "--paper-model", "--model", "m"]).is_err());
        let e = Setup::resolve(&parse(&["--scorer-threads", "0"])).unwrap_err();
        assert!(e.to_string().contains("--scorer-threads 0 is out of range"), "{e}");
    }

    #[test]
    fn quantiles_are_p50_p99_and_max() {
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        assert_eq!(quantiles(&mut v), [51.0, 99.0, 100.0]);
        assert!(quantiles(&mut []).iter().all(|q| q.is_nan()));
    }

    #[test]
    fn the_table_names_the_largest_sustained_level() {
        let args = Cli::try_parse_from(["load"]).unwrap().load;
        let setup = Setup {
            model: "models/pusht-wm".into(),
            model_hash: "00ff".into(),
            thresholds: "models/pusht-wm/thresholds.json".into(),
            encoder: "mobilenet".into(),
            source: LoadSource::Sim,
            views: 1,
            scorer_threads: 1,
            scoring_path: wmwatch_scorer::ScoringPath::Engine,
            phases: "aligned".into(),
        };
        let table = table(&[level(2, 20.0, true), level(4, 40.0, true), level(8, 400.0, false)], &args, &setup);
        assert!(table.contains("The model models/pusht-wm (00ff), thresholds models/pusht-wm/thresholds.json, mobilenet encoder, Sim source, aligned capture phases"), "{table}");
        assert_eq!(table.lines().filter(|l| l.starts_with("| ")).count(), 4, "{table}");
        assert!(table.contains("| 4 | none | 40.0 (40) | 20.0 / 40.0 / 80.0 |"), "{table}");
        assert!(table.contains("| 12, 12, 12, 12 | 100, 100, 100, 100 | no |"), "{table}");
        assert!(table.contains("Largest sustained N (drops < 0.1 %, capture->score p99 < 100 ms): 4."), "{table}");
        assert!(!plot(&[level(2, 20.0, true)], &args, &setup).is_empty());
    }
}
