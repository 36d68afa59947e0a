//! `wmwatch run`: the main job on the built-in defaults. Starts each stage as its own process
//! (ingest with the Push-T simulator by default, then the tokenizer with the bundled
//! encoder), holds the host's Zenoh rendezvous, watches frames and latents arrive through
//! shared memory, and prints a per-second summary with each process's CPU use; at the end,
//! totals and the tokenizer's per-stage latencies from its /metrics.
//!
//! It supervises the stages: one that exits is started again after a back-off (0.25 s, doubling
//! up to 8 s; not one that exits with the bad-usage code 2, which would fail again), and each
//! stage gets the parent-death signal SIGTERM, so that it stops when `wmwatch run` dies, even by
//! SIGKILL ([`crate::stage`]). The restarts of each stage are in the final summary.

use anyhow::Context;
use std::collections::BTreeMap;
use std::time::Duration;

use crate::fault_plan::{self, PlannedFault};
use crate::stage::{Stage, StageEvent};
use crate::summary;
use wmwatch_ingest::cli::SourceArg;
use wmwatch_proto::FleetId;
use wmwatch_runtime::Shutdown;

/// Flags of `wmwatch run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Frame source: the Push-T simulator, the WR1-shaped load (8 x 720p at 60 fps), patterns.
    #[arg(long, value_enum, default_value = "sim")]
    pub source: SourceArg,
    /// The ingest stage's config file instead of --source/--robots: its streams are the robots
    /// (ROS 2 topics, GStreamer cameras, replays; e.g. deploy/examples/ingest-ros2.toml).
    #[arg(long, value_name = "FILE", conflicts_with_all = ["robots", "fault", "robot_prefix"])]
    pub ingest_config: Option<std::path::PathBuf>,
    /// Robot streams.
    #[arg(long, default_value_t = 4)]
    pub robots: usize,
    /// Robot ids are `<PREFIX>-0`, `<PREFIX>-1`, ... (default: the source's, `pusht` for sim);
    /// hosts of one fleet need prefixes of their own.
    #[arg(long)]
    pub robot_prefix: Option<String>,
    /// Frames per second per robot (default: the source's, 10 for sim, 60 for wr1).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Simulator: inject a fault, `MODE[@SECONDS]` into every robot or `ROBOT=MODE[@SECONDS]`
    /// into one (e.g. pusht-1=recolor-orange@10); repeatable. With the scorer and alerter
    /// running and no --fault, every robot but pusht-0 gets one of the paper's faults at 10 s
    /// (see --no-faults).
    #[arg(long, value_name = "[ROBOT=]MODE[@SECONDS]")]
    pub fault: Vec<String>,
    /// No faults at all (not even the default plan of the detection run).
    #[arg(long, conflicts_with = "fault")]
    pub no_faults: bool,
    /// Simulator: nominal variation in time, each episode idling at its start for 0 to this
    /// many seconds.
    #[arg(long, value_name = "SECONDS", default_value_t = 0.0)]
    pub max_start_delay: f64,
    /// Simulator: nominal variation in pace, each episode's expert at MIN:MAX times the nominal
    /// speed (e.g. 0.8:1.2).
    #[arg(long, value_name = "MIN:MAX", default_value = "1:1", value_parser = wmwatch_ingest::cli::parse_pace)]
    pub pace: [f32; 2],
    /// Run without the scorer and alerter even where the default model is at hand.
    #[arg(long, conflicts_with_all = ["model", "thresholds"])]
    pub no_detection: bool,
    /// Simulator: camera frame side in pixels (the bundled encoder takes 96 or 128).
    #[arg(long, default_value_t = 128)]
    pub image_size: u32,
    /// Run only ingest (no tokenizer).
    #[arg(long)]
    pub ingest_only: bool,
    /// World model folder (`wmwatch train`): adds the scorer stage. Default: the shipped
    /// models/pusht-wm-fast when run from the repository (and the frames are 128 px Push-T).
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// Thresholds file (`wmwatch calibrate`): adds the alerter stage (needs --model). Default
    /// with the shipped model: its thresholds.json.
    #[arg(long, requires = "model")]
    pub thresholds: Option<std::path::PathBuf>,
    /// A baseline's method directory the scorer runs beside the world model (repeatable;
    /// `wmwatch baseline train`; for ae-recon and ae-zsim the scorer also reads the frames). Its scores go out
    /// with the world model's; the alerter raises alarms on those its --thresholds file holds.
    #[arg(long = "baseline", value_name = "DIR", requires = "model")]
    pub baselines: Vec<std::path::PathBuf>,
    /// Alarm journal of the alerter stage.
    #[arg(long, default_value = "out/run-alarms.journal")]
    pub journal: std::path::PathBuf,
    /// Folder of the recorder stage's alarm clips, `<robot>/<alarm seq>.mcap` (the recorder
    /// runs beside the alerter: on every alarm, the robot's frames, state, scores and the
    /// alarm from --clip-pre seconds before to --clip-post after, in Foxglove's schemas).
    #[arg(long, default_value = "out/run-clips")]
    pub clips: std::path::PathBuf,
    /// Seconds of frames a clip keeps before its alarm.
    #[arg(long, default_value_t = 10.0)]
    pub clip_pre: f64,
    /// Seconds a clip keeps after its alarm (it is written once they have passed).
    #[arg(long, default_value_t = 5.0)]
    pub clip_post: f64,
    /// No recorder stage: no alarm clips.
    #[arg(long)]
    pub no_clips: bool,
    /// Fleet name (default: a fresh one per run, so runs never share segments).
    #[arg(long)]
    pub fleet: Option<FleetId>,
    /// First metrics port: ingest on it, the tokenizer on the next.
    #[arg(long, default_value_t = 9101)]
    pub metrics_port: u16,
    /// Every stage's Zenoh file (and this command's own session's), e.g. a host's file from
    /// `wmwatch certs`: the stages then join the Zenoh it names (a router over TLS) instead of
    /// this host's loopback rendezvous, which is not started.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<std::path::PathBuf>,
    /// The alerter's own Zenoh file (its certificate), when it is not --zenoh-config's.
    #[arg(long, value_name = "FILE", requires = "zenoh_config")]
    pub alerter_zenoh_config: Option<std::path::PathBuf>,
    /// The tokenizer's encoder (`bundled`, `mobilenet`, `mobilenet-int8` or a path; default: the one --model was
    /// trained on, else `bundled`), e.g. for a robot host whose scorer runs elsewhere.
    #[arg(long)]
    pub encoder: Option<String>,
    /// The tokenizer publishes the latents on Zenoh too, for a scorer on another host.
    #[arg(long)]
    pub zenoh_latents: bool,
    /// How the scorer computes a step: `engine` (f32, the default), `engine-bf16` (its large
    /// matrix products in bf16, on CPUs with AVX512-BF16: README "Load") or `candle`.
    #[arg(long, value_enum, default_value = "engine")]
    pub scoring_path: wmwatch_scorer::ScoringPath,
}

/// The world model that ships with the repository, and its thresholds, relative to the
/// repository root (where `scripts/run` runs).
pub const DEFAULT_MODEL: &str = "models/pusht-wm-fast";

/// Fills in the shipped model, the default fault plan, and returns the fault of each robot.
fn plan(args: &mut RunArgs) -> anyhow::Result<BTreeMap<String, PlannedFault>> {
    anyhow::ensure!(
        !matches!(args.source, SourceArg::Gstreamer) || args.ingest_config.is_some(),
        "--source gstreamer: give the cameras' pipelines in an ingest config, --ingest-config FILE \
         (e.g. deploy/examples/ingest-camera.toml; docs/cameras.md)"
    );
    let prefix = args.robot_prefix.clone().unwrap_or_else(|| "pusht".into());
    let default = std::path::Path::new(DEFAULT_MODEL);
    let sim = matches!(args.source, SourceArg::Sim) && args.image_size == 128 && args.ingest_config.is_none();
    if args.model.is_none() && !args.no_detection && !args.ingest_only && sim && default.is_dir() {
        args.model = Some(default.to_path_buf());
        args.thresholds = Some(default.join("thresholds.json"));
        println!(
            "wmwatch run: the shipped world model {DEFAULT_MODEL} and its thresholds (--no-detection to leave them out)"
        );
    }
    if args.fault.is_empty() && !args.no_faults && args.thresholds.is_some() && sim {
        args.fault = fault_plan::demo_faults(&prefix, args.robots);
    }
    fault_plan::plan(&args.fault, &prefix, args.robots)
}

/// The tokenizer's `--encoder` for a model directory: the shipped encoder its card names
/// (`bundled`, `mobilenet` or `mobilenet-int8`), or the encoder file's name as a path.
pub fn model_encoder(model: &std::path::Path) -> anyhow::Result<String> {
    let dirs = wmwatch_model::ensemble::member_dirs(model)?;
    let card = wmwatch_model::ModelCard::read(&dirs[0])?;
    Ok(wmwatch_tokenizer::shipped_encoder_name(&card.encoder.name).map_or(card.encoder.name, String::from))
}

/// Runs the pipeline.
pub async fn run(mut args: RunArgs) -> anyhow::Result<()> {
    let faults = plan(&mut args)?;
    let fleet =
        args.fleet.clone().unwrap_or_else(|| FleetId::new(format!("run-{}", std::process::id())).expect("valid"));
    // The host's Zenoh rendezvous: services connect here and find each other by gossip. If a
    // router already holds the port, join it instead. With a Zenoh file, its Zenoh instead.
    let own_file = args.alerter_zenoh_config.clone().or(args.zenoh_config.clone());
    let rendezvous = match own_file {
        Some(file) => {
            wmwatch_runtime::zenoh_session::ZenohConfig { config_file: Some(file), ..Default::default() }.open().await?
        }
        None => wmwatch_runtime::zenoh_session::hold_or_join_rendezvous().await?,
    };
    let alive = rendezvous
        .liveliness()
        .declare_subscriber(wmwatch_proto::keys::fleet_liveliness(&fleet))
        .history(true)
        .await
        .map_err(anyhow::Error::from_boxed)
        .context("subscribing to the fleet's liveliness tokens")?;

    // The source's command-line name (`configured` with --ingest-config).
    let source = match &args.ingest_config {
        Some(_) => "configured".to_string(),
        None => clap::ValueEnum::to_possible_value(&args.source)
            .map_or_else(|| format!("{:?}", args.source), |v| v.get_name().to_string()),
    };
    // Every stage's command line starts with its subcommand, the fleet and its metrics address.
    let stage_args = |name: &str, port: u16| -> Vec<String> {
        let mut a = vec![
            name.into(),
            "--fleet".into(),
            fleet.to_string(),
            "--metrics-listen".into(),
            format!("127.0.0.1:{port}"),
        ];
        let file = match name {
            "alerter" => args.alerter_zenoh_config.as_ref().or(args.zenoh_config.as_ref()),
            _ => args.zenoh_config.as_ref(),
        };
        if let Some(f) = file {
            a.extend(["--zenoh-config".into(), f.display().to_string()]);
        }
        a
    };
    let mut ingest_args = stage_args("ingest", args.metrics_port);
    if let Some(file) = &args.ingest_config {
        // Read here too: a bad file fails now, with its name, and the robots are its streams.
        let text = fs_err::read_to_string(file)?;
        let cfg: wmwatch_ingest::IngestConfig =
            wmwatch_runtime::config::parse_toml(&text, &file.display().to_string())?;
        cfg.validate().with_context(|| file.display().to_string())?;
        args.robots = cfg.streams.len();
        ingest_args.extend(["--config".into(), file.display().to_string()]);
    } else {
        ingest_args.extend(["--source".into(), source.clone(), "--robots".into(), args.robots.to_string()]);
        ingest_args.extend(["--image-size".into(), args.image_size.to_string()]);
    }
    if let Some(p) = &args.robot_prefix {
        ingest_args.extend(["--robot-prefix".into(), p.clone()]);
    }
    if let Some(f) = args.fps {
        ingest_args.extend(["--fps".into(), f.to_string()]);
    }
    for f in &args.fault {
        ingest_args.extend(["--fault".into(), f.clone()]);
    }
    if args.ingest_config.is_none() && matches!(args.source, SourceArg::Sim) {
        ingest_args.extend(["--max-start-delay".into(), args.max_start_delay.to_string()]);
        ingest_args.extend(["--pace".into(), format!("{}:{}", args.pace[0], args.pace[1])]);
    }
    for (robot, f) in &faults {
        println!(
            "wmwatch run: fault plan: {robot} gets {} at {:.0} s (and keeps it in later episodes)",
            f.mode, f.at_seconds
        );
    }
    let mut children = Vec::new();
    if !args.ingest_only {
        // The tokenizer first, so that it sees the first frames.
        let port = args.metrics_port + 1;
        let input = if matches!(args.image_size, 96 | 128) { args.image_size } else { 128 };
        // The encoder the model was trained on (the bundled one without a model).
        let encoder = match (&args.encoder, &args.model) {
            (Some(e), _) => e.clone(),
            (None, Some(m)) => model_encoder(m)?,
            (None, None) => "bundled".to_string(),
        };
        let mut tok = stage_args("tokenizer", port);
        tok.extend(["--input-size".into(), input.to_string(), "--threads".into(), "1".into()]);
        tok.extend(["--encoder".into(), encoder.clone()]);
        if args.zenoh_latents {
            tok.push("--zenoh-latents".into());
        }
        children.push(Stage::start("tokenizer", &tok, port)?);
        if let Some(model) = &args.model {
            let mut a = stage_args("scorer", args.metrics_port + 2);
            a.extend(["--model".into(), model.display().to_string()]);
            a.extend(["--encoder".into(), encoder, "--input-size".into(), input.to_string()]);
            for b in &args.baselines {
                a.extend(["--baseline".into(), b.display().to_string()]);
            }
            let path = clap::ValueEnum::to_possible_value(&args.scoring_path).expect("every path has a flag value");
            a.extend(["--scoring-path".into(), path.get_name().into()]);
            children.push(Stage::start("scorer", &a, args.metrics_port + 2)?);
        }
        if let Some(t) = &args.thresholds {
            let mut a = stage_args("alerter", args.metrics_port + 3);
            a.extend([
                "--thresholds".into(),
                t.display().to_string(),
                "--journal".into(),
                args.journal.display().to_string(),
            ]);
            children.push(Stage::start("alerter", &a, args.metrics_port + 3)?);
            if !args.no_clips {
                let mut a = stage_args("recorder", args.metrics_port + 4);
                a.extend([
                    "--thresholds".into(),
                    t.display().to_string(),
                    "--clips".into(),
                    args.clips.display().to_string(),
                ]);
                a.extend(["--pre".into(), args.clip_pre.to_string(), "--post".into(), args.clip_post.to_string()]);
                children.push(Stage::start("recorder", &a, args.metrics_port + 4)?);
            }
        }
    }
    let alarms = rendezvous
        .declare_subscriber(wmwatch_proto::keys::fleet_key(&fleet, wmwatch_proto::keys::Leaf::Alarm))
        .await
        .map_err(anyhow::Error::from_boxed)
        .context("subscribing to the fleet's alarms")?;
    let mut alarm_count = 0u64;
    let mut raised_alarms: Vec<wmwatch_proto::messages::Alarm> = Vec::new();
    let started_ns = wmwatch_runtime::unix_time_ns();
    children.insert(0, Stage::start("ingest", &ingest_args, args.metrics_port)?);
    let pids: Vec<String> =
        children.iter().map(|c| format!("{} pid {}", c.name, c.process.pid().unwrap_or(0))).collect();
    println!(
        "wmwatch run: {} x {source}, fleet {fleet}; {}; metrics from 127.0.0.1:{} on, one port per stage; Ctrl-C to stop",
        args.robots,
        pids.join(", "),
        args.metrics_port,
    );

    let shutdown = Shutdown::new();
    shutdown.trigger_on_signals();
    let limit = args.seconds.map(Duration::from_secs_f64);
    let (stop, watch_fleet, with_latents) = (shutdown.clone(), fleet.clone(), !args.ingest_only);
    let watcher = tokio::task::spawn_blocking(move || {
        crate::watch::watch(&watch_fleet, with_latents, limit, &stop, &mut |at, second| {
            if second.is_empty() {
                println!("[{at:6.1}s] waiting for frames ...");
            }
            for (robot, t) in second.iter_mut() {
                println!("[{at:6.1}s] {}", crate::watch::second_line(robot, t, with_latents));
            }
        })
    });
    let mut cpu_ticker = tokio::time::interval(Duration::from_secs(1));
    // A stage's exit is noticed within 100 ms.
    let mut supervise_ticker = tokio::time::interval(Duration::from_millis(100));
    let mut cpu_sums: BTreeMap<&str, (f64, u32)> = BTreeMap::new();
    tokio::pin!(watcher);
    let totals = loop {
        tokio::select! {
            r = &mut watcher => break r??,
            a = alarms.recv_async() => {
                let alarm = a.ok().and_then(|a| wmwatch_proto::decode::<wmwatch_proto::messages::Alarm>(&a.payload().to_bytes()).ok());
                if let Some(alarm) = alarm {
                    alarm_count += 1;
                    let raised = matches!(alarm.kind, wmwatch_proto::messages::AlarmKind::Raised);
                    let rel = if raised { ">" } else { "<=" };
                    let fault = faults.get(alarm.robot.as_str()).map_or("no fault".to_string(), |f| format!("{} from {:.0} s", f.mode, f.at_seconds));
                    println!(
                        "         ALARM #{} {:?} robot {} ({fault}) episode {} step {}: {} {:.4} {rel} {:.4}",
                        alarm.seq, alarm.kind, alarm.robot, alarm.episode, alarm.step, alarm.score, alarm.filtered, alarm.threshold
                    );
                    if raised {
                        raised_alarms.push(alarm);
                    }
                }
            }
            _ = supervise_ticker.tick() => {
                for c in &mut children {
                    match c.supervise() {
                        Ok(Some(StageEvent::Exited { status, wait })) => {
                            println!("wmwatch run: {} exited ({status}); restarting it in {:.2} s", c.name, wait.as_secs_f64());
                        }
                        Ok(Some(StageEvent::Restarted { restarts, pid })) => {
                            println!("wmwatch run: {} restarted (restart {restarts}), pid {pid}", c.name);
                        }
                        Ok(None) => {}
                        Err(e) => {
                            shutdown.trigger();
                            return Err(e);
                        }
                    }
                }
            }
            _ = cpu_ticker.tick() => {
                let mut line = String::new();
                for c in &mut children {
                    if let Some(p) = c.cpu.sample() {
                        let e = cpu_sums.entry(c.name).or_default();
                        (e.0, e.1) = (e.0 + p, e.1 + 1);
                        line.push_str(&format!(" {} {p:.0}%", c.name));
                    }
                }
                if !line.is_empty() {
                    println!("         cpu:{line}");
                }
            }
        }
    };
    // Scrape before stopping the services.
    let mut scraped = BTreeMap::new();
    for c in &children {
        if let Some(text) = crate::stage::scrape(c.metrics_port).await {
            scraped.insert(c.name, text);
        }
    }
    crate::stage::stop(&mut children.iter_mut().map(|c| c.process.process()).collect::<Vec<_>>()).await;
    let mut alive_keys = std::collections::BTreeSet::new();
    while let Ok(Some(s)) = alive.try_recv() {
        alive_keys.insert(s.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string());
    }

    println!("\n{:<14} {:>8} {:>8} {:>8} {:>10} {:>10}", "robot", "frames", "latents", "lost", "fps in", "fps out");
    for (robot, t) in &totals.robots {
        println!(
            "{robot:<14} {:>8} {:>8} {:>8} {:>10.1} {:>10.1}",
            t.frames,
            t.latents,
            t.lost,
            t.frames as f64 / totals.seconds,
            t.latents as f64 / totals.seconds
        );
    }
    let cpu: Vec<String> =
        cpu_sums.iter().map(|(n, (s, k))| format!("{n} {:.1}%", s / f64::from((*k).max(1)))).collect();
    println!("mean CPU over {:.0} s (100% = one core): {}", totals.seconds, cpu.join(", "));
    let alive_keys: Vec<String> = alive_keys.into_iter().collect();
    match (alive_keys.is_empty(), &args.zenoh_config) {
        (true, Some(f)) => println!("liveliness seen on Zenoh: none (the identity of {} may not see it)", f.display()),
        _ => println!("liveliness seen on Zenoh: {}", alive_keys.join(", ")),
    }
    let restarts: Vec<String> = children.iter().map(|c| format!("{} {}", c.name, c.process.restarts())).collect();
    println!("restarts: {}", restarts.join(", "));
    if args.thresholds.is_some() {
        // The alerter's journal is what it raised, whoever may hear it; the Zenoh count is what
        // this command's identity received (none where it may not receive alarms).
        match summary::journal_alarms(&args.journal, started_ns) {
            Ok(journaled) => {
                println!(
                    "alarms raised: {} (the alerter's journal {}); received over Zenoh here: {} raised, {alarm_count} with the clearings",
                    journaled.len(),
                    args.journal.display(),
                    raised_alarms.len()
                );
                raised_alarms = journaled;
            }
            Err(e) => println!(
                "alarms received over Zenoh: {alarm_count} (the journal {} could not be read: {e})",
                args.journal.display()
            ),
        }
        let robots: Vec<String> = totals.robots.keys().cloned().collect();
        let live = summary::LiveRun {
            prefix: args.robot_prefix.as_deref().unwrap_or("pusht"),
            image_size: args.image_size,
            fps: args.fps.unwrap_or(10.0),
            seconds: totals.seconds,
            simulated: matches!(args.source, SourceArg::Sim) && args.ingest_config.is_none(),
            timing: wmwatch_sim::TimeVariation { max_start_delay_s: args.max_start_delay, pace: args.pace },
        };
        print!("{}", summary::detection(&robots, &faults, &raised_alarms, &live));
        if !args.no_clips {
            print!("{}", summary::clips(&args.clips, &raised_alarms));
        }
    } else if args.model.is_none() {
        println!("(no --model/--thresholds: scorer and alerter not started; see the README for training one)");
    }
    if let Some(text) = scraped.get("tokenizer") {
        print!("{}", summary::tokenizer(text));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        run: RunArgs,
    }

    fn args(v: &[&str]) -> RunArgs {
        Cli::try_parse_from(std::iter::once("run").chain(v.iter().copied())).unwrap().run
    }

    /// Tests run in the crate's folder, where no shipped model is: nothing is filled in.
    #[test]
    fn without_a_model_there_is_no_detection_and_no_default_faults() {
        let mut a = args(&["--robots", "3"]);
        assert!(plan(&mut a).unwrap().is_empty());
        assert!(a.model.is_none() && a.thresholds.is_none() && a.fault.is_empty());
    }

    #[test]
    fn with_thresholds_every_robot_but_the_first_gets_a_demo_fault() {
        let mut a = args(&["--robots", "3", "--model", "m", "--thresholds", "t.json"]);
        let p = plan(&mut a).unwrap();
        assert_eq!(p.keys().collect::<Vec<_>>(), ["pusht-1", "pusht-2"]);
        assert_eq!(p["pusht-1"].mode, fault_plan::DEMO_FAULTS[0]);
        assert_eq!(p["pusht-1"].at_seconds, fault_plan::DEMO_ONSET_S);
        // --no-faults, or faults given, replace the demo plan; a prefix names the robots.
        let mut a = args(&["--robots", "3", "--model", "m", "--thresholds", "t.json", "--no-faults"]);
        assert!(plan(&mut a).unwrap().is_empty());
        let mut a = args(&["--robots", "2", "--robot-prefix", "arm", "--fault", "arm-0=camera-freeze@2"]);
        assert_eq!(plan(&mut a).unwrap().keys().collect::<Vec<_>>(), ["arm-0"]);
    }

    #[test]
    fn the_scorer_runs_in_f32_unless_asked_for_bf16() {
        assert_eq!(args(&[]).scoring_path, wmwatch_scorer::ScoringPath::Engine);
        assert_eq!(args(&["--scoring-path", "engine-bf16"]).scoring_path, wmwatch_scorer::ScoringPath::EngineBf16);
        assert!(Cli::try_parse_from(["run", "--scoring-path", "bf16"]).is_err());
    }

    #[test]
    fn gstreamer_needs_an_ingest_config() {
        let e = plan(&mut args(&["--source", "gstreamer"])).unwrap_err();
        assert!(e.to_string().contains("--ingest-config"), "{e}");
    }
}
