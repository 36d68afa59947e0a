//! `wmwatch sim`: record simulator data sets (`wmwatch_sim::record`), check the expert and the
//! faults, draw a contact sheet.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use wmwatch_dataset::ImageEncoding;
use wmwatch_plot::font::{draw_text, text_width};
use wmwatch_sim::record::{self, FaultBatch, RecordPlan};
use wmwatch_sim::{Episode, FaultMode, FaultSpec, SimConfig, TimeVariation};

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
    #[arg(long, value_name = "MIN:MAX", default_value = "1:1", value_parser = wmwatch_ingest::cli::parse_pace)]
    pub pace: [f32; 2],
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

fn record(a: RecordArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.max_start_delay.is_finite() && a.max_start_delay >= 0.0,
        "--max-start-delay {} must be a non-negative number of seconds",
        a.max_start_delay
    );
    let mut faults = Vec::new();
    for f in &a.faults {
        let batch: FaultBatch = f.parse().with_context(|| format!("--fault {f:?}"))?;
        anyhow::ensure!(
            batch.onset < a.steps,
            "--fault {f:?}: onset {} is not before the episode's end ({} steps)",
            batch.onset,
            a.steps
        );
        faults.push(batch);
    }
    anyhow::ensure!(
        a.nominal > 0 || !faults.is_empty(),
        "nothing to record: give --nominal N and/or --fault MODE:COUNT"
    );
    let plan = RecordPlan {
        nominal: a.nominal,
        faults,
        seed: a.seed,
        base: SimConfig { seed: 0, image_size: a.size, fps: a.fps, steps: a.steps, ..SimConfig::default() },
        timing: TimeVariation { max_start_delay_s: a.max_start_delay, pace: a.pace },
    };
    let jobs = record::jobs(&plan)?;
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
    let done = record::record(&a.out, &jobs, encoding, threads, a.split_seed, &|| bar.inc(1));
    bar.finish_and_clear();
    let (ds, recorded) = done?;
    let secs = start.elapsed().as_secs_f64();
    let bytes: u64 = recorded.iter().map(|r| r.bytes).sum();
    println!(
        "recorded {} episodes of {} steps into {} in {secs:.1} s ({:.1} MB, {threads} threads)",
        recorded.len(),
        a.steps,
        a.out.display(),
        bytes as f64 / 1e6
    );
    print!("{}", record::mode_table(&recorded));
    print!("{}", ds.summary());
    Ok(())
}

fn check(a: CheckArgs) -> anyhow::Result<()> {
    let base = SimConfig { image_size: a.size, ..SimConfig::default() };
    let faults = wmwatch_sim::all_faults(a.onset);
    let start = Instant::now();
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let rows = wmwatch_sim::fault_effects_parallel(&base, a.seed..a.seed + a.seeds, &faults, threads)?;
    println!(
        "{} seeds per row from seed {}, {} steps at {} fps, faults from step {} ({:.1} s)\n",
        a.seeds,
        a.seed,
        base.steps,
        base.fps,
        a.onset,
        start.elapsed().as_secs_f64()
    );
    print!("{}", wmwatch_sim::effects_table(&rows, base.steps));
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
