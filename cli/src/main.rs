//! `wmwatch`: the command-line tool. Thin: each subcommand parses its flags and calls library code.

mod alarms;
mod baseline;
mod certs;
mod clip;
mod dataset;
mod encode;
mod eval;
mod frames;
mod import_lerobot;
mod import_rosbag;
mod probe;
mod router;
mod score;
mod sim;
mod train;
mod view;

use clap::{Parser, Subcommand};

use wmwatch_runtime::service::Exit;

#[derive(Debug, Parser)]
#[command(
    name = "wmwatch",
    version,
    about = "Runtime failure detection for robot manipulators with a foundational world model"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the pipeline on the built-in defaults and print a per-second summary.
    Run(Box<wmwatch_launch::run::RunArgs>),
    /// Load test: N synthetic robots through every stage, for a sweep of N; throughput,
    /// capture-to-score and capture-to-alarm latency, CPU, memory and drops per level.
    Load(wmwatch_launch::load::LoadArgs),
    /// Run the ingest service in this process (same as the wmwatch-ingest binary).
    Ingest(Box<wmwatch_ingest::cli::IngestArgs>),
    /// Run the tokenizer service in this process (same as the wmwatch-tokenizer binary).
    Tokenizer(Box<wmwatch_tokenizer::cli::TokenizerArgs>),
    /// Run the scorer service in this process (same as the wmwatch-scorer binary).
    Scorer(Box<wmwatch_scorer::cli::ScorerArgs>),
    /// Run the alerter service in this process (same as the wmwatch-alerter binary).
    Alerter(Box<wmwatch_alerter::AlerterArgs>),
    /// Run the recorder service in this process (same as the wmwatch-recorder binary): alarm
    /// clips of what the robot saw, cut from shared memory on the robot's host.
    Recorder(Box<wmwatch_recorder::RecorderArgs>),
    /// The technician's client: alarm history from the alerter's journal, then live alarms.
    Alarms(Box<alarms::AlarmsArgs>),
    /// Print what arrives on the shared-memory frame path: rate, sizes, lag, losses.
    Frames(frames::FramesArgs),
    /// The live view in Foxglove: a Foxglove WebSocket server streaming each robot's scores
    /// against their thresholds, alarms, liveliness and (on the robot's host) camera frames.
    View(Box<view::ViewArgs>),
    /// The Push-T simulator: record data sets, check the expert and faults, contact sheets.
    #[command(subcommand)]
    Sim(sim::SimCmd),
    /// Encode a data set once into a latent cache (one memory-mappable file per episode).
    Encode(encode::EncodeArgs),
    /// Train the world model on a data set's nominal train/val splits (from its latent cache).
    Train(Box<train::TrainArgs>),
    /// The paper's baselines (SPARC, PCA K-means, logpZO): train a method directory for
    /// `wmwatch eval --baseline`.
    #[command(subcommand)]
    Baseline(baseline::BaselineCmd),
    /// Write every episode's non-conformity score series (offline, the scorer's own code).
    Score(score::ScoreArgs),
    /// Fit the conformal thresholds on the calibration split and write a thresholds file.
    Calibrate(eval::CalibrateArgs),
    /// The paper's Table I and per-mode figures for every score, with plots, as JSON and Markdown.
    Eval(eval::EvalArgs),
    /// Certificates for a fleet across hosts: a CA, one certificate per host and role, the
    /// router's Zenoh file (mutual TLS, access control) and each host's Zenoh file.
    Certs(certs::CertsArgs),
    /// Try what a Zenoh identity (e.g. a host's certificate) may do: put, subscribe, query, liveliness.
    Probe(Box<probe::ProbeArgs>),
    /// A Zenoh router from a config file (e.g. the one `wmwatch certs` writes).
    Router(router::RouterArgs),
    /// Data sets: summarise, index, split.
    #[command(subcommand)]
    Dataset(dataset::DatasetCmd),
    /// Alarm clips: draw one as a PNG contact sheet, print what one holds.
    #[command(subcommand)]
    Clip(clip::ClipCommand),
}

fn main() -> std::process::ExitCode {
    let cli = match wmwatch_runtime::service::parse_args::<Cli>() {
        Ok(cli) => cli,
        Err(exit) => return exit.into(),
    };
    // The services: the launcher their own binaries use, so both give the same exit codes.
    let command = match cli.command {
        Command::Ingest(a) => return wmwatch_ingest::launch("wmwatch ingest", *a).into(),
        Command::Tokenizer(a) => return wmwatch_tokenizer::launch("wmwatch tokenizer", *a).into(),
        Command::Scorer(a) => {
            // SAFETY: in `main` before any thread starts (the services' runtimes start inside
            // `launch`, this command's in `run_command` below).
            unsafe { wmwatch_scorer::prepare_scoring_process() };
            return wmwatch_scorer::launch("wmwatch scorer", *a).into();
        }
        Command::Alerter(a) => return wmwatch_alerter::launch("wmwatch alerter", *a).into(),
        Command::Recorder(a) => return wmwatch_recorder::launch("wmwatch recorder", *a).into(),
        other => other,
    };
    // The offline commands that score episodes on one worker per core: one matmul thread each
    // (see `wmwatch_scorer::prepare_scoring_process`).
    if matches!(command, Command::Score(_) | Command::Calibrate(_) | Command::Eval(_)) {
        // SAFETY: still one thread: the async runtime starts in `run_command`, below.
        unsafe { wmwatch_scorer::prepare_scoring_process() };
    }
    run_command(command).into()
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn run_command(command: Command) -> Exit {
    wmwatch_runtime::telemetry::init_tracing();
    let result = match command {
        Command::Run(a) => wmwatch_launch::run::run(*a).await,
        Command::Load(a) => wmwatch_launch::load::run(a).await,
        Command::Ingest(_)
        | Command::Tokenizer(_)
        | Command::Scorer(_)
        | Command::Alerter(_)
        | Command::Recorder(_) => {
            unreachable!("main launches the services")
        }
        Command::Alarms(a) => alarms::run(*a).await,
        Command::Certs(a) => certs::run(a),
        Command::Router(a) => router::run(a).await,
        Command::Probe(a) => probe::run(*a).await,
        Command::Frames(a) => frames::frames(a).await,
        Command::View(a) => view::run(*a).await,
        Command::Dataset(c) => dataset::run(c),
        Command::Clip(c) => clip::run(c),
        Command::Sim(c) => sim::run(c),
        Command::Encode(a) => encode::run(a),
        Command::Train(a) => train::train(*a),
        Command::Baseline(c) => baseline::run(c),
        Command::Score(a) => score::run(a),
        Command::Calibrate(a) => eval::calibrate(a),
        Command::Eval(a) => eval::eval(a),
    };
    match result {
        Ok(()) => Exit::Ok,
        Err(e) => {
            eprintln!("wmwatch: {}", wmwatch_runtime::service::error_line(&e));
            Exit::Failure
        }
    }
}

/// A line above a progress bar, or on stdout when there is no terminal to draw the bar on.
pub fn say(bar: &indicatif::ProgressBar, line: String) {
    if bar.is_hidden() { println!("{line}") } else { bar.println(line) }
}

/// A progress bar per stage of a library operation (`wmwatch_pipeline::Progress`):
/// `<what> <elapsed> [bar] <unit> <pos>/<len> <msg>`.
#[derive(Debug, Default)]
pub struct Bars(std::sync::Mutex<Option<indicatif::ProgressBar>>);

impl Bars {
    fn slot(&self) -> std::sync::MutexGuard<'_, Option<indicatif::ProgressBar>> {
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }
}

impl wmwatch_pipeline::Progress for Bars {
    fn start(&self, what: &str, unit: &str, len: u64) {
        let template = format!("{what} {{elapsed_precise}} [{{bar:40}}] {unit} {{pos}}/{{len}} {{msg}}");
        let style = indicatif::ProgressStyle::with_template(&template).expect("valid").progress_chars("=> ");
        if let Some(old) = self.slot().replace(indicatif::ProgressBar::new(len).with_style(style)) {
            old.finish_and_clear();
        }
    }
    fn inc(&self) {
        if let Some(b) = &*self.slot() {
            b.inc(1);
        }
    }
    fn message(&self, text: String) {
        if let Some(b) = &*self.slot() {
            b.set_message(text);
        }
    }
    fn finish(&self) {
        if let Some(b) = self.slot().take() {
            b.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    /// Every subcommand's flags are consistent (an unknown id in `conflicts_with`, a duplicate
    /// short flag, ...): clap checks these only when a debug build parses that subcommand.
    #[test]
    fn the_command_line_is_consistent() {
        <super::Cli as clap::CommandFactory>::command().debug_assert();
    }
}
