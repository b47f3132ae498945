//! `pelican`: the command-line face of pelican.
//!
//! Module map:
//! - [`cli`]: the clap definition of every subcommand and flag.
//! - [`commands`]: one module per subcommand (`serve`, `rank`, `calibrate`, `evaluator`).
//! - [`input`]: readers of the JSON files the subcommands take.
//! - [`output`]: JSON and table rendering.
//! - [`error`]: [`error::CliError`] and its exit code.
//!
//! Exit codes: 0 success, 2 error (bad input, failed server); 1 is reserved for a failed
//! evaluation gate.

mod cli;
mod commands;
mod error;
mod input;
mod output;

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = cli::Cli::parse();
    match commands::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error}");
            std::process::ExitCode::from(error.exit_code())
        }
    }
}
