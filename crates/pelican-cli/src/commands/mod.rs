//! One module per subcommand.

mod backend;
mod calibrate;
mod demo;
mod demo_models;
mod embodiment;
mod eval;
mod evaluator;
mod imagine;
mod improve;
mod lerobot_import;
mod rank;
mod report;
mod rollout;
mod serve;
mod sim;
mod train;
mod train_pixel;
mod worker;
mod world_model_data;

use crate::cli::{Cli, Command};
use crate::error::CliError;

pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Serve(args) => serve::run(args),
        Command::Worker(args) => worker::run(args),
        Command::Rank(args) => rank::run(args),
        Command::Calibrate(args) => calibrate::run(args),
        Command::Evaluator(command) => evaluator::run(command),
        Command::Train(command) => train::run(command),
        Command::Sim(command) => sim::run(command),
        Command::Lerobot(command) => lerobot_import::run(command),
        Command::Demo(args) => demo::run(args),
        Command::Imagine(args) => imagine::run(args),
        Command::Improve(args) => improve::run(args),
        Command::Fk(args) => embodiment::fk(args),
        Command::Project(args) => embodiment::project(args),
        Command::Render(args) => embodiment::render(args),
        Command::Rollout(args) => rollout::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Report(args) => report::run(args),
    }
}
