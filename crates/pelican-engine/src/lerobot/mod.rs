//! LeRobot datasets as pelican's episodes (docs/lerobot.md): a dataset and its mapping file
//! become clips of the trainers' 17 frames with unified rows, URDF joint rows, the mapped
//! camera and success labels. One implementation serves the three users, so they cannot
//! disagree: `pelican lerobot import` and the training commands' `--lerobot` (which write an
//! episodes-v1 folder, [`import`]) and evaluation suites whose policies name a LeRobot dataset
//! directly ([`suite_episodes`], the same clips held in memory instead of written).
//!
//! It lives in the engine because it needs the robot registry and URDF models
//! (`pelican-embodiment`), the datasets (`pelican-data`) and the camera scaling of the reference
//! world's renderer (`pelican-sim`), and the suites that read it are the engine's.
//!
//! Module map:
//! - `robot`: the mapping's robot: a registry robot, or a URDF given with the dataset whose
//!   Psi is built from the mapping's joints and slots.
//! - `clips`: [`ClipSource`]: the dataset, its mapping, robot and camera, and its clips.
//! - `write`: [`import`] (an episodes-v1 folder) and [`suite_episodes`] (a suite's conditions).

mod clips;
mod robot;
mod write;

use std::path::PathBuf;

pub use clips::{CLIP_FRAMES, Clip, ClipSource, Clips};
pub use robot::{MappedRobot, Robots, URDF_ROBOT_PREFIX};
pub use write::{ImportSummary, import, suite_episodes};

/// A refused LeRobot import: the file (dataset folder, mapping, URDF) and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum LeRobotImportError {
    /// The mapping, the robot or a value of the dataset does not fit pelican's data.
    #[error("{path}: {reason}")]
    Input {
        /// The file or folder at fault.
        path: PathBuf,
        /// What is wrong, naming the field.
        reason: String,
    },
    /// A file of the dataset or the episodes-v1 output cannot be read or written.
    #[error(transparent)]
    Data(#[from] pelican_data::DataError),
}

impl From<pelican_data::lerobot::LeRobotError> for LeRobotImportError {
    fn from(e: pelican_data::lerobot::LeRobotError) -> Self {
        Self::Data(e.into())
    }
}

/// Result of this module.
pub type Result<T> = std::result::Result<T, LeRobotImportError>;

fn input(path: &std::path::Path, reason: impl std::fmt::Display) -> LeRobotImportError {
    LeRobotImportError::Input {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}
