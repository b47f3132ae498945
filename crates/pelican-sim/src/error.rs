//! The one error type of the reference world. Every variant names the offending field (or
//! file) so that a bad command-line flag or a malformed chunk from the service is reported
//! precisely instead of panicking.

use std::path::PathBuf;

/// Errors of the reference world (tasks, execution, rendering, datasets).
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// An argument is out of range or malformed.
    #[error("`{field}`: {message}")]
    InvalidArgument {
        /// The argument or field.
        field: &'static str,
        /// What is wrong, with the limit that was broken.
        message: String,
    },
    /// A task name is not one of the built-in tasks.
    #[error("unknown task {name:?}; tasks: {known:?}")]
    UnknownTask {
        /// The requested name.
        name: String,
        /// The built-in task names.
        known: Vec<&'static str>,
    },
    /// A policy name is not one of the built-in policies.
    #[error("unknown policy {name:?}; policies: {known:?}")]
    UnknownPolicy {
        /// The requested name.
        name: String,
        /// The built-in policy names.
        known: Vec<String>,
    },
    /// The embodiment layer refused something (registry, kinematics, camera, action video).
    #[error(transparent)]
    Embodiment(#[from] pelican_embodiment::EmbodimentError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The dataset layer refused (a folder that already holds a dataset, a damaged file).
    #[error(transparent)]
    Dataset(#[from] pelican_data::DataError),
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, SimError>;

pub(crate) fn invalid(field: &'static str, message: impl Into<String>) -> SimError {
    SimError::InvalidArgument {
        field,
        message: message.into(),
    }
}
