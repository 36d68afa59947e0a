//! `wmwatch-tokenizer`: parses flags and launches the service (the same code path as `wmwatch tokenizer`).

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

fn main() -> std::process::ExitCode {
    match wmwatch_runtime::service::parse_args::<Cli>() {
        Ok(cli) => wmwatch_tokenizer::launch("wmwatch-tokenizer", cli.args).into(),
        Err(exit) => exit.into(),
    }
}
