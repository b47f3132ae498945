//! `meta/info.json`: the codebase version, fps, features and the path templates of a LeRobot
//! dataset (docs/lerobot.md, "Layout"). Read first; everything else is found through it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::{LeRobotError, Result, io, meta};

/// Path of the info file inside a dataset folder.
pub const INFO_PATH: &str = "meta/info.json";

/// The on-disk layouts this reader knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// v2.0 and v2.1: one parquet and one MP4 per camera per episode, `meta/episodes.jsonl`,
    /// `meta/tasks.jsonl` (v2.0 and v2.1 differ only in their stats file, which is not read).
    V2,
    /// v3.0: many episodes per parquet and per MP4, boundaries in `meta/episodes/`,
    /// tasks in `meta/tasks.parquet`.
    V3,
}

impl Layout {
    /// The layout of a `codebase_version` string, if known.
    pub fn of(version: &str) -> Option<Self> {
        match version {
            "v2.0" | "v2.1" => Some(Layout::V2),
            "v3.0" => Some(Layout::V3),
            _ => None,
        }
    }
}

/// One entry of `features`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    /// `float32`, `float64`, `int64`, `bool`, `string`, `video`, `image`, ...
    pub dtype: String,
    /// Shape of one frame's value (`[7]`, `[1]`, `[H, W, 3]` for cameras).
    pub shape: Vec<usize>,
    /// Element names (a list, or for some datasets a map of lists), kept as written.
    #[serde(default)]
    pub names: serde_json::Value,
    /// Video details (`video.codec`, `video.fps`, ...), where LeRobot wrote them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<serde_json::Value>,
}

impl Feature {
    /// Elements per frame (the product of the shape).
    pub fn width(&self) -> usize {
        self.shape.iter().product()
    }

    /// A camera stored as MP4 files.
    pub fn is_video(&self) -> bool {
        self.dtype == "video"
    }

    /// The element names when they are a plain list of strings.
    pub fn name_list(&self) -> Option<Vec<String>> {
        let list = self.names.as_array()?;
        list.iter()
            .map(|v| v.as_str().map(str::to_string))
            .collect()
    }
}

/// `meta/info.json`. Keys this reader does not use are kept in `extra`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    /// `v2.0`, `v2.1` or `v3.0`.
    pub codebase_version: String,
    /// Robot type as the recorder named it.
    #[serde(default)]
    pub robot_type: Option<String>,
    /// Episodes in the dataset.
    pub total_episodes: u64,
    /// Frames (rows) in the dataset.
    pub total_frames: u64,
    /// Distinct tasks.
    #[serde(default)]
    pub total_tasks: u64,
    /// Files per chunk folder.
    pub chunks_size: u64,
    /// Frames per second of rows and videos.
    pub fps: f64,
    /// Template of the data parquet paths.
    pub data_path: String,
    /// Template of the video paths (absent or null without cameras).
    #[serde(default)]
    pub video_path: Option<String>,
    /// Every column and camera.
    pub features: BTreeMap<String, Feature>,
    /// Everything else (`splits`, `total_chunks`, sizes, ...).
    #[serde(flatten)]
    pub extra: BTreeMap<String, serde_json::Value>,
}

impl Info {
    /// Reads `dir/meta/info.json`, refusing an unknown codebase version.
    pub fn read(dir: &Path) -> Result<(Self, Layout)> {
        let path = dir.join(INFO_PATH);
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| meta(&path, e.to_string()))?;
        let version = value
            .get("codebase_version")
            .and_then(|v| v.as_str())
            .ok_or_else(|| meta(&path, "no `codebase_version` string"))?
            .to_string();
        let layout = Layout::of(&version).ok_or_else(|| LeRobotError::UnknownVersion {
            path: path.clone(),
            found: version,
        })?;
        let info: Info = serde_json::from_value(value).map_err(|e| meta(&path, e.to_string()))?;
        if !(info.fps.is_finite() && info.fps > 0.0) {
            return Err(meta(&path, format!("`fps` {} must be > 0", info.fps)));
        }
        Ok((info, layout))
    }

    /// Names of the camera features stored as videos, sorted.
    pub fn video_keys(&self) -> Vec<String> {
        self.features
            .iter()
            .filter(|(_, f)| f.is_video())
            .map(|(k, _)| k.clone())
            .collect()
    }

    /// The feature `key`, or an error naming it and the features there are.
    pub fn feature(&self, dir: &Path, key: &str) -> Result<&Feature> {
        self.features.get(key).ok_or_else(|| {
            meta(
                &dir.join(INFO_PATH),
                format!(
                    "no feature `{key}` (features: {})",
                    self.features.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            )
        })
    }
}

/// Fills a LeRobot path template (`data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`,
/// `videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4`): each
/// `{name}` or `{name:0Nd}` is replaced by the value given for `name`.
pub fn fill_template(
    template: &str,
    values: &[(&str, Value<'_>)],
) -> std::result::Result<String, String> {
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..]
            .find('}')
            .ok_or_else(|| format!("unclosed `{{` in template {template:?}"))?
            + open;
        let field = &rest[open + 1..close];
        let (name, spec) = field.split_once(':').unwrap_or((field, ""));
        let value = values
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v)
            .ok_or_else(|| format!("template {template:?} names `{name}`, which has no value"))?;
        match value {
            Value::Str(s) => out.push_str(s),
            Value::Int(i) => {
                let width = spec
                    .strip_prefix('0')
                    .and_then(|s| s.strip_suffix('d'))
                    .map(|w| w.parse::<usize>())
                    .transpose()
                    .map_err(|_| format!("template {template:?}: format `{spec}` is not `0Nd`"))?;
                match width {
                    Some(w) => out.push_str(&format!("{i:0w$}")),
                    None if spec.is_empty() || spec == "d" => out.push_str(&i.to_string()),
                    None => {
                        return Err(format!(
                            "template {template:?}: format `{spec}` is not `0Nd`"
                        ));
                    }
                }
            }
        }
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// A value for [`fill_template`].
#[derive(Debug, Clone, Copy)]
pub enum Value<'a> {
    /// A string (`video_key`).
    Str(&'a str),
    /// An integer (`chunk_index`, `episode_index`, ...).
    Int(u64),
}

/// `dir` joined with a filled template, or an error naming the info file.
pub(crate) fn template_path(
    dir: &Path,
    template: &str,
    values: &[(&str, Value<'_>)],
) -> Result<PathBuf> {
    let rel = fill_template(template, values).map_err(|e| meta(&dir.join(INFO_PATH), e))?;
    Ok(dir.join(rel))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn templates_fill_as_python_format_does() {
        let v3 = fill_template(
            "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            &[
                ("video_key", Value::Str("observation.images.front")),
                ("chunk_index", Value::Int(2)),
                ("file_index", Value::Int(17)),
            ],
        )
        .unwrap();
        assert_eq!(v3, "videos/observation.images.front/chunk-002/file-017.mp4");
        let v2 = fill_template(
            "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            &[
                ("episode_chunk", Value::Int(0)),
                ("episode_index", Value::Int(1234)),
            ],
        )
        .unwrap();
        assert_eq!(v2, "data/chunk-000/episode_001234.parquet");
        let err = fill_template("a/{missing}.mp4", &[]).unwrap_err();
        assert!(err.contains("`missing`"), "{err}");
    }

    #[test]
    fn only_known_versions_have_a_layout() {
        assert_eq!(Layout::of("v3.0"), Some(Layout::V3));
        assert_eq!(Layout::of("v2.1"), Some(Layout::V2));
        assert_eq!(Layout::of("v1.6"), None);
        assert_eq!(Layout::of("v4.0"), None);
    }
}
