//! Command-line definition.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

#[derive(Debug, Parser)]
#[command(
    name = "pelican",
    version,
    about = "Imagination-based action selection and policy evaluation for robot learning"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Serve the gRPC API (pelican.v1) until SIGINT or SIGTERM.
    Serve(ServeArgs),
    /// Ranking statistics between estimated and reference success rates of policies.
    Rank(RankArgs),
    /// Calibration of success scores against binary labels.
    Calibrate(CalibrateArgs),
}

#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:50051", env = "PELICAN_ADDR")]
    pub addr: SocketAddr,
    /// Address of the Prometheus metrics endpoint (HTTP); omitted = no metrics endpoint.
    #[arg(long, env = "PELICAN_METRICS_ADDR")]
    pub metrics_addr: Option<SocketAddr>,
    /// Largest gRPC message accepted or sent, in bytes.
    #[arg(long, default_value_t = pelican_server::config::DEFAULT_MAX_MESSAGE_BYTES)]
    pub max_message_bytes: usize,
    /// Log format on stderr.
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    Text,
    Json,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OutputFormat {
    Json,
    Table,
}

#[derive(Debug, clap::Args)]
pub struct RankArgs {
    /// Estimated success rates: a JSON array in policy order, or
    /// {"policies":[{"name":..,"success_rate":..}]}.
    #[arg(long)]
    pub estimate: PathBuf,
    /// Reference success rates, same shapes as --estimate.
    #[arg(long)]
    pub reference: PathBuf,
    /// Per-condition outcomes for paired-bootstrap intervals: a JSON array (policies) of arrays
    /// (conditions) of estimated outcomes in [0, 1], or {"estimate":[[..]],"reference":[[..]]}.
    #[arg(long)]
    pub outcomes: Option<PathBuf>,
    /// Bootstrap resamples.
    #[arg(long, default_value_t = 2000)]
    pub resamples: u32,
    /// Confidence level of the intervals.
    #[arg(long, default_value_t = 0.95)]
    pub confidence: f64,
    /// Bootstrap seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = OutputFormat::Table)]
    pub format: OutputFormat,
}

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Binary labels: a JSON array of true/false or 0/1.
    #[arg(long)]
    pub labels: PathBuf,
    /// Scores in [0, 1] (e.g. the evaluator's q): a JSON array, same length as --labels.
    #[arg(long)]
    pub scores: PathBuf,
    /// Decision threshold for accuracy, balanced accuracy and F1.
    #[arg(long, default_value_t = 0.5)]
    pub threshold: f64,
    #[arg(long, value_enum, default_value_t = OutputFormat::Table)]
    pub format: OutputFormat,
}
