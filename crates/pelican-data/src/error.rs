//! The crate's one error enum: every failure names the file it concerns.

use std::path::PathBuf;

/// Why a dataset could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The file system refused.
    #[error("cannot access {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The file is there but does not hold what the format says.
    #[error("{path}: {reason}")]
    Format { path: PathBuf, reason: String },
    /// The caller asked for something the format cannot hold.
    #[error("`{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
    /// A LeRobot dataset was refused (file, episode and field named).
    #[error(transparent)]
    LeRobot(#[from] crate::lerobot::LeRobotError),
}

/// Result of this crate.
pub type Result<T, E = DataError> = std::result::Result<T, E>;

pub(crate) fn format_error(path: &std::path::Path, reason: impl Into<String>) -> DataError {
    DataError::Format {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

pub(crate) fn io_error(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn invalid(field: &'static str, reason: impl Into<String>) -> DataError {
    DataError::Invalid {
        field,
        reason: reason.into(),
    }
}
