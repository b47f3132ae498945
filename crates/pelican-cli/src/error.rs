//! Errors of the command line and their exit codes.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Input { path: PathBuf, reason: String },
    #[error(transparent)]
    Invalid(#[from] pelican_engine::ValidationError),
    #[error(transparent)]
    Engine(#[from] pelican_engine::EngineError),
    #[error(transparent)]
    Stats(#[from] pelican_stats::StatsError),
    /// A dataset folder is missing or does not follow its format.
    #[error(transparent)]
    Data(#[from] pelican_data::DataError),
    /// A LeRobot dataset, its mapping or its robot does not fit pelican's data.
    #[error(transparent)]
    LeRobot(#[from] pelican_engine::lerobot::LeRobotImportError),
    #[error(transparent)]
    Server(#[from] pelican_server::ServerError),
    /// The run store named by --store cannot be used (unreachable, bad URL, newer schema).
    #[error(transparent)]
    Store(#[from] pelican_engine::run_store::StoreError),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error("model: {0}")]
    Model(String),
    #[error("authentication: {0}")]
    Auth(String),
    #[error("cannot start the async runtime: {0}")]
    Runtime(std::io::Error),
    #[error(transparent)]
    Report(#[from] pelican_report::ReportError),
    #[error("server: {0}")]
    Rpc(String),
    /// An evaluation run ended without finishing (failed, cancelled, interrupted).
    #[error(
        "run {run_id} ended {state}: {error}; its finished results are stored, resume it with \
         `pelican eval --resume {run_id}`"
    )]
    RunEnded {
        run_id: String,
        state: String,
        error: String,
    },
    /// An evaluation run finished and some of its gates failed: exit code 1.
    #[error("{failed} of {total} gates failed: {names} (see {report})")]
    GatesFailed {
        failed: usize,
        total: usize,
        names: String,
        report: PathBuf,
    },
}

impl CliError {
    pub fn exit_code(&self) -> u8 {
        if matches!(self, CliError::GatesFailed { .. }) {
            1
        } else {
            2
        }
    }
}
