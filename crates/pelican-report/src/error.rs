//! Failures to build or write a report.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file or folder could not be created, written or read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The input cannot be rendered (e.g. frame sizes that do not match); names the argument.
    #[error("`{argument}`: {reason}")]
    Input {
        argument: &'static str,
        reason: String,
    },
    /// Encoding a GIF or serialising JSON failed.
    #[error("cannot encode {path}: {reason}")]
    Encode { path: PathBuf, reason: String },
}

impl ReportError {
    pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Self + '_ {
        move |source| Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    pub(crate) fn input(argument: &'static str, reason: impl Into<String>) -> Self {
        Self::Input {
            argument,
            reason: reason.into(),
        }
    }
}
