//! `wmwatch-tokenizer`: parses flags, sets up tracing, runs the service.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "wmwatch-tokenizer",
    version,
    about = "wmwatch tokenizer: frames through the ONNX image encoder into latents"
)]
struct Cli {
    #[command(flatten)]
    args: wmwatch_tokenizer::cli::TokenizerArgs,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> std::process::ExitCode {
    wmwatch_runtime::telemetry::init_tracing();
    wmwatch_runtime::service::main("wmwatch-tokenizer", Cli::parse().args.into_config(), wmwatch_tokenizer::run).await
}
