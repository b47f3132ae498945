//! The one error type of the evaluator layer.

use std::path::{Path, PathBuf};

/// Everything that can go wrong while loading or running the evaluator.
#[derive(Debug, thiserror::Error)]
pub enum EvaluatorError {
    /// A configuration file has a missing or unsupported field.
    #[error("invalid config field `{field}`: {reason}")]
    Config { field: String, reason: String },
    /// A file could not be read or written.
    #[error("cannot access {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A weight is missing or has the wrong shape.
    #[error("weight `{name}`: {reason}")]
    Weight { name: String, reason: String },
    /// A LoRA adapter does not fit the model it is applied to.
    #[error("LoRA adapter refused: {0}")]
    Adapter(String),
    /// A request (inputs, frames, overrides) breaks a limit.
    #[error("invalid input `{field}`: {reason}")]
    Input { field: String, reason: String },
    /// The tokenizer or chat template failed.
    #[error("tokenizer / template: {0}")]
    Tokenizer(String),
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

impl EvaluatorError {
    /// Shorthand for [`EvaluatorError::Input`].
    pub fn input(field: &str, reason: impl Into<String>) -> Self {
        Self::Input {
            field: field.to_string(),
            reason: reason.into(),
        }
    }

    /// Shorthand for [`EvaluatorError::Weight`].
    pub fn weight(name: &str, reason: impl Into<String>) -> Self {
        Self::Weight {
            name: name.to_string(),
            reason: reason.into(),
        }
    }
}

/// Reads a whole text file, naming it in the error.
pub(crate) fn read_text(path: &Path) -> Result<String, EvaluatorError> {
    std::fs::read_to_string(path).map_err(|e| EvaluatorError::Io {
        path: path.to_path_buf(),
        source: e,
    })
}
