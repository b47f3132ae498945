//! The robot registry (report Sec. 3.2): one folder per robot under `robots/`, each holding a
//! URDF and a `robot.toml` entry with the side(s), the Psi mapping (which URDF joints fill which
//! unified slots), the gripper opening range and the default cameras.
//!
//! ```toml
//! name = "franka_panda"
//! description = "..."
//! urdf = "robot.urdf"
//! [[sides]]
//! side = "left"
//! arm = ["panda_joint1", "..."]
//! hand = []
//! [sides.gripper]
//! joint = "panda_finger_joint1"
//! closed = 0.0
//! open = 0.04
//! [cameras.front]
//! fx = 525.0  # fy, cx, cy, width, height, T_cam = [16 row-major], distortion = [5]?
//! ```
//!
//! The slot mask is derived from the mapping; an optional `slot_mask = [28 x 0/1]` written in the
//! file for human readers is checked against it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::camera::{Camera, CameraSpec};
use crate::error::{EmbodimentError, Result, io_error};
use crate::layout::{SideSpec, UNIFIED_DIM, UnifiedMapping, slot_name};
use crate::urdf_model::{JointKind, KinematicModel};

/// File name of a registry entry inside a robot folder.
pub const ENTRY_FILE: &str = "robot.toml";

/// The `robots/` folder of this source tree (for tests, benches and development runs; an
/// installed service passes its own registry path).
pub fn bundled_robots_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../robots")
}

/// A `robot.toml` as written.
#[derive(Debug, Clone, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct RegistryEntry {
    /// Robot name (must equal the folder name).
    pub name: String,
    /// One-line description.
    pub description: String,
    /// URDF file, relative to the robot folder.
    pub urdf: String,
    /// Sides in use (one for single-arm robots, two for bimanual ones).
    pub sides: Vec<SideSpec>,
    /// Optional 28 flags (0 / 1) of the unified slots the robot uses, for readers of the file;
    /// when given it must equal the mask implied by `sides`.
    #[serde(default)]
    pub slot_mask: Option<Vec<u8>>,
    /// Default cameras by name.
    #[serde(default)]
    pub cameras: BTreeMap<String, CameraSpec>,
}

/// A loaded robot: entry, kinematic model, Psi and validated cameras.
#[derive(Debug, Clone)]
pub struct Robot {
    entry: RegistryEntry,
    urdf_path: PathBuf,
    model: KinematicModel,
    mapping: UnifiedMapping,
    cameras: BTreeMap<String, Camera>,
}

impl Robot {
    /// Loads one robot folder.
    pub fn load(folder: &Path) -> Result<Self> {
        let entry_path = folder.join(ENTRY_FILE);
        let text = std::fs::read_to_string(&entry_path).map_err(io_error(&entry_path))?;
        let entry: RegistryEntry =
            toml::from_str(&text).map_err(|e| EmbodimentError::Registry {
                robot: folder.display().to_string(),
                message: e.to_string(),
            })?;
        let urdf_path = folder.join(&entry.urdf);
        let model = KinematicModel::from_urdf_file(&urdf_path)?;
        Self::from_parts(entry, urdf_path, model)
    }

    /// Builds a robot from an entry and its model (validates the mapping and cameras).
    pub fn from_parts(
        entry: RegistryEntry,
        urdf_path: PathBuf,
        model: KinematicModel,
    ) -> Result<Self> {
        if entry.sides.is_empty() {
            return Err(EmbodimentError::Registry {
                robot: entry.name.clone(),
                message: "sides: at least one side is required".into(),
            });
        }
        let mapping = UnifiedMapping::new(&model, &entry.sides)?;
        if let Some(stated) = &entry.slot_mask {
            let derived = mapping.slot_mask();
            let mismatch = (stated.len() != UNIFIED_DIM)
                .then(|| format!("has {} entries, expected {UNIFIED_DIM}", stated.len()))
                .or_else(|| {
                    (0..UNIFIED_DIM)
                        .find(|&i| (stated[i] != 0) != derived[i])
                        .map(|i| {
                            format!(
                                "slot {i} ({}) says {} but the sides {} it",
                                slot_name(i),
                                stated[i],
                                if derived[i] { "use" } else { "do not use" }
                            )
                        })
                });
            if let Some(message) = mismatch {
                return Err(EmbodimentError::Registry {
                    robot: entry.name.clone(),
                    message: format!("slot_mask {message}"),
                });
            }
        }
        let mut cameras = BTreeMap::new();
        for (name, spec) in &entry.cameras {
            let camera = Camera::new(spec.clone()).map_err(|e| EmbodimentError::Registry {
                robot: entry.name.clone(),
                message: format!("cameras.{name}: {e}"),
            })?;
            cameras.insert(name.clone(), camera);
        }
        Ok(Self {
            entry,
            urdf_path,
            model,
            mapping,
            cameras,
        })
    }

    /// Registry name.
    pub fn name(&self) -> &str {
        &self.entry.name
    }

    /// The registry entry.
    pub fn entry(&self) -> &RegistryEntry {
        &self.entry
    }

    /// Path of the URDF.
    pub fn urdf_path(&self) -> &Path {
        &self.urdf_path
    }

    /// Kinematic model.
    pub fn model(&self) -> &KinematicModel {
        &self.model
    }

    /// Psi.
    pub fn mapping(&self) -> &UnifiedMapping {
        &self.mapping
    }

    /// Default cameras.
    pub fn cameras(&self) -> &BTreeMap<String, Camera> {
        &self.cameras
    }

    /// A default camera by name.
    pub fn camera(&self, name: &str) -> Result<&Camera> {
        self.cameras
            .get(name)
            .ok_or_else(|| EmbodimentError::InvalidArgument {
                field: "camera",
                message: format!(
                    "{} has no camera {name:?}; cameras: {:?}",
                    self.name(),
                    self.cameras.keys().collect::<Vec<_>>()
                ),
            })
    }

    /// What `pelican robots describe` prints.
    pub fn describe(&self) -> RobotDescription {
        let mask = self.mapping.slot_mask();
        let joints = self
            .model
            .actuated_joints()
            .zip(self.mapping.joint_slots())
            .map(|(j, &slot)| JointDescription {
                name: j.name.clone(),
                kind: j.kind,
                lower: j.limits.map(|l| l.0),
                upper: j.limits.map(|l| l.1),
                slot,
                slot_name: slot_name(slot),
            })
            .collect();
        let mimic_joints = self
            .model
            .joints()
            .iter()
            .filter(|j| j.mimic.is_some() && j.kind != JointKind::Fixed)
            .map(|j| j.name.clone())
            .collect();
        RobotDescription {
            name: self.entry.name.clone(),
            description: self.entry.description.clone(),
            urdf: self.urdf_path.display().to_string(),
            sides: self
                .entry
                .sides
                .iter()
                .map(|s| s.side.name().to_string())
                .collect(),
            joints,
            mimic_joints,
            slot_mask: mask.to_vec(),
            used_slots: (0..UNIFIED_DIM)
                .filter(|&i| mask[i])
                .map(slot_name)
                .collect(),
            links: self.model.link_names().to_vec(),
            cameras: self.cameras.keys().cloned().collect(),
        }
    }
}

/// One actuated joint in a description.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct JointDescription {
    /// URDF name.
    pub name: String,
    /// Joint kind.
    pub kind: JointKind,
    /// Lower limit (None for continuous joints).
    pub lower: Option<f64>,
    /// Upper limit (None for continuous joints).
    pub upper: Option<f64>,
    /// Unified slot it fills.
    pub slot: usize,
    /// Name of that slot.
    pub slot_name: String,
}

/// Registry query result for one robot.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RobotDescription {
    /// Registry name.
    pub name: String,
    /// Description.
    pub description: String,
    /// URDF path.
    pub urdf: String,
    /// Sides in use.
    pub sides: Vec<String>,
    /// Actuated joints in URDF joint order.
    pub joints: Vec<JointDescription>,
    /// Joints that follow a master joint.
    pub mimic_joints: Vec<String>,
    /// 28 flags: which unified slots the robot uses.
    pub slot_mask: Vec<bool>,
    /// Names of the used slots.
    pub used_slots: Vec<String>,
    /// All link names.
    pub links: Vec<String>,
    /// Default camera names.
    pub cameras: Vec<String>,
}

/// All robots of a registry folder, by name.
#[derive(Debug, Clone)]
pub struct Registry {
    robots: BTreeMap<String, Robot>,
}

impl Registry {
    /// Loads every sub-folder of `dir` that holds a `robot.toml`.
    pub fn load(dir: &Path) -> Result<Self> {
        let mut robots = BTreeMap::new();
        let entries = std::fs::read_dir(dir).map_err(io_error(dir))?;
        let mut folders = Vec::new();
        for entry in entries {
            let path = entry.map_err(io_error(dir))?.path();
            if path.join(ENTRY_FILE).is_file() {
                folders.push(path);
            }
        }
        folders.sort();
        for folder in folders {
            let robot = Robot::load(&folder)?;
            let folder_name = folder
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default();
            if robot.name() != folder_name {
                return Err(EmbodimentError::Registry {
                    robot: folder.display().to_string(),
                    message: format!("name {:?} must equal the folder name", robot.name()),
                });
            }
            robots.insert(robot.name().to_string(), robot);
        }
        if robots.is_empty() {
            return Err(EmbodimentError::Registry {
                robot: dir.display().to_string(),
                message: format!("no robot folders with {ENTRY_FILE}"),
            });
        }
        Ok(Self { robots })
    }

    /// Robot names, sorted.
    pub fn names(&self) -> Vec<String> {
        self.robots.keys().cloned().collect()
    }

    /// A robot by name.
    pub fn get(&self, name: &str) -> Result<&Robot> {
        self.robots
            .get(name)
            .ok_or_else(|| EmbodimentError::UnknownRobot {
                name: name.to_string(),
                known: self.names(),
            })
    }

    /// All robots.
    pub fn robots(&self) -> impl Iterator<Item = &Robot> {
        self.robots.values()
    }
}
