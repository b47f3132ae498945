//! The error type of evaluator training.

use std::path::PathBuf;

use pelican_models::evaluator::EvaluatorError;

/// Everything that can go wrong while preparing data for, running or saving evaluator training.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The model, processor or heads refused something (shapes, config, tokenizer).
    #[error(transparent)]
    Evaluator(#[from] EvaluatorError),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A file or folder could not be read or written.
    #[error("cannot access {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The dataset layer refused a folder (missing, or not in the episode format).
    #[error(transparent)]
    Dataset(#[from] pelican_data::DataError),
    /// A dataset folder's contents do not suit evaluator training.
    #[error("dataset {path}: {reason}")]
    Data { path: PathBuf, reason: String },
    /// A training setting is out of range, or disagrees with the run being resumed.
    #[error("invalid training setting `{field}`: {reason}")]
    Config { field: String, reason: String },
    /// A checkpoint file is missing a tensor or is inconsistent with the others.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint { path: PathBuf, reason: String },
}

/// Result of evaluator training.
pub type Result<T, E = TrainError> = std::result::Result<T, E>;

pub(crate) fn config_err(field: &str, reason: impl Into<String>) -> TrainError {
    TrainError::Config {
        field: field.to_string(),
        reason: reason.into(),
    }
}

pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn data_err(path: &std::path::Path, reason: impl Into<String>) -> TrainError {
    TrainError::Data {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

pub(crate) fn ckpt_err(path: &std::path::Path, reason: impl Into<String>) -> TrainError {
    TrainError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}
