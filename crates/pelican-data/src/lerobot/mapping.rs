//! The mapping file of a LeRobot dataset (TOML, docs/lerobot.md, "Mapping file"): which
//! columns are the actions and the states, their element order and units, where each element
//! lands in the 28-d unified layout (docs/ARCHITECTURE.md, "Contracts"), which video key is
//! which camera, where the instruction and the success label come from.
//!
//! This crate sits below `pelican-embodiment`, so it knows the layout only by its slot names
//! (`left.arm[0]` .. `left.arm[6]`, `left.gripper`, `left.hand[0]` .. `left.hand[5]`, the same
//! for `right`); the robot (`robot`, a registry name, or `urdf`, a URDF whose joints the
//! mapping's `actions` name) is resolved by the layer that has the registry and the URDF
//! parser (`pelican-engine`'s `lerobot::robot`). Everything a dataset alone can refute is checked here,
//! by [`Mapping::check`], before any episode is read: each error names the mapping field, the
//! column and the shape expected.

use std::path::{Path, PathBuf};

use image::RgbImage;
use serde::{Deserialize, Serialize};

use super::dataset::{Episode, LeRobotDataset, ReadOptions};
use super::error::{LeRobotError, Result, io};
use crate::episodes::UNIFIED_DIM;

/// Width of one side of the unified layout.
const SIDE_DIM: usize = 14;

/// The unified slot named `name` (`left.arm[3]`, `right.gripper`, `left.hand[5]`).
pub fn slot_index(name: &str) -> Option<usize> {
    let (side, part) = name.split_once('.')?;
    let base = match side {
        "left" => 0,
        "right" => SIDE_DIM,
        _ => return None,
    };
    if part == "gripper" {
        return Some(base + 7);
    }
    let (kind, rest) = part.split_once('[')?;
    let i: usize = rest.strip_suffix(']')?.parse().ok()?;
    match kind {
        "arm" if i < 7 => Some(base + i),
        "hand" if i < 6 => Some(base + 8 + i),
        _ => None,
    }
}

/// Name of unified slot `i` (the inverse of [`slot_index`]).
pub fn slot_name(i: usize) -> String {
    let side = if i < SIDE_DIM { "left" } else { "right" };
    match i % SIDE_DIM {
        k @ 0..7 => format!("{side}.arm[{k}]"),
        7 => format!("{side}.gripper"),
        k => format!("{side}.hand[{}]", k - 8),
    }
}

/// Units of the joint elements of a column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    /// Radians (metres for prismatic joints): taken as they are.
    #[default]
    Rad,
    /// Degrees: multiplied by pi/180.
    Deg,
}

/// The gripper element of a column and its native values when closed and open; the unified
/// gripper slot holds the normalised opening (0 closed, 1 open).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperMap {
    /// Native value when closed.
    pub closed: f64,
    /// Native value when fully open.
    pub open: f64,
}

/// One column (actions or states) and where its elements go.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ColumnMap {
    /// The feature (`action`, `observation.state`).
    pub column: String,
    /// Element names in column order; checked against the feature's `names` when it has them.
    pub joints: Vec<String>,
    /// Unified slot of each element, or `""` for an element pelican does not use.
    pub slots: Vec<String>,
    /// Units of the joint elements.
    #[serde(default)]
    pub units: Units,
    /// How the element mapped to a gripper slot converts to the opening.
    #[serde(default)]
    pub gripper: Option<GripperMap>,
}

/// A camera: a registry camera of the robot, or intrinsics and extrinsics given here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraMap {
    /// The video key (`observation.images.front`).
    pub key: String,
    /// Registry camera name of the robot.
    #[serde(default)]
    pub camera: Option<String>,
    /// `[fx, fy, cx, cy]` at the video's size, when not a registry camera.
    #[serde(default)]
    pub intrinsics: Option<[f64; 4]>,
    /// Row-major 4x4 reference-to-camera transform (OpenCV convention), with `intrinsics`.
    #[serde(default)]
    pub extrinsics: Option<Vec<f64>>,
}

/// Where the instruction comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "lowercase", deny_unknown_fields)]
pub enum InstructionMap {
    /// The episode's (first) task.
    Task,
    /// One text for every episode.
    Text {
        /// The instruction.
        text: String,
    },
}

/// How a success column reduces to one label per episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Reduce {
    /// The value at the last frame.
    #[default]
    Last,
    /// Any frame non-zero.
    Any,
}

/// Where success labels come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "lowercase", deny_unknown_fields)]
pub enum SuccessMap {
    /// A per-frame column (`next.success`), reduced per episode.
    Column {
        /// The feature.
        column: String,
        /// Last frame or any frame.
        #[serde(default)]
        reduce: Reduce,
    },
    /// A field of the episodes metadata (a `success` key or column).
    Episode {
        /// Its name.
        field: String,
    },
    /// No labels.
    None,
}

/// The mapping file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mapping {
    /// Registry robot name.
    #[serde(default)]
    pub robot: Option<String>,
    /// A URDF shipped with the dataset (relative to the mapping file), instead of `robot`.
    #[serde(default)]
    pub urdf: Option<PathBuf>,
    /// The actions.
    pub actions: ColumnMap,
    /// The states, if the dataset records them.
    #[serde(default)]
    pub states: Option<ColumnMap>,
    /// The cameras, first = the model's camera.
    #[serde(default)]
    pub cameras: Vec<CameraMap>,
    /// The instruction source (default: the episode's task).
    #[serde(default = "default_instruction")]
    pub instruction: InstructionMap,
    /// The success labels (default: none).
    #[serde(default = "default_success")]
    pub success: SuccessMap,
}

fn default_instruction() -> InstructionMap {
    InstructionMap::Task
}

fn default_success() -> SuccessMap {
    SuccessMap::None
}

/// One episode in pelican's terms.
#[derive(Debug, Clone)]
pub struct MappedEpisode {
    /// `episode_index` in the dataset.
    pub episode: u64,
    /// Actions, unified 28-d, one row per frame.
    pub actions: Vec<[f64; UNIFIED_DIM]>,
    /// States, unified 28-d, if mapped.
    pub states: Option<Vec<[f64; UNIFIED_DIM]>>,
    /// Frames per mapped camera (in the order of `cameras`).
    pub frames: Vec<Vec<RgbImage>>,
    /// The instruction.
    pub instruction: String,
    /// The success label, if the mapping has a source.
    pub success: Option<bool>,
}

impl Mapping {
    /// Reads and parses a mapping file (without a dataset to check it against).
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(io(path))?;
        let mut mapping: Mapping = toml::from_str(&text).map_err(|e| LeRobotError::Mapping {
            path: path.to_path_buf(),
            field: "(file)".to_string(),
            reason: e.to_string(),
        })?;
        if let Some(urdf) = &mapping.urdf
            && urdf.is_relative()
        {
            mapping.urdf = Some(path.parent().unwrap_or(Path::new(".")).join(urdf));
        }
        Ok(mapping)
    }

    /// Checks the mapping against `dataset` (columns, shapes, names, slots, cameras,
    /// success source); `path` is the mapping file, for the errors.
    pub fn check(&self, path: &Path, dataset: &LeRobotDataset) -> Result<()> {
        let err = |field: &str, reason: String| LeRobotError::Mapping {
            path: path.to_path_buf(),
            field: field.to_string(),
            reason,
        };
        if self.robot.is_none() == self.urdf.is_none() {
            return Err(err(
                "robot",
                "give exactly one of `robot` (a registry name) and `urdf`".into(),
            ));
        }
        let mut used = [false; UNIFIED_DIM];
        let columns = std::iter::once(("actions", &self.actions))
            .chain(self.states.as_ref().map(|s| ("states", s)));
        for (field, map) in columns {
            let feature = dataset.info().features.get(&map.column).ok_or_else(|| {
                err(
                    &format!("{field}.column"),
                    format!(
                        "the dataset has no column `{}` (features: {})",
                        map.column,
                        dataset
                            .info()
                            .features
                            .keys()
                            .cloned()
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })?;
            let n = map.joints.len();
            if feature.shape != [n] {
                return Err(err(
                    &format!("{field}.joints"),
                    format!(
                        "column `{}` has shape {:?} in meta/info.json; the mapping lists {n} joints (expected shape [{n}])",
                        map.column, feature.shape
                    ),
                ));
            }
            if map.slots.len() != n {
                return Err(err(
                    &format!("{field}.slots"),
                    format!(
                        "{} slots for the {n} joints of column `{}` (expected {n})",
                        map.slots.len(),
                        map.column
                    ),
                ));
            }
            if let Some(names) = feature.name_list()
                && names != map.joints
            {
                return Err(err(
                    &format!("{field}.joints"),
                    format!(
                        "column `{}` names its elements {names:?}, the mapping {:?}",
                        map.column, map.joints
                    ),
                ));
            }
            let mut own = [false; UNIFIED_DIM];
            for (joint, slot) in map.joints.iter().zip(&map.slots) {
                if slot.is_empty() {
                    continue;
                }
                let i = slot_index(slot).ok_or_else(|| {
                    err(
                        &format!("{field}.slots"),
                        format!("`{slot}` (for `{joint}`) is not a unified slot (left.arm[0..7], left.gripper, left.hand[0..6], right.*)"),
                    )
                })?;
                if own[i] {
                    return Err(err(
                        &format!("{field}.slots"),
                        format!("slot `{slot}` given twice in column `{}`", map.column),
                    ));
                }
                own[i] = true;
                if i % SIDE_DIM == 7 && map.gripper.is_none() {
                    return Err(err(
                        &format!("{field}.gripper"),
                        format!(
                            "`{joint}` maps to `{slot}`: give `gripper = {{ closed = .., open = .. }}` (native values)"
                        ),
                    ));
                }
            }
            if let Some(g) = &map.gripper
                && !(g.closed.is_finite() && g.open.is_finite() && g.closed != g.open)
            {
                return Err(err(
                    &format!("{field}.gripper"),
                    format!(
                        "closed {} and open {} must be finite and differ",
                        g.closed, g.open
                    ),
                ));
            }
            if field == "actions" {
                used = own;
            }
        }
        if !used.iter().any(|&u| u) {
            return Err(err(
                "actions.slots",
                "no element of the actions maps to a unified slot".into(),
            ));
        }
        let videos = dataset.info().video_keys();
        for (i, cam) in self.cameras.iter().enumerate() {
            if !videos.contains(&cam.key) {
                return Err(err(
                    &format!("cameras[{i}].key"),
                    format!(
                        "`{}` is not a video of the dataset (videos: {})",
                        cam.key,
                        videos.join(", ")
                    ),
                ));
            }
            match (&cam.camera, &cam.intrinsics, &cam.extrinsics) {
                (Some(_), None, None) => {}
                (None, Some(k), Some(t)) => {
                    if t.len() != 16 || !t.iter().chain(k).all(|v| v.is_finite()) {
                        return Err(err(
                            &format!("cameras[{i}].extrinsics"),
                            format!(
                                "expected 16 finite numbers (row-major 4x4), got {}",
                                t.len()
                            ),
                        ));
                    }
                }
                _ => {
                    return Err(err(
                        &format!("cameras[{i}]"),
                        "give `camera` (a registry camera) or both `intrinsics` and `extrinsics`"
                            .into(),
                    ));
                }
            }
        }
        match &self.success {
            SuccessMap::Column { column, .. } => {
                let f = dataset.info().features.get(column).ok_or_else(|| {
                    err(
                        "success.column",
                        format!("the dataset has no column `{column}`"),
                    )
                })?;
                if f.width() != 1 {
                    return Err(err(
                        "success.column",
                        format!(
                            "column `{column}` has shape {:?}, expected shape [1]",
                            f.shape
                        ),
                    ));
                }
            }
            SuccessMap::Episode { field } => {
                if let Some(e) = dataset
                    .episodes()
                    .iter()
                    .find(|e| !e.fields.contains_key(field))
                {
                    return Err(err(
                        "success.field",
                        format!("episode {} has no field `{field}` in its metadata", e.index),
                    ));
                }
            }
            SuccessMap::None => {}
        }
        Ok(())
    }

    /// What to read of each episode: the mapped columns (finite-checked) and cameras.
    pub fn read_options(&self, size: Option<(u32, u32)>, tolerance_s: f64) -> ReadOptions {
        let mut columns = vec![self.actions.column.clone()];
        let mut finite = vec![self.actions.column.clone()];
        if let Some(s) = &self.states {
            columns.push(s.column.clone());
            finite.push(s.column.clone());
        }
        if let SuccessMap::Column { column, .. } = &self.success {
            columns.push(column.clone());
        }
        columns.dedup();
        ReadOptions {
            columns: Some(columns),
            finite,
            cameras: self.cameras.iter().map(|c| c.key.clone()).collect(),
            size,
            tolerance_s,
        }
    }

    /// Reads episode `i` of `dataset` and maps it (call [`Self::check`] first).
    pub fn read_episode(
        &self,
        dataset: &LeRobotDataset,
        i: usize,
        size: Option<(u32, u32)>,
        tolerance_s: f64,
    ) -> Result<MappedEpisode> {
        let episode = dataset.read_episode(i, &self.read_options(size, tolerance_s))?;
        self.map(dataset, episode)
    }

    /// Maps an episode read with [`Self::read_options`].
    pub fn map(&self, dataset: &LeRobotDataset, mut episode: Episode) -> Result<MappedEpisode> {
        let actions = map_column(&self.actions, &episode)?;
        let states = self
            .states
            .as_ref()
            .map(|s| map_column(s, &episode))
            .transpose()?;
        let instruction = match &self.instruction {
            InstructionMap::Text { text } => text.clone(),
            InstructionMap::Task => episode
                .task_index
                .first()
                .and_then(|t| dataset.tasks().get(t))
                .cloned()
                .or_else(|| episode.meta.tasks.first().cloned())
                .ok_or_else(|| LeRobotError::Episode {
                    path: episode.meta.data_path.clone(),
                    episode: episode.meta.index,
                    reason: "no task to take the instruction from".to_string(),
                })?,
        };
        let success = match &self.success {
            SuccessMap::None => None,
            SuccessMap::Column { column, reduce } => {
                let values = &episode.columns[column].values;
                Some(match reduce {
                    Reduce::Last => values.last().is_some_and(|&v| v != 0.0),
                    Reduce::Any => values.iter().any(|&v| v != 0.0),
                })
            }
            SuccessMap::Episode { field } => episode.meta.fields.get(field).map(|&v| v != 0.0),
        };
        let frames = self
            .cameras
            .iter()
            .map(|c| episode.frames.remove(&c.key).unwrap_or_default())
            .collect();
        Ok(MappedEpisode {
            episode: episode.meta.index,
            actions,
            states,
            frames,
            instruction,
            success,
        })
    }
}

/// One column's rows in the unified layout; unmapped slots stay 0.
fn map_column(map: &ColumnMap, episode: &Episode) -> Result<Vec<[f64; UNIFIED_DIM]>> {
    let column = &episode.columns[&map.column];
    let slots: Vec<Option<usize>> = map.slots.iter().map(|s| slot_index(s)).collect();
    let scale = match map.units {
        Units::Rad => 1.0,
        Units::Deg => std::f64::consts::PI / 180.0,
    };
    let mut out = Vec::with_capacity(column.frames());
    for f in 0..column.frames() {
        let mut row = [0.0; UNIFIED_DIM];
        for (e, (&v, slot)) in column.row(f).iter().zip(&slots).enumerate() {
            let Some(i) = *slot else { continue };
            row[i] = if i % SIDE_DIM == 7 {
                let g = map
                    .gripper
                    .as_ref()
                    .expect("checked: a gripper slot has a gripper map");
                let opening = (v - g.closed) / (g.open - g.closed);
                if !(-1e-6..=1.0 + 1e-6).contains(&opening) {
                    return Err(LeRobotError::Column {
                        path: episode.meta.data_path.clone(),
                        episode: episode.meta.index,
                        column: map.column.clone(),
                        reason: format!(
                            "frame {f}, element {e} (`{}`): gripper value {v} is outside [closed {}, open {}] of the mapping",
                            map.joints[e], g.closed, g.open
                        ),
                    });
                }
                // within 1e-6 of the range: float noise of the conversion, not data
                opening.clamp(0.0, 1.0)
            } else {
                v * scale
            };
        }
        out.push(row);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slot_names_and_indices_are_inverse() {
        for i in 0..UNIFIED_DIM {
            assert_eq!(slot_index(&slot_name(i)), Some(i), "{}", slot_name(i));
        }
        assert_eq!(slot_name(0), "left.arm[0]");
        assert_eq!(slot_name(7), "left.gripper");
        assert_eq!(slot_name(13), "left.hand[5]");
        assert_eq!(slot_name(14), "right.arm[0]");
        for bad in [
            "left.arm[7]",
            "left.hand[6]",
            "middle.gripper",
            "left.arm",
            "left.arm[x]",
            "",
        ] {
            assert_eq!(slot_index(bad), None, "{bad}");
        }
    }
}
