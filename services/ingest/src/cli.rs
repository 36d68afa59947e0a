//! Command-line flags of the ingest service, shared by `wmwatch-ingest` and `wmwatch ingest`.

use anyhow::Context;
use wmwatch_proto::RobotId;
use wmwatch_proto::shm::FrameShape;
use wmwatch_runtime::config::CommonArgs;

use crate::config::{IngestConfig, Pacing, SourceSpec, StreamConfig};

/// Built-in sources selectable from the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SourceArg {
    /// WR1-shaped load: 8 views of 1280x720, P = 52, A = 41.
    Wr1,
    /// Moving patterns at --views/--height/--width/--state-dim/--action-dim.
    Pattern,
    /// The live Push-T simulator at --image-size, with an optional --fault.
    Sim,
    /// A GStreamer camera: one --pipeline per view, scaled to --width x --height.
    Gstreamer,
}

/// Runs the ingest service: frame sources into iceoryx2 shared memory.
///
/// Layering: built-in defaults, then --config FILE, then WMWATCH_* variables, then flags.
/// Stream flags (--source, --robots, ...) replace the config's streams when --source or
/// --robots is given, and otherwise adjust every configured stream.
#[derive(Debug, Clone, clap::Args)]
pub struct IngestArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Source for generated streams.
    #[arg(long, value_enum)]
    pub source: Option<SourceArg>,
    /// Number of robot streams to generate (ids <robot-prefix>-0, -1, ...).
    #[arg(long, value_name = "N")]
    pub robots: Option<usize>,
    /// Prefix of generated robot ids (default: the source's name).
    #[arg(long, value_name = "PREFIX")]
    pub robot_prefix: Option<String>,
    /// Frames per second of every stream.
    #[arg(long)]
    pub fps: Option<f64>,
    /// Pacing of every stream.
    #[arg(long, value_enum)]
    pub pacing: Option<Pacing>,
    /// Stop each stream after N frames.
    #[arg(long, value_name = "N")]
    pub max_frames: Option<u64>,
    /// New episode every N steps (0: never).
    #[arg(long, value_name = "N")]
    pub episode_steps: Option<u64>,
    /// Where each generated stream's frames fall in the frame period: `aligned` (every robot
    /// captures at the same instant, the worst case for the stages after), `even` (robot i of N
    /// at i / N of the period) or `random` (drawn from --seed, as free-running cameras are).
    #[arg(long, value_enum, default_value_t = Phases::Aligned)]
    pub phases: Phases,
    /// Pattern source: views.
    #[arg(long, default_value_t = 1)]
    pub views: u32,
    /// Pattern and gstreamer sources: image height.
    #[arg(long, default_value_t = 128)]
    pub height: u32,
    /// Pattern and gstreamer sources: image width.
    #[arg(long, default_value_t = 128)]
    pub width: u32,
    /// Pattern source: state dimension.
    #[arg(long, default_value_t = 2)]
    pub state_dim: u32,
    /// Pattern source: action dimension.
    #[arg(long, default_value_t = 2)]
    pub action_dim: u32,
    /// Simulator: camera frame side in pixels.
    #[arg(long, default_value_t = 96)]
    pub image_size: u32,
    /// Simulator: seed of the first episode (robot i adds 1000 * i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Simulator: nominal variation in time, each episode idling at its start for 0 to this
    /// many seconds (drawn from its seed).
    #[arg(long, value_name = "SECONDS", default_value_t = 0.0)]
    pub max_start_delay: f64,
    /// Simulator: nominal variation in pace, each episode's expert at MIN:MAX times the nominal
    /// speed (drawn from its seed).
    #[arg(long, value_name = "MIN:MAX", default_value = "1:1", value_parser = parse_pace)]
    pub pace: [f32; 2],
    /// Simulator: inject a fault into the running streams, `MODE[@SECONDS]` (every stream, e.g.
    /// friction-zero@30) or `ROBOT=MODE[@SECONDS]` (one generated stream, e.g.
    /// pusht-1=recolor-orange@10); repeatable, one fault per stream.
    #[arg(long, value_name = "[ROBOT=]MODE[@SECONDS]")]
    pub fault: Vec<String>,
    /// GStreamer source: a pipeline head producing video, in gst-launch syntax (e.g.
    /// "v4l2src device=/dev/video0"); repeat for more views.
    #[arg(long, value_name = "PIPELINE")]
    pub pipeline: Vec<String>,
    /// GStreamer source: `live` (a camera; late frames dropped and counted, end of stream
    /// reconnects) or `file` (played at its rate, nothing dropped, its end ends the stream).
    #[arg(long, value_enum, default_value_t = crate::gst::CameraMode::Live)]
    pub camera_mode: crate::gst::CameraMode,
}

/// `--phases`: how generated streams' schedules sit within the frame period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Phases {
    /// Every stream at phase 0: all robots capture together.
    Aligned,
    /// Stream i of n at phase i / n.
    Even,
    /// Each stream at a phase drawn uniformly from the seed.
    Random,
}

impl Phases {
    /// Stream `i`'s phase of `n`, in `[0, 1)` (`random`: SplitMix64 of `seed`, the `i`-th draw).
    pub fn phase(self, i: usize, n: usize, seed: u64) -> f64 {
        match self {
            Self::Aligned => 0.0,
            Self::Even => i as f64 / n as f64,
            Self::Random => {
                let mut rng = wmwatch_rng::SplitMix64::new(seed ^ PHASE_STREAM);
                (0..i).for_each(|_| {
                    rng.next_u64();
                });
                rng.next_f64()
            }
        }
    }
}

/// Mixed into `--seed` for the phases, so that they are not the simulator's first draws.
const PHASE_STREAM: u64 = 0x7068_6173_6573_0001;

/// Parses `MIN:MAX` (or one number for both) as a pace range inside the simulator's limits.
pub fn parse_pace(s: &str) -> Result<[f32; 2], String> {
    let (lo, hi) = s.split_once(':').unwrap_or((s, s));
    let num = |v: &str| v.trim().parse::<f32>().map_err(|_| format!("{v:?} is not a number"));
    let (lo, hi) = (num(lo)?, num(hi)?);
    let ok = |p: f32| (wmwatch_sim::MIN_PACE..=wmwatch_sim::MAX_PACE).contains(&p);
    if !(ok(lo) && ok(hi) && lo <= hi) {
        return Err(format!(
            "pace {s:?} must be MIN:MAX with {} <= MIN <= MAX <= {}",
            wmwatch_sim::MIN_PACE,
            wmwatch_sim::MAX_PACE
        ));
    }
    Ok([lo, hi])
}

/// Parses `[ROBOT=]MODE[@SECONDS]`: the robot it is for (`None`: every stream) and the fault.
pub fn parse_robot_fault(s: &str) -> anyhow::Result<(Option<RobotId>, crate::sim::ScheduledFault)> {
    match s.split_once('=') {
        Some((robot, rest)) => {
            let robot = RobotId::new(robot.to_string()).with_context(|| format!("--fault {s:?}: robot"))?;
            Ok((Some(robot), parse_scheduled_fault(rest)?))
        }
        None => Ok((None, parse_scheduled_fault(s)?)),
    }
}

/// Parses `MODE[@SECONDS]`.
pub fn parse_scheduled_fault(s: &str) -> anyhow::Result<crate::sim::ScheduledFault> {
    let (mode, at) = s.split_once('@').unwrap_or((s, "0"));
    let mode = mode.parse().with_context(|| format!("--fault {s:?}"))?;
    let at_seconds: f64 =
        at.parse().map_err(|_| anyhow::anyhow!("--fault {s:?}: {at:?} is not a number of seconds"))?;
    anyhow::ensure!(at_seconds.is_finite() && at_seconds >= 0.0, "--fault {s:?}: the time must be >= 0");
    Ok(crate::sim::ScheduledFault { mode, at_seconds, strength: None, persist: true })
}

impl IngestArgs {
    /// The layered, validated config.
    pub fn into_config(self) -> anyhow::Result<IngestConfig> {
        anyhow::ensure!(
            self.pipeline.is_empty() || self.source == Some(SourceArg::Gstreamer),
            "--pipeline needs --source gstreamer"
        );
        let mut cfg: IngestConfig = self.common.load()?;
        if self.source.is_some() || self.robots.is_some() {
            let source = self.source.unwrap_or(SourceArg::Wr1);
            let faults = self.fault.iter().map(|f| parse_robot_fault(f)).collect::<anyhow::Result<Vec<_>>>()?;
            anyhow::ensure!(
                faults.is_empty() || source == SourceArg::Sim,
                "--fault needs --source sim (faults are the simulator's)"
            );
            anyhow::ensure!(
                source != SourceArg::Gstreamer || !self.pipeline.is_empty(),
                "--source gstreamer needs --pipeline (one per view)"
            );
            let spec = match source {
                SourceArg::Sim => {
                    anyhow::ensure!(
                        self.max_start_delay.is_finite() && self.max_start_delay >= 0.0,
                        "--max-start-delay {} must be a non-negative number of seconds",
                        self.max_start_delay
                    );
                    SourceSpec::Sim(crate::sim::SimSourceConfig {
                        image_size: self.image_size,
                        seed: self.seed,
                        timing: wmwatch_sim::TimeVariation { max_start_delay_s: self.max_start_delay, pace: self.pace },
                        ..Default::default()
                    })
                }
                SourceArg::Wr1 => SourceSpec::Wr1 {},
                SourceArg::Pattern => SourceSpec::pattern(FrameShape {
                    views: self.views,
                    height: self.height,
                    width: self.width,
                    state_dim: self.state_dim,
                    action_dim: self.action_dim,
                }),
                SourceArg::Gstreamer => SourceSpec::Gstreamer(crate::gst::GstSourceConfig {
                    pipelines: self.pipeline.clone(),
                    mode: self.camera_mode,
                    ..crate::gst::GstSourceConfig::live("", self.width, self.height)
                }),
            };
            let prefix = self.robot_prefix.clone().unwrap_or_else(|| match source {
                SourceArg::Wr1 => "wr1".into(),
                SourceArg::Pattern => "pattern".into(),
                SourceArg::Sim => "pusht".into(),
                SourceArg::Gstreamer => "camera".into(),
            });
            // A camera paces itself (see docs/cameras.md).
            let pacing = if source == SourceArg::Gstreamer { Pacing::Fast } else { Pacing::Realtime };
            let n = self.robots.unwrap_or(1);
            anyhow::ensure!(n >= 1, "--robots must be at least 1");
            cfg.streams = (0..n)
                .map(|i| {
                    let robot = RobotId::new(format!("{prefix}-{i}")).context("--robot-prefix")?;
                    let mut source = spec.clone();
                    if let SourceSpec::Sim(c) = &mut source {
                        c.seed += 1000 * i as u64;
                        let mine: Vec<_> =
                            faults.iter().filter(|(r, _)| r.as_ref().is_none_or(|r| *r == robot)).collect();
                        anyhow::ensure!(mine.len() <= 1, "--fault: more than one fault for robot {robot}");
                        c.fault = mine.first().map(|(_, f)| f.clone());
                    }
                    let phase = self.phases.phase(i, n, self.seed);
                    Ok(StreamConfig { robot, source, pacing, phase, ..StreamConfig::default() })
                })
                .collect::<anyhow::Result<_>>()?;
            for (r, _) in &faults {
                if let Some(r) = r {
                    anyhow::ensure!(
                        cfg.streams.iter().any(|s| s.robot == *r),
                        "--fault: no generated robot {r} (robots are {prefix}-0 .. {prefix}-{})",
                        n - 1
                    );
                }
            }
        }
        for s in &mut cfg.streams {
            if let Some(f) = self.fps {
                s.fps = Some(f);
            }
            if let Some(p) = self.pacing {
                s.pacing = p;
            }
            if let Some(m) = self.max_frames {
                s.max_frames = Some(m);
            }
            if let Some(e) = self.episode_steps {
                s.episode_steps = e;
            }
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        ingest: IngestArgs,
    }

    fn phases_of(flags: &[&str]) -> Vec<f64> {
        let args =
            Cli::try_parse_from(["ingest", "--source", "pattern", "--robots", "50"].iter().chain(flags)).unwrap();
        args.ingest.into_config().unwrap().streams.iter().map(|s| s.phase).collect()
    }

    #[test]
    fn generated_streams_get_the_phases_asked_for() {
        assert!(phases_of(&[]).iter().all(|&p| p == 0.0), "aligned is the default");
        let even = phases_of(&["--phases", "even"]);
        assert_eq!((even[0], even[25], even[49]), (0.0, 0.5, 0.98));
        let random = phases_of(&["--phases", "random", "--seed", "7"]);
        assert!(random.iter().all(|p| (0.0..1.0).contains(p)), "{random:?}");
        assert_eq!(random, phases_of(&["--phases", "random", "--seed", "7"]), "a seed gives the same phases");
        assert_ne!(random, phases_of(&["--phases", "random", "--seed", "8"]));
        // Spread over the period: every quarter of it holds some of the 50.
        for q in 0..4 {
            let inside = random.iter().filter(|&&p| (p * 4.0) as usize == q).count();
            assert!((5..=20).contains(&inside), "quarter {q}: {inside} of 50 in {random:?}");
        }
    }
}
