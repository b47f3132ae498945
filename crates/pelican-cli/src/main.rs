//! `pelican`: the command-line face of pelican.
//!
//! Module map:
//! - [`allocator`]: glibc malloc settings for model work, applied at start-up.
//! - [`cli`]: the clap definition of every subcommand and flag.
//! - [`commands`]: one module per subcommand (`serve`, `rank`, `calibrate`, `evaluator`).
//! - [`config_file`]: `serve --config FILE` (TOML keys = serve's flags).
//! - [`input`]: readers of the JSON files the subcommands take.
//! - [`output`]: JSON and table rendering.
//! - [`progress`]: plain progress lines on stderr where no terminal shows the bar.
//! - [`error`]: [`error::CliError`] and its exit code.
//!
//! Exit codes: 0 success, 2 error (bad input, failed server); 1 is reserved for a failed
//! evaluation gate.

mod allocator;
mod cli;
mod commands;
mod config_file;
mod error;
mod input;
mod output;
mod progress;

use clap::Parser;

fn main() -> std::process::ExitCode {
    allocator::tune_for_model_work();
    let args = match config_file::expand(std::env::args_os().collect()) {
        Ok(args) => args,
        Err(error) => {
            eprintln!("error: {error}");
            return std::process::ExitCode::from(error.exit_code());
        }
    };
    let cli = cli::Cli::parse_from(args);
    match commands::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error}");
            std::process::ExitCode::from(error.exit_code())
        }
    }
}
