//! `manifest.json`: what produced a report, so a number in it can be traced back to the exact
//! suite, checkpoints, seeds and settings, and so a copy of the report can be checked against
//! the SHA-256 of every file.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The suite a report evaluates.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SuiteEntry {
    pub name: String,
    /// Lowercase hex SHA-256 of the suite's canonical text.
    pub sha256: String,
}

/// One checkpoint the numbers depend on.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelEntry {
    /// "world_model", "tokenizer" or "evaluator".
    pub component: String,
    pub name: String,
    /// The checkpoint's version: SHA-256 over (relative path, length, bytes) of every file of
    /// its folders, in path order (`pelican_engine::model_version::ModelVersion`).
    pub sha256: String,
    /// The checkpoint's folders, relative to the models folder the manifest's settings name
    /// (`models_dir`); empty when the report did not load the models itself.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub folders: Vec<String>,
    /// Every file of those folders with its own SHA-256, paths relative to the models folder.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub files: Vec<FileEntry>,
}

/// One file [`crate::write_report`] wrote.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    /// Relative to the report folder, `/`-separated.
    pub path: String,
    pub bytes: u64,
    pub sha256: String,
}

/// Provenance of a report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// `pelican` version that wrote the report.
    pub pelican_version: String,
    /// When the report was written, ISO 8601 UTC.
    pub generated_at: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub suite: Option<SuiteEntry>,
    pub models: Vec<ModelEntry>,
    /// Named seeds (e.g. "suite", "bootstrap").
    pub seeds: BTreeMap<String, u64>,
    /// Other settings the numbers depend on (lambda, tau_succ, conditions, ...).
    pub settings: BTreeMap<String, serde_json::Value>,
    /// Filled by [`crate::write_report`]: every other file of the report with its hash.
    #[serde(default)]
    pub files: Vec<FileEntry>,
}

impl Manifest {
    /// A manifest stamped with this crate's version (the workspace version, which every
    /// pelican crate shares) and the current time.
    pub fn now() -> Self {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs() as i64)
            .unwrap_or(0);
        Self {
            pelican_version: env!("CARGO_PKG_VERSION").to_string(),
            generated_at: crate::format::utc_timestamp(now),
            ..Self::default()
        }
    }
}
