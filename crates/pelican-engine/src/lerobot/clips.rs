//! [`ClipSource`]: a LeRobot dataset with its mapping, robot and camera, cut into clips of
//! [`CLIP_FRAMES`] frames (docs/lerobot.md, "Training on a LeRobot dataset").
//!
//! Training clips ([`Clips::Strided`]) are taken every `stride` rows (default: the dataset's
//! fps over the reference world's 4 fps, so a clip spans the same time as a simulator
//! episode); consecutive clips share their boundary frame and a tail shorter than a clip is
//! left out (counted). Suite clips ([`Clips::WholeEpisodes`]) are one per episode, its frames
//! spread evenly over the episode, so the clip ends at the episode's end and carries its label.
//! Per clip: the mapped camera's frames at the model's size, the mapped actions as unified rows
//! (frame 0 = the clip's first action, as episodes-v1 stores the initial state), the same in
//! URDF order through the robot's Psi (values outside the URDF limits refused, not clamped),
//! the success label on the clip that ends at the episode's last row, and an initial-condition
//! seed.

use std::path::{Path, PathBuf};

use image::RgbImage;
use pelican_data::episodes::{Manifest, ManifestTask, UNIFIED_DIM};
use pelican_data::lerobot::mapping::CameraMap;
use pelican_data::lerobot::{DEFAULT_TOLERANCE_S, LeRobotDataset, Mapping};
use pelican_embodiment::layout::SlotTarget;
use pelican_embodiment::{Camera, CameraSpec, Clamp, Robot};

use super::robot::{MappedRobot, Robots, resolve};
use super::{Result, input};

/// Frames per clip (the simulator's and the trainers' F).
pub const CLIP_FRAMES: usize = 17;
/// The reference world's control rate, which a clip's stride matches by default.
const REFERENCE_FPS: f64 = 4.0;
/// Relative slack on the URDF limits: the f32 rounding of values stored at a limit.
const LIMIT_SLACK: f64 = 1e-6;

/// How episodes become clips of [`CLIP_FRAMES`] frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Clips {
    /// Consecutive clips every `stride` rows (`None`: fps / 4), for training.
    Strided(Option<usize>),
    /// One clip per episode, its frames spread evenly over the whole episode (rows
    /// round(k (L - 1) / 16)), so the clip ends at the episode's end and carries its success
    /// label: the initial conditions and recorded trajectories of an evaluation suite.
    WholeEpisodes,
}

/// One clip of [`CLIP_FRAMES`] frames.
#[derive(Debug, Clone)]
pub struct Clip {
    /// `episode_index` in the dataset.
    pub episode: u64,
    /// Initial-condition id (see [`ClipSource::read`]).
    pub seed: u64,
    /// The mapped camera's frames at the import size.
    pub rgb: Vec<RgbImage>,
    /// Unified rows.
    pub unified: Vec<[f64; UNIFIED_DIM]>,
    /// The same rows in URDF actuated-joint order.
    pub joints: Vec<Vec<f64>>,
    /// The episode's success label on its last clip, else false.
    pub success: bool,
}

/// A LeRobot dataset ready to be read as clips: its mapping checked against it and the robot.
#[derive(Debug)]
pub struct ClipSource {
    dataset_dir: PathBuf,
    mapping_path: PathBuf,
    dataset: LeRobotDataset,
    mapping: Mapping,
    robot: MappedRobot,
    camera: Camera,
    clips: Clips,
    stride: usize,
    size: (u32, u32),
}

/// FNV-1a over bytes: the initial-condition id of an episode without a recorded seed.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

impl ClipSource {
    /// Opens the dataset at `dataset_dir` (metadata only), reads and checks the mapping at
    /// `mapping_path` against it, resolves its robot and camera; frames will be `size`.
    pub fn open(
        dataset_dir: &Path,
        mapping_path: &Path,
        robots: Robots<'_>,
        size: (u32, u32),
        clips: Clips,
    ) -> Result<Self> {
        if clips == Clips::Strided(Some(0)) {
            return Err(input(Path::new("--stride"), "must be >= 1"));
        }
        let dataset = LeRobotDataset::open(dataset_dir)?;
        let mapping = Mapping::read(mapping_path)?;
        mapping.check(mapping_path, &dataset)?;
        let robot = resolve(&mapping, mapping_path, robots)?;
        let first = mapping
            .cameras
            .first()
            .ok_or_else(|| input(mapping_path, "cameras: give the model's camera"))?;
        let shape = &dataset.info().features[&first.key].shape;
        let video = (shape[1] as u32, shape[0] as u32);
        let camera = camera_of(&robot, first, video, size, mapping_path)?;
        let fps = dataset.info().fps;
        let stride = match clips {
            Clips::Strided(s) => {
                s.unwrap_or_else(|| (fps / REFERENCE_FPS).round().max(1.0) as usize)
            }
            Clips::WholeEpisodes => 0,
        };
        Ok(Self {
            dataset_dir: dataset_dir.to_path_buf(),
            mapping_path: mapping_path.to_path_buf(),
            dataset,
            mapping,
            robot,
            camera,
            clips,
            stride,
            size,
        })
    }

    /// The robot the rows are in.
    pub fn robot(&self) -> &Robot {
        &self.robot.robot
    }

    /// The model's camera at the clip size.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Rows between consecutive clip frames (0 for whole-episode clips).
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Episodes of the dataset.
    pub fn episodes(&self) -> usize {
        self.dataset.episodes().len()
    }

    fn clips_of(&self, length: usize) -> usize {
        let span = (CLIP_FRAMES - 1) * self.stride;
        match self.clips {
            Clips::Strided(_) if length > span => (length - 1) / span,
            Clips::Strided(_) => 0,
            Clips::WholeEpisodes => usize::from(length >= CLIP_FRAMES),
        }
    }

    /// Rows of clip `c` of an episode of `length` rows.
    fn rows_of(&self, c: usize, length: usize) -> Vec<usize> {
        let span = (CLIP_FRAMES - 1) * self.stride;
        match self.clips {
            Clips::Strided(_) => (0..CLIP_FRAMES)
                .map(|k| c * span + k * self.stride)
                .collect(),
            Clips::WholeEpisodes => (0..CLIP_FRAMES)
                .map(|k| ((k * (length - 1)) as f64 / (CLIP_FRAMES - 1) as f64).round() as usize)
                .collect(),
        }
    }

    /// Clips of the whole dataset; an error when there are none.
    pub fn total(&self) -> Result<usize> {
        let total: usize = self
            .dataset
            .episodes()
            .iter()
            .map(|e| self.clips_of(e.length))
            .sum();
        if total == 0 {
            let span = (CLIP_FRAMES - 1) * self.stride;
            return Err(input(
                &self.dataset_dir,
                format!(
                    "no episode has the {} rows one clip of {CLIP_FRAMES} frames needs",
                    (span + 1).max(CLIP_FRAMES)
                ),
            ));
        }
        Ok(total)
    }

    /// Episodes too short for one clip.
    pub fn skipped(&self) -> usize {
        self.dataset
            .episodes()
            .iter()
            .filter(|e| self.clips_of(e.length) == 0)
            .count()
    }

    /// Reads the first `limit` clips in dataset order, one episode in memory at a time, and
    /// hands each to `each` with its number; returns the first clip's instruction.
    ///
    /// Seeds: the initial-condition id an evaluation suite's matched-action check compares is
    /// the episode's recorded `seed` field where the dataset has one (pelican's exports do; a
    /// clip after the first gets a hash of it and the clip number), else a hash of the clip's
    /// decoded first frame and first action row, so that two datasets share seeds only where
    /// they share initial conditions, never by position.
    pub fn read(
        &self,
        limit: usize,
        mut each: impl FnMut(usize, Clip) -> Result<()>,
    ) -> Result<String> {
        let mut clip = 0usize;
        let mut instruction = String::new();
        for i in 0..self.dataset.episodes().len() {
            if clip >= limit {
                break;
            }
            let meta = &self.dataset.episodes()[i];
            let length = meta.length;
            if self.clips_of(length) == 0 {
                continue;
            }
            let episode = self.mapping.read_episode(
                &self.dataset,
                i,
                Some(self.size),
                DEFAULT_TOLERANCE_S,
            )?;
            if instruction.is_empty() {
                instruction = episode.instruction.clone();
            }
            let recorded_seed = meta
                .fields
                .get("seed")
                .copied()
                .filter(|s| s.fract() == 0.0 && (0.0..9.0e15).contains(s))
                .map(|s| s as u64);
            for c in 0..self.clips_of(length) {
                if clip >= limit {
                    break;
                }
                let rows = self.rows_of(c, length);
                let unified: Vec<[f64; UNIFIED_DIM]> =
                    rows.iter().map(|&r| episode.actions[r]).collect();
                let joints = native_rows(self.robot(), &unified).map_err(|reason| {
                    input(
                        &self.dataset_dir,
                        format!(
                            "episode {}, column `{}`: {reason}",
                            episode.episode, self.mapping.actions.column
                        ),
                    )
                })?;
                let rgb: Vec<RgbImage> =
                    rows.iter().map(|&r| episode.frames[0][r].clone()).collect();
                let seed = match (recorded_seed, c) {
                    (Some(s), 0) => s,
                    (Some(s), c) => {
                        fnv1a(&[s.to_le_bytes(), (c as u64).to_le_bytes()].concat()) >> 1
                    }
                    (None, _) => {
                        let mut id = rgb[0].as_raw().clone();
                        id.extend(unified[0].iter().flat_map(|v| (*v as f32).to_le_bytes()));
                        fnv1a(&id) >> 1
                    }
                };
                let last = rows[CLIP_FRAMES - 1] == length - 1;
                each(
                    clip,
                    Clip {
                        episode: episode.episode,
                        seed,
                        rgb,
                        unified,
                        joints,
                        success: last && episode.success == Some(true),
                    },
                )?;
                clip += 1;
            }
        }
        Ok(instruction)
    }

    /// The name of the one policy of the clips (`lerobot:<dataset folder name>`).
    pub fn policy_name(&self) -> String {
        format!(
            "lerobot:{}",
            self.dataset_dir
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default()
        )
    }

    /// The episodes-v1 manifest of `episodes` clips whose first instruction is `instruction`.
    pub fn manifest(&self, instruction: String, episodes: usize) -> Result<Manifest> {
        let camera_spec = serde_json::to_value(self.camera.spec())
            .map_err(|e| input(&self.mapping_path, format!("camera: {e}")))?;
        let first = &self.mapping.cameras[0];
        let mut extra = serde_json::Map::new();
        extra.insert(
            "source".into(),
            serde_json::json!({
                "kind": "LeRobot dataset",
                "dataset": self.dataset_dir.display().to_string(),
                "codebase_version": self.dataset.info().codebase_version,
                "mapping": self.mapping_path.display().to_string(),
                "stride": self.stride,
                "skipped_episodes": self.skipped(),
            }),
        );
        let fps = self.dataset.info().fps;
        Ok(Manifest {
            format: String::new(),
            task: ManifestTask {
                name: self
                    .dataset
                    .info()
                    .robot_type
                    .clone()
                    .unwrap_or_else(|| "lerobot".into()),
                instruction,
                checklist: Default::default(),
            },
            robot: self.robot.name.clone(),
            camera: first.camera.clone().unwrap_or_else(|| first.key.clone()),
            camera_spec: Some(camera_spec),
            width: self.size.0,
            height: self.size.1,
            frames: CLIP_FRAMES,
            fps: Some(fps / self.stride as f64),
            split: None,
            seeds: None,
            policies: vec![self.policy_name()],
            episodes,
            successes: 0,
            generator: format!("pelican {} (LeRobot import)", env!("CARGO_PKG_VERSION")),
            extra,
        })
    }
}

/// The camera of `map` at `size`: the registry camera of the robot, or the mapping's
/// intrinsics (at the video's own size) and extrinsics.
fn camera_of(
    robot: &MappedRobot,
    map: &CameraMap,
    video: (u32, u32),
    size: (u32, u32),
    mapping_path: &Path,
) -> Result<Camera> {
    let spec = match (&map.camera, &map.intrinsics, &map.extrinsics) {
        (Some(_), _, _) if !robot.from_registry => {
            return Err(input(
                mapping_path,
                "cameras[0].camera: a `urdf` mapping has no registry cameras; give \
                 `intrinsics` and `extrinsics`",
            ));
        }
        (Some(name), _, _) => robot
            .robot
            .camera(name)
            .map_err(|e| input(mapping_path, format!("cameras[0].camera: {e}")))?
            .spec()
            .clone(),
        (None, Some([fx, fy, cx, cy]), Some(t)) => CameraSpec {
            fx: *fx,
            fy: *fy,
            cx: *cx,
            cy: *cy,
            width: video.0,
            height: video.1,
            t_cam: t.clone(),
            distortion: None,
        },
        _ => {
            return Err(input(
                mapping_path,
                "cameras[0]: no registry camera nor intrinsics",
            ));
        }
    };
    let camera = Camera::new(spec).map_err(|e| input(mapping_path, format!("cameras[0]: {e}")))?;
    pelican_sim::render::scale_camera(&camera, size.0, size.1).map_err(|e| {
        input(
            mapping_path,
            format!("cameras[0] at {}x{}: {e}", size.0, size.1),
        )
    })
}

/// The unified rows in URDF order through the robot's Psi. Values beyond a joint's limits are
/// refused (naming row and joint); only the f32 rounding of a value stored at its limit
/// (within [`LIMIT_SLACK`]) is put back onto the limit.
fn native_rows(
    robot: &Robot,
    unified: &[[f64; UNIFIED_DIM]],
) -> std::result::Result<Vec<Vec<f64>>, String> {
    let mapping = robot.mapping();
    let native = mapping
        .unpack(robot.model(), unified, Clamp::Clamp)
        .map_err(|e| e.to_string())?;
    let names = robot.model().actuated_joint_names();
    for (r, (row, out)) in unified.iter().zip(&native).enumerate() {
        for (a, &slot) in mapping.joint_slots().iter().enumerate() {
            let raw = match mapping.slot(slot) {
                Some(SlotTarget::Joint { .. }) => row[slot],
                Some(SlotTarget::Gripper { closed, open, .. }) => {
                    closed + row[slot] * (open - closed)
                }
                None => continue,
            };
            if (raw - out[a]).abs() > LIMIT_SLACK * raw.abs().max(1.0) {
                return Err(format!(
                    "row {r}: joint `{}` = {raw} is outside its URDF limits (nearest allowed {})",
                    names[a], out[a]
                ));
            }
        }
    }
    Ok(native)
}
