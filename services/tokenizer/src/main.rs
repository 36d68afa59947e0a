//! `wmwatch-tokenizer`: parses flags, sets up tracing, runs the service.

use clap::Parser;
use wmwatch_runtime::config::CommonArgs;

/// wmwatch tokenizer: frames from shared memory through the ONNX image encoder into latents.
#[derive(Debug, Parser)]
#[command(name = "wmwatch-tokenizer", version)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    /// Encoder: `bundled` or a path to an ONNX encoder (overrides `encoder.model`).
    #[arg(long, env = "WMWATCH_ENCODER")]
    encoder: Option<String>,
    /// Input size of the bundled encoder, 96 or 128 (overrides `encoder.input_size`).
    #[arg(long)]
    input_size: Option<u32>,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> std::process::ExitCode {
    wmwatch_runtime::telemetry::init_tracing();
    let cli = Cli::parse();
    let config = cli.common.load::<wmwatch_tokenizer::TokenizerConfig>().map(|mut c| {
        if let Some(e) = cli.encoder {
            c.encoder.model = e;
        }
        if let Some(s) = cli.input_size {
            c.encoder.input_size = s;
        }
        c
    });
    let config = match config.and_then(|c| c.validate().map(|_| c)) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("wmwatch-tokenizer: {e:#}");
            return std::process::ExitCode::from(2);
        }
    };
    let shutdown = wmwatch_runtime::Shutdown::new();
    shutdown.trigger_on_signals();
    match wmwatch_tokenizer::run(config, wmwatch_runtime::metrics::new_registry(), shutdown).await {
        Ok(_) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("wmwatch-tokenizer: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
