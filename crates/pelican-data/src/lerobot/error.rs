//! [`LeRobotError`]: why a LeRobot dataset could not be read, mapped or written. Every variant
//! names the file, and where there is one the episode and the field (feature or column), so a
//! bad dataset can be found and mended without a debugger (docs/lerobot.md, "Bad data").

use std::path::PathBuf;

/// Why a LeRobot dataset was refused.
#[derive(Debug, thiserror::Error)]
pub enum LeRobotError {
    /// The file system refused (a missing file lands here, with its path).
    #[error("cannot access {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// `meta/info.json` names a codebase version this reader does not know.
    #[error("{path}: codebase_version {found:?} is not one this reader knows (v2.0, v2.1, v3.0)")]
    UnknownVersion { path: PathBuf, found: String },
    /// A JSON, JSON-lines or TOML file does not parse or lacks a key.
    #[error("{path}: {reason}")]
    Meta { path: PathBuf, reason: String },
    /// A parquet file cannot be read or written (truncated, not parquet, unsupported
    /// compression); `episode` is the one being read, where there is one.
    #[error("{path}: {}not a readable parquet file: {reason}", episode_label(.episode))]
    Parquet {
        path: PathBuf,
        episode: Option<u64>,
        reason: String,
    },
    /// A column is missing or its values do not have the shape `meta/info.json` gives.
    #[error("{path}: episode {episode}, column `{column}`: {reason}")]
    Column {
        path: PathBuf,
        episode: u64,
        column: String,
        reason: String,
    },
    /// A value is not finite (NaN or infinite) where the model needs a number.
    #[error(
        "{path}: episode {episode}, column `{column}`, frame {frame}, element {element}: value {value} is not finite"
    )]
    NotFinite {
        path: PathBuf,
        episode: u64,
        column: String,
        frame: usize,
        element: usize,
        value: f64,
    },
    /// The rows of an episode disagree with its entry in the episodes metadata.
    #[error("{path}: episode {episode}: {reason}")]
    Episode {
        path: PathBuf,
        episode: u64,
        reason: String,
    },
    /// A camera video cannot be opened or decoded, or lacks frames its episode needs.
    #[error("{path}: episode {episode}, video `{key}`: {reason}")]
    Video {
        path: PathBuf,
        episode: u64,
        key: String,
        reason: String,
    },
    /// The mapping file does not fit the dataset (names the column and the expected shape).
    #[error("{path}: mapping `{field}`: {reason}")]
    Mapping {
        path: PathBuf,
        field: String,
        reason: String,
    },
    /// The caller asked for something the format cannot hold (export).
    #[error("`{field}`: {reason}")]
    Invalid { field: String, reason: String },
}

fn episode_label(episode: &Option<u64>) -> String {
    episode
        .map(|e| format!("episode {e}: "))
        .unwrap_or_default()
}

/// Result of the LeRobot module.
pub type Result<T, E = LeRobotError> = std::result::Result<T, E>;

pub(crate) fn io(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> LeRobotError + '_ {
    move |source| LeRobotError::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub(crate) fn meta(path: &std::path::Path, reason: impl Into<String>) -> LeRobotError {
    LeRobotError::Meta {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}
