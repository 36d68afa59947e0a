//! Rust (this crate, through `ort`) against Python (`onnxruntime`) on the same encoder, batch
//! sizes and thread count, in one go; prints frames/s and the ratios.
//!
//! ```sh
//! scripts/setup   # the library, and numpy + onnxruntime in .local/venv
//! cargo run --release -p wmwatch-encoder --example bench_compare -- [--threads 2] [--seconds 1]
//! ```
//! Both sides time back-to-back runs on pre-processed input for `--seconds` per round and
//! report the best and the median of `--rounds` rounds, alternating between the two sides (so a
//! busy machine slows both alike; the best round is the least disturbed). The Python side is
//! `benches/ort_python.py`.

#![allow(clippy::unwrap_used)] // an example: a failed unwrap stops a run nobody serves

use std::process::Command;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use wmwatch_encoder::{Encoder, EncoderOptions, workspace_root};

/// Compare Rust and Python ONNX Runtime throughput on an encoder.
#[derive(Debug, Parser)]
struct Args {
    /// The ONNX encoder (default: the bundled 128x128 one).
    #[arg(long)]
    model: Option<std::path::PathBuf>,
    /// ONNX Runtime intra-op threads, both sides.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Seconds per timing round.
    #[arg(long, default_value_t = 0.5)]
    seconds: f64,
    /// Timing rounds per side; on a shared machine the best round is the least disturbed.
    #[arg(long, default_value_t = 9)]
    rounds: usize,
    /// What a round's seconds count: `wall` time, or the process's `cpu` time (user + system),
    /// which a busy machine disturbs far less; use `cpu` with `--threads 1` (with more threads
    /// ONNX Runtime's spinning workers add CPU time without adding work).
    #[arg(long, value_enum, default_value_t = Clock::Wall)]
    clock: Clock,
    /// Batch sizes.
    #[arg(long, num_args = 1.., default_values_t = [1usize, 8, 32])]
    batches: Vec<usize>,
}

/// How rounds are timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Clock {
    /// Elapsed time.
    Wall,
    /// The process's CPU time.
    Cpu,
}

impl Clock {
    /// Seconds on this clock since an arbitrary origin.
    fn now(self) -> f64 {
        match self {
            Clock::Wall => {
                static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
                START.get_or_init(Instant::now).elapsed().as_secs_f64()
            }
            Clock::Cpu => {
                let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
                // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant.
                let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
                assert_eq!(rc, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID)");
                ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
            }
        }
    }
}

/// A full input batch of one size, run through the shared encoder.
struct RustCase {
    inputs: wmwatch_encoder::InputBatch,
    latents: wmwatch_encoder::Latents,
}

impl RustCase {
    fn new(encoder: &mut Encoder, batch: usize) -> anyhow::Result<Self> {
        let (h, w) = encoder.input_size();
        let mut inputs = wmwatch_encoder::InputBatch::new(batch, h, w);
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..batch {
            for v in inputs.push_planar()?.iter_mut() {
                // xorshift: uniform in [-1, 1), like the Python side's input.
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                *v = (state >> 40) as f32 / (1u64 << 23) as f32 - 1.0;
            }
        }
        let mut case = Self { inputs, latents: encoder.latents() };
        for _ in 0..3 {
            case.run(encoder)?;
        }
        Ok(case)
    }

    fn run(&mut self, encoder: &mut Encoder) -> anyhow::Result<()> {
        Ok(encoder.encode_batch(&mut self.inputs, &mut self.latents)?)
    }

    /// Frames per second of `clock` over back-to-back runs for `seconds` of it.
    fn round(&mut self, encoder: &mut Encoder, seconds: f64, clock: Clock) -> anyhow::Result<f64> {
        let (mut runs, start) = (0usize, clock.now());
        loop {
            self.run(encoder)?;
            runs += 1;
            let elapsed = clock.now() - start;
            if elapsed >= seconds {
                return Ok((runs * self.inputs.len()) as f64 / elapsed);
            }
        }
    }
}

fn python_fps(args: &Args, model: &std::path::Path) -> anyhow::Result<Vec<(usize, f64)>> {
    let root = workspace_root();
    let python = root.join(".local/venv/bin/python");
    let script = root.join("crates/ml/encoder/benches/ort_python.py");
    let output = Command::new(&python)
        .arg(&script)
        .arg("--model")
        .arg(model)
        .args(["--threads", &args.threads.to_string(), "--seconds", &args.seconds.to_string(), "--rounds", "1"])
        .args(["--clock", if args.clock == Clock::Cpu { "cpu" } else { "wall" }])
        .arg("--batches")
        .args(args.batches.iter().map(ToString::to_string))
        .output()
        .with_context(|| format!("running {} (run scripts/setup)", python.display()))?;
    anyhow::ensure!(
        output.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&output.stderr).trim()
    );
    String::from_utf8(output.stdout)?
        .lines()
        .map(|line| match line.split_whitespace().collect::<Vec<_>>().as_slice() {
            ["batch", b, "fps", f] => Ok((b.parse()?, f.parse()?)),
            _ => anyhow::bail!("unexpected line from ort_python.py: {line}"),
        })
        .collect()
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("bench_compare: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> anyhow::Result<()> {
    let model = args.model.clone().unwrap_or_else(|| workspace_root().join("models/bundled-dct8-128.onnx"));
    // One session for every batch size, as on the Python side.
    let options = EncoderOptions {
        threads: args.threads,
        batch: args.batches.iter().copied().max(),
        ..EncoderOptions::default()
    };
    let mut encoder = Encoder::load(&model, &options).with_context(|| format!("loading {}", model.display()))?;
    let mut cases: Vec<RustCase> =
        args.batches.iter().map(|&b| RustCase::new(&mut encoder, b)).collect::<anyhow::Result<_>>()?;
    // Rounds alternate between the two sides, so a busy machine slows both alike.
    let (mut rust, mut python) = (vec![Vec::new(); cases.len()], vec![Vec::new(); cases.len()]);
    for _ in 0..args.rounds {
        for (case, rates) in cases.iter_mut().zip(&mut rust) {
            rates.push(case.round(&mut encoder, args.seconds, args.clock)?);
        }
        let round = python_fps(&args, &model)?;
        anyhow::ensure!(round.iter().map(|(b, _)| *b).eq(args.batches.iter().copied()), "batch lists differ");
        for ((_, fps), rates) in round.into_iter().zip(&mut python) {
            rates.push(fps);
        }
    }
    let best = |rates: &[f64]| rates.iter().copied().fold(0.0, f64::max);
    let median = |rates: &[f64]| {
        let mut r = rates.to_vec();
        r.sort_by(f64::total_cmp);
        r[r.len() / 2]
    };
    println!(
        "model {}, {} intra-op threads, {} interleaved rounds of {} {:?}-clock s; best (median) frames/s",
        model.display(),
        args.threads,
        args.rounds,
        args.seconds,
        args.clock
    );
    println!("{:>6} {:>22} {:>22} {:>12}", "batch", "rust", "python", "rust/python");
    for ((b, r), p) in args.batches.iter().zip(&rust).zip(&python) {
        println!(
            "{b:>6} {:>22} {:>22} {:>12.2}",
            format!("{:.0} ({:.0})", best(r), median(r)),
            format!("{:.0} ({:.0})", best(p), median(p)),
            best(r) / best(p)
        );
    }
    if let (Some(b0), Some(bn)) = (args.batches.first(), args.batches.last()) {
        let n = rust.len() - 1;
        println!(
            "batch {bn} / batch {b0} (best frames/s): rust {:.2}x, python {:.2}x",
            best(&rust[n]) / best(&rust[0]),
            best(&python[n]) / best(&python[0])
        );
    }
    Ok(())
}
