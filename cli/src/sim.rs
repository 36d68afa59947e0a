//! `wmwatch sim`: record simulator data sets, check the expert and the faults, draw a contact
//! sheet.

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use wmwatch_dataset::manifest::{PAPER_PROPORTIONS, entry};
use wmwatch_dataset::{Dataset, EpisodeMeta, EpisodeWriter, ImageEncoding, Label};
use wmwatch_sim::{Episode, FaultMode, FaultSpec, SUCCESS_COVERAGE, SimConfig, TimeVariation, Twin};

use wmwatch_plot::font::{draw_text, text_width};

/// `wmwatch sim ...`
#[derive(Debug, clap::Subcommand)]
pub enum SimCmd {
    /// Record a data set of simulator episodes (MCAP) with a manifest of splits.
    Record(RecordArgs),
    /// Print the expert's nominal success rate over many seeds and what each fault does to the
    /// dynamics and the outcome.
    Check(CheckArgs),
    /// Draw a PNG contact sheet: a few frames of one episode per fault mode.
    ContactSheet(SheetArgs),
}

/// Flags of `wmwatch sim record`.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// Output data set folder (must not hold a data set yet).
    #[arg(long)]
    pub out: PathBuf,
    /// Nominal episodes.
    #[arg(long, default_value_t = 0)]
    pub nominal: usize,
    /// Failure episodes: MODE:COUNT[@ONSET], repeatable (e.g. friction-zero:64@100).
    #[arg(long = "fault", value_name = "MODE:COUNT[@ONSET]")]
    pub faults: Vec<String>,
    /// Base seed; nominal episode i uses seed + i, fault mode m's episode j uses
    /// seed + 1000000 * (m + 1) + j (m = the mode's index in the list of modes).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Camera frame side in pixels.
    #[arg(long, default_value_t = 96)]
    pub size: u32,
    /// Frames per second.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Steps per episode (episodes do not stop at success).
    #[arg(long, default_value_t = 300)]
    pub steps: u32,
    /// Store raw rgb8 images instead of PNG.
    #[arg(long)]
    pub raw: bool,
    /// Seed of the split assignment.
    #[arg(long, default_value_t = 0)]
    pub split_seed: u64,
    /// Worker threads (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Nominal variation in time: each episode (nominal or not) idles at its start for a
    /// number of steps drawn uniformly from 0 to this many seconds.
    #[arg(long, value_name = "SECONDS", default_value_t = 0.0)]
    pub max_start_delay: f64,
    /// Nominal variation in pace: each episode's expert runs at a pace drawn uniformly from
    /// MIN:MAX times the nominal speed (e.g. 0.8:1.2).
    #[arg(long, value_name = "MIN:MAX", default_value = "1:1", value_parser = parse_pace)]
    pub pace: [f32; 2],
}

/// Parses `MIN:MAX` (or one number for both) as a pace range inside the simulator's limits.
fn parse_pace(s: &str) -> Result<[f32; 2], String> {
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

/// Flags of `wmwatch sim check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// Seeds per row.
    #[arg(long, default_value_t = 100)]
    pub seeds: u64,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fault onset step.
    #[arg(long, default_value_t = 0)]
    pub onset: u32,
    /// Camera frame side (rendering is part of every step).
    #[arg(long, default_value_t = 96)]
    pub size: u32,
}

/// Flags of `wmwatch sim contact-sheet`.
#[derive(Debug, clap::Args)]
pub struct SheetArgs {
    /// Output PNG.
    #[arg(long, default_value = "docs/contact-sheet.png")]
    pub out: PathBuf,
    /// Seed of every row's episode.
    #[arg(long, default_value_t = 3)]
    pub seed: u64,
    /// Frames per row.
    #[arg(long, default_value_t = 6)]
    pub frames: usize,
    /// Frame side in pixels.
    #[arg(long, default_value_t = 128)]
    pub size: u32,
    /// Fault onset step.
    #[arg(long, default_value_t = 40)]
    pub onset: u32,
}

/// Runs a sim subcommand.
pub fn run(cmd: SimCmd) -> anyhow::Result<()> {
    match cmd {
        SimCmd::Record(a) => record(a),
        SimCmd::Check(a) => check(a),
        SimCmd::ContactSheet(a) => contact_sheet(a),
    }
}

/// One episode to record.
#[derive(Debug, Clone)]
struct Job {
    id: String,
    cfg: SimConfig,
}

/// Parses `MODE:COUNT[@ONSET]`.
fn parse_fault_arg(s: &str) -> anyhow::Result<(FaultMode, usize, u32)> {
    let (mode, rest) =
        s.split_once(':').ok_or_else(|| anyhow::anyhow!("--fault {s:?}: expected MODE:COUNT[@ONSET]"))?;
    let mode: FaultMode = mode.parse().map_err(|e| anyhow::anyhow!("--fault {s:?}: {e}"))?;
    let (count, onset) = rest.split_once('@').unwrap_or((rest, "0"));
    let count = count.parse().map_err(|_| anyhow::anyhow!("--fault {s:?}: count {count:?} is not a number"))?;
    let onset = onset.parse().map_err(|_| anyhow::anyhow!("--fault {s:?}: onset {onset:?} is not a step number"))?;
    Ok((mode, count, onset))
}

fn jobs(a: &RecordArgs) -> anyhow::Result<Vec<Job>> {
    anyhow::ensure!(
        a.max_start_delay.is_finite() && a.max_start_delay >= 0.0,
        "--max-start-delay {} must be a non-negative number of seconds",
        a.max_start_delay
    );
    let timing = TimeVariation { max_start_delay_s: a.max_start_delay, pace: a.pace };
    let base = SimConfig { seed: 0, image_size: a.size, fps: a.fps, steps: a.steps, ..SimConfig::default() };
    let mut jobs: Vec<Job> = (0..a.nominal)
        .map(|i| Job {
            id: format!("nominal-{i:05}"),
            cfg: timing.apply(SimConfig { seed: a.seed + i as u64, ..base.clone() }),
        })
        .collect();
    // A mode given more than once (e.g. at two onsets) numbers its episodes on from where its
    // previous --fault left off, so ids and seeds stay distinct.
    let mut next: std::collections::HashMap<FaultMode, usize> = std::collections::HashMap::new();
    for f in &a.faults {
        let (mode, count, onset) = parse_fault_arg(f)?;
        anyhow::ensure!(
            onset < a.steps,
            "--fault {f:?}: onset {onset} is not before the episode's end ({} steps)",
            a.steps
        );
        let m = FaultMode::ALL.iter().position(|x| *x == mode).expect("ALL lists every mode") as u64;
        let first = next.get(&mode).copied().unwrap_or(0);
        next.insert(mode, first + count);
        for j in first..first + count {
            let cfg = timing.apply(SimConfig {
                seed: a.seed + 1_000_000 * (m + 1) + j as u64,
                fault: Some(FaultSpec::new(mode, onset)),
                ..base.clone()
            });
            jobs.push(Job { id: format!("{}-{j:05}", mode.name()), cfg });
        }
    }
    anyhow::ensure!(!jobs.is_empty(), "nothing to record: give --nominal N and/or --fault MODE:COUNT");
    // Validate every config before writing anything.
    for j in &jobs {
        Episode::new(j.cfg.clone()).map_err(|e| anyhow::anyhow!("episode {}: {e}", j.id))?;
    }
    Ok(jobs)
}

/// What recording one episode gave.
struct Recorded {
    meta: EpisodeMeta,
    fault: String,
    first_success: Option<u32>,
    bytes: u64,
}

impl Recorded {
    /// Steps from the onset to the first evidence, where both exist.
    fn evidence_lag(&self) -> Option<u64> {
        Some(self.meta.first_evidence_step? - self.meta.fault_onset_step?)
    }
}

fn record_one(ds: &Dataset, job: &Job, encoding: ImageEncoding) -> anyhow::Result<Recorded> {
    let cfg = &job.cfg;
    let fault = cfg.fault.map(|f| f.mode.name().to_string()).unwrap_or_else(|| "none".into());
    let mut meta = EpisodeMeta {
        episode_id: job.id.parse()?,
        label: if cfg.fault.is_some() { Label::Failure } else { Label::Nominal },
        fault_mode: fault.clone(),
        fault_onset_step: cfg.fault.map(|f| u64::from(f.onset_step)),
        fault_strength: cfg.fault.map(|f| f64::from(f.strength)),
        first_evidence_step: None,
        start_delay_steps: None,
        pace: None,
        seed: Some(cfg.seed),
        fps: cfg.fps,
        cameras: vec!["top".parse()?],
        image_width: cfg.image_size,
        image_height: cfg.image_size,
        state_dim: 2,
        action_dim: 2,
        success: None,
        robot: None,
        source: Some(format!("wmwatch-sim {}", env!("CARGO_PKG_VERSION"))),
    };
    meta.start_delay_steps = (cfg.start_delay_steps > 0).then_some(u64::from(cfg.start_delay_steps));
    meta.pace = (cfg.pace != 1.0).then_some(f64::from(cfg.pace));
    // Success and the fault's first evidence are only known at the end, but the metadata goes
    // first: run the episode once beside its fault-free twin to learn them (physics is cheap
    // next to encoding), then record it for real.
    let mut probe = Episode::new(cfg.clone())?;
    let mut twin = cfg.fault.is_some().then(|| Twin::new(cfg)).transpose()?;
    let mut scratch = vec![0u8; probe.frame_len()];
    let mut first_success = None;
    while !probe.is_done() {
        let r = probe.step(&mut scratch);
        if first_success.is_none() && r.coverage > SUCCESS_COVERAGE {
            first_success = Some(r.step);
        }
        if let Some(t) = &mut twin {
            t.observe(&probe, &r);
        }
    }
    meta.success = Some(first_success.is_some());
    meta.first_evidence_step = twin.and_then(|t| t.first_evidence()).map(u64::from);

    let path = ds.episode_path(&job.id);
    let mut w = EpisodeWriter::create(&path, &meta, encoding)?;
    let mut ep = Episode::new(cfg.clone())?;
    let mut obs = vec![0u8; ep.frame_len()];
    ep.render_into(&mut obs);
    let mut next = vec![0u8; ep.frame_len()];
    let dt_ns = (1e9 / cfg.fps).round() as u64;
    while !ep.is_done() {
        // Step k: the observation and state before the step, the action commanded at them.
        let k = u64::from(ep.steps_taken());
        let state = ep.state();
        let r = ep.step(&mut next);
        w.write_step(k * dt_ns, &[&obs], &state, &r.action)?;
        std::mem::swap(&mut obs, &mut next);
    }
    let path = w.finish()?;
    let bytes = fs_err::metadata(&path).map(|m| m.len()).unwrap_or(0);
    Ok(Recorded { meta, fault, first_success, bytes })
}

fn record(a: RecordArgs) -> anyhow::Result<()> {
    let jobs = jobs(&a)?;
    if a.out.join(wmwatch_dataset::manifest::MANIFEST_FILE).exists() {
        anyhow::bail!("{} already holds a data set; choose another --out", a.out.display());
    }
    fs_err::create_dir_all(a.out.join(wmwatch_dataset::manifest::EPISODES_DIR))?;
    let mut ds = Dataset::new(&a.out);
    let encoding = if a.raw { ImageEncoding::Raw } else { ImageEncoding::Png };
    let threads = a.jobs.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).max(1);
    let bar = indicatif::ProgressBar::new(jobs.len() as u64).with_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} episodes ({per_sec}, eta {eta}) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    let start = Instant::now();
    let next = AtomicUsize::new(0);
    let results = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(i) else { break };
                    let r = record_one(&ds, job, encoding).map_err(|e| anyhow::anyhow!("episode {}: {e:#}", job.id));
                    bar.inc(1);
                    results.lock().expect("not poisoned").push((i, r));
                }
            });
        }
    });
    bar.finish_and_clear();
    let mut results = results.into_inner().expect("not poisoned");
    results.sort_by_key(|(i, _)| *i);
    let mut recorded = Vec::new();
    for (_, r) in results {
        recorded.push(r?);
    }
    for (job, r) in jobs.iter().zip(&recorded) {
        let file = format!("{}/{}.mcap", wmwatch_dataset::manifest::EPISODES_DIR, job.id);
        ds.manifest.episodes.push(entry(&r.meta, file, u64::from(job.cfg.steps)));
    }
    ds.assign_splits(PAPER_PROPORTIONS, a.split_seed);
    ds.save()?;

    let secs = start.elapsed().as_secs_f64();
    let bytes: u64 = recorded.iter().map(|r| r.bytes).sum();
    println!(
        "recorded {} episodes of {} steps into {} in {secs:.1} s ({:.1} MB, {threads} threads)",
        recorded.len(),
        a.steps,
        a.out.display(),
        bytes as f64 / 1e6
    );
    println!(
        "{:<16} {:>8} {:>9} {:>22} {:>14} {:>22}",
        "mode", "episodes", "success", "steps to success (mean)", "with evidence", "onset->evidence median"
    );
    let mut modes: Vec<String> = recorded.iter().map(|r| r.fault.clone()).collect();
    modes.dedup();
    for m in modes {
        let rs: Vec<&Recorded> = recorded.iter().filter(|r| r.fault == m).collect();
        let ok: Vec<u32> = rs.iter().filter_map(|r| r.first_success).collect();
        let mean = if ok.is_empty() {
            "-".into()
        } else {
            format!("{:.1}", ok.iter().map(|&s| f64::from(s) + 1.0).sum::<f64>() / ok.len() as f64)
        };
        let name = if m == "none" { "nominal" } else { &m };
        let mut lags: Vec<u64> = rs.iter().filter_map(|r| r.evidence_lag()).collect();
        lags.sort_unstable();
        let (with, lag) = if m == "none" {
            ("-".to_string(), "-".to_string())
        } else if lags.is_empty() {
            ("0".to_string(), "-".to_string())
        } else {
            (lags.len().to_string(), format!("{} steps", lags[lags.len() / 2]))
        };
        println!(
            "{name:<16} {:>8} {:>8.1}% {mean:>22} {with:>14} {lag:>22}",
            rs.len(),
            100.0 * ok.len() as f64 / rs.len() as f64
        );
    }
    print!("{}", crate::dataset::info(&ds));
    Ok(())
}

fn check(a: CheckArgs) -> anyhow::Result<()> {
    let base = SimConfig { image_size: a.size, ..SimConfig::default() };
    let faults = wmwatch_sim::all_faults(a.onset);
    let start = Instant::now();
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let rows: Vec<_> = std::thread::scope(|s| {
        let chunks: Vec<_> = faults.chunks(faults.len().div_ceil(threads)).collect();
        let handles: Vec<_> = chunks
            .into_iter()
            .map(|chunk| {
                let base = base.clone();
                s.spawn(move || wmwatch_sim::fault_effects(&base, a.seed..a.seed + a.seeds, chunk))
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("no panic")).collect()
    });
    let rows: Vec<_> = rows.into_iter().collect::<Result<Vec<_>, _>>()?.into_iter().flatten().collect();
    println!(
        "{} seeds per row from seed {}, {} steps at {} fps, faults from step {} ({:.1} s)\n",
        a.seeds,
        a.seed,
        base.steps,
        base.fps,
        a.onset,
        start.elapsed().as_secs_f64()
    );
    println!(
        "{:<16} {:>9} {:>10} {:>13} {:>15} {:>22}",
        "mode", "success", "at end", "mean steps", "final coverage", "T travel 1 s after push"
    );
    for r in &rows {
        let name = r.fault.map(|f| f.mode.name().to_string()).unwrap_or_else(|| "nominal".into());
        println!(
            "{name:<16} {:>8.1}% {:>9.1}% {:>13} {:>15.3} {:>16.1} units ({} releases)",
            100.0 * r.success_rate,
            100.0 * r.final_success_rate,
            if r.mean_steps_to_success.is_finite() { format!("{:.1}", r.mean_steps_to_success) } else { "-".into() },
            r.mean_final_coverage,
            r.mean_post_contact_travel,
            r.release_events
        );
    }
    let nominal = &rows[0];
    println!(
        "\nexpert: {:.1}% of {} nominal episodes reach coverage > {SUCCESS_COVERAGE} within {} steps (target >= 90%)",
        100.0 * nominal.success_rate,
        nominal.episodes,
        base.steps
    );
    Ok(())
}

fn contact_sheet(a: SheetArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.frames >= 1, "--frames must be at least 1");
    let rows: Vec<Option<FaultMode>> = std::iter::once(None).chain(FaultMode::ALL.iter().copied().map(Some)).collect();
    let size = a.size as usize;
    let (gap, scale) = (4usize, 2usize);
    let label_w = text_width("camera-blackout", scale) + 2 * gap;
    let header_h = 7 * scale + 2 * gap;
    let width = label_w + a.frames * (size + gap);
    let height = header_h + rows.len() * (size + gap);
    let mut sheet = vec![255u8; width * height * 3];
    let steps = SimConfig::default().steps;
    let picks: Vec<u32> =
        (0..a.frames).map(|i| ((i as u64 * u64::from(steps - 1)) / (a.frames.max(2) as u64 - 1)) as u32).collect();
    for (c, step) in picks.iter().enumerate() {
        draw_text(&mut sheet, width, label_w + c * (size + gap), gap, &format!("step {step}"), scale, [60, 60, 60]);
    }
    for (r, mode) in rows.iter().enumerate() {
        let y0 = header_h + r * (size + gap);
        let name = mode.map(|m| m.name()).unwrap_or("nominal");
        draw_text(&mut sheet, width, gap, y0 + size / 2 - 7, name, scale, [0, 0, 0]);
        let fault = mode.map(|m| FaultSpec::new(m, a.onset));
        let mut ep = Episode::new(SimConfig { seed: a.seed, image_size: a.size, fault, ..SimConfig::default() })?;
        let mut frame = vec![0u8; ep.frame_len()];
        ep.render_into(&mut frame);
        let mut k = 0u32;
        for (c, &want) in picks.iter().enumerate() {
            while k < want {
                ep.step(&mut frame);
                k += 1;
            }
            let x0 = label_w + c * (size + gap);
            for y in 0..size {
                let src = &frame[y * size * 3..(y + 1) * size * 3];
                let at = ((y0 + y) * width + x0) * 3;
                sheet[at..at + size * 3].copy_from_slice(src);
            }
        }
    }
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs_err::create_dir_all(dir)?;
    }
    let mut png = Vec::new();
    wmwatch_dataset::writer::encode_png(&mut png, width as u32, height as u32, &sheet)?;
    fs_err::write(&a.out, png)?;
    println!(
        "wrote {} ({width}x{height}: {} rows of {} frames, faults from step {})",
        a.out.display(),
        rows.len(),
        a.frames,
        a.onset
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn fault_args_parse_or_say_why() {
        let (m, n, o) = super::parse_fault_arg("friction-zero:64@100").unwrap();
        assert_eq!((m.name(), n, o), ("friction-zero", 64, 100));
        assert_eq!(super::parse_fault_arg("recolor-green:3").unwrap().2, 0);
        assert!(super::parse_fault_arg("nope:3").unwrap_err().to_string().contains("nope"));
        assert!(super::parse_fault_arg("friction-zero").unwrap_err().to_string().contains("MODE:COUNT"));
    }
}
