//! The one error type of the world-model layer (DiT, tokenizers, training, rollout).

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum WorldModelError {
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
    #[error("invalid config `{field}`: {reason}")]
    Config { field: &'static str, reason: String },
    #[error("invalid input `{field}`: {reason}")]
    Input { field: &'static str, reason: String },
    #[error("i/o error at {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("malformed JSON in {path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("checkpoint {path}: {reason}")]
    Checkpoint { path: PathBuf, reason: String },
    #[error("rollout cancelled after {steps_done} denoising steps")]
    Cancelled { steps_done: usize },
    #[error("rollout deadline exceeded after {steps_done} denoising steps")]
    DeadlineExceeded { steps_done: usize },
}

pub type Result<T> = std::result::Result<T, WorldModelError>;

/// Shorthand for an input-validation error.
pub fn input_err(field: &'static str, reason: impl Into<String>) -> WorldModelError {
    WorldModelError::Input {
        field,
        reason: reason.into(),
    }
}

/// Shorthand for a config-validation error.
pub fn config_err(field: &'static str, reason: impl Into<String>) -> WorldModelError {
    WorldModelError::Config {
        field,
        reason: reason.into(),
    }
}
