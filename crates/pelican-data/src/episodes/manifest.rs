//! `manifest.json` of an episode dataset: what the folder holds, for whom it was rendered.

use std::io::Write;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{FORMAT, MANIFEST_FILE};
use crate::checklist::Checklist;
use crate::error::{Result, format_error, io_error};

/// The task block of the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ManifestTask {
    /// Task name.
    #[serde(default)]
    pub name: String,
    /// Instruction.
    pub instruction: String,
    /// Success criteria and failure modes.
    #[serde(default)]
    pub checklist: Checklist,
}

/// `manifest.json`. Keys a reader depends on are required; the generator's bookkeeping is
/// optional so that hand-made and derived datasets load, and unknown keys are kept in
/// [`Manifest::extra`] so that a newer writer's additions survive a read-modify-write.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// The task.
    pub task: ManifestTask,
    /// Registry robot (empty in a dataset of videos only, such as the evaluator's).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub robot: String,
    /// Registry camera name (empty where `robot` is).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub camera: String,
    /// The camera actually rendered through (a `pelican_embodiment::CameraSpec` object,
    /// intrinsics scaled to width x height), kept as JSON because this crate sits below the
    /// embodiment layer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_spec: Option<serde_json::Value>,
    /// Frame width (px).
    pub width: u32,
    /// Frame height (px).
    pub height: u32,
    /// Frames per episode (17).
    pub frames: usize,
    /// Nominal frame rate.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    /// Seed split (`train`, `validation`, `test`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub split: Option<String>,
    /// Seed range [start, end) of the episodes, in episode order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds: Option<[u64; 2]>,
    /// Policy names, indexed by the `policy` tensor.
    #[serde(default)]
    pub policies: Vec<String>,
    /// Number of episodes.
    pub episodes: usize,
    /// Number of successful episodes.
    #[serde(default)]
    pub successes: usize,
    /// What wrote the folder, e.g. `pelican-sim <version>`.
    #[serde(default)]
    pub generator: String,
    /// Keys this version does not know.
    #[serde(flatten)]
    pub extra: serde_json::Map<String, serde_json::Value>,
}

/// Reads `dir/manifest.json` and checks its format tag.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&path).map_err(io_error(&path))?;
    let manifest: Manifest =
        serde_json::from_str(&text).map_err(|e| format_error(&path, e.to_string()))?;
    if manifest.format != FORMAT {
        return Err(format_error(
            &path,
            format!("format must be \"{FORMAT}\", got \"{}\"", manifest.format),
        ));
    }
    Ok(manifest)
}

/// Writes `dir/manifest.json` (pretty, newline-terminated, synced): the last file a writer
/// writes, so that a folder with a manifest is complete.
pub fn write_manifest(dir: &Path, manifest: &Manifest) -> Result<()> {
    let path = dir.join(MANIFEST_FILE);
    let text =
        serde_json::to_string_pretty(manifest).map_err(|e| format_error(&path, e.to_string()))?;
    let mut f = std::fs::File::create(&path).map_err(io_error(&path))?;
    f.write_all(text.as_bytes())
        .and_then(|()| f.write_all(b"\n"))
        .and_then(|()| f.sync_all())
        .map_err(io_error(&path))
}
