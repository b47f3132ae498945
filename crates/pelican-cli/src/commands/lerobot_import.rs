//! A LeRobot dataset and its mapping file as an `episodes-v1` folder, the input of `pelican
//! train world-model` and `pelican train evaluator` (`--lerobot DIR --mapping FILE`;
//! docs/lerobot.md, "Training on a LeRobot dataset").
//!
//! Each LeRobot episode is cut into clips of the trainers' frame count F (17) taken every
//! `stride` rows (default: the dataset's fps over the reference world's 4 fps, so a clip spans
//! the same time as a simulator episode); consecutive clips share their boundary frame and a
//! tail shorter than a clip is left out (counted in the summary). Per clip: the mapped camera's
//! frames resized to the model's size, the mapped actions as unified rows (frame 0 = the clip's
//! first action, as episodes-v1 stores the initial state), the same in URDF order through the
//! registry robot's Psi (values outside the URDF limits refused, not clamped), the skeleton
//! action video rendered through the mapped camera, and labels: success = the episode's label
//! on the clip that ends at the episode's last row, else 0; progress 4 for a success, else 0
//! (LeRobot datasets carry no progress levels); valid 1.

use std::path::{Path, PathBuf};

use pelican_data::episodes::{DatasetWriter, EpisodeRecord, Manifest, ManifestTask, UNIFIED_DIM};
use pelican_data::lerobot::{LeRobotDataset, Mapping, mapping::CameraMap};
use pelican_embodiment::layout::SlotTarget;
use pelican_embodiment::{ActionRows, Camera, CameraSpec, Clamp, Registry, render_action_video};

use crate::cli::{LerobotCommand, LerobotImportArgs};
use crate::error::CliError;

/// Frames per clip (the simulator's and the trainers' F).
pub const CLIP_FRAMES: usize = 17;
/// The reference world's control rate, which a clip's stride matches by default.
const REFERENCE_FPS: f64 = 4.0;

fn input(path: &Path, reason: impl std::fmt::Display) -> CliError {
    CliError::Input {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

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

/// What an import wrote.
#[derive(Debug, Clone)]
pub struct ImportSummary {
    /// Clips written.
    pub clips: usize,
    /// Episodes of the LeRobot dataset.
    pub episodes: usize,
    /// Episodes too short for one clip.
    pub skipped: usize,
    /// Rows between consecutive clip frames (0 for whole-episode clips).
    pub stride: usize,
}

/// FNV-1a over bytes: the initial-condition id of an imported episode (see [`import`]).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The camera of `map` at `width` x `height`: the registry camera of the robot, or the
/// mapping's intrinsics (at the video's own size) and extrinsics.
fn camera_of(
    robot: &pelican_embodiment::Robot,
    map: &CameraMap,
    video: (u32, u32),
    size: (u32, u32),
    mapping_path: &Path,
) -> Result<Camera, CliError> {
    let spec = match (&map.camera, &map.intrinsics, &map.extrinsics) {
        (Some(name), _, _) => robot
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

/// Relative slack on the URDF limits: the f32 rounding of values stored at a limit.
const LIMIT_SLACK: f64 = 1e-6;

/// The unified rows in URDF order through the robot's Psi. Values beyond a joint's limits are
/// refused (naming row and joint); only the f32 rounding of a value stored at its limit
/// (within [`LIMIT_SLACK`]) is put back onto the limit.
fn native_rows(
    robot: &pelican_embodiment::Robot,
    unified: &[[f64; UNIFIED_DIM]],
) -> Result<Vec<Vec<f64>>, String> {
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

/// Writes the clips of the LeRobot dataset at `dataset_dir`, mapped by `mapping_path`, as an
/// episodes-v1 folder at `out` (which must not hold a dataset), frames at `size`.
pub fn import(
    dataset_dir: &Path,
    mapping_path: &Path,
    robots_dir: &Path,
    out: &Path,
    size: (u32, u32),
    clips: Clips,
) -> Result<ImportSummary, CliError> {
    let dataset = LeRobotDataset::open(dataset_dir).map_err(pelican_data::DataError::from)?;
    let mapping = Mapping::read(mapping_path).map_err(pelican_data::DataError::from)?;
    mapping
        .check(mapping_path, &dataset)
        .map_err(pelican_data::DataError::from)?;
    let robot_name = mapping.robot.clone().ok_or_else(|| {
        input(
            mapping_path,
            "robot: training needs a registry robot (a `urdf` mapping cannot be imported yet)",
        )
    })?;
    let registry = Registry::load(robots_dir).map_err(|e| input(robots_dir, e))?;
    let robot = registry
        .get(&robot_name)
        .map_err(|e| input(mapping_path, format!("robot: {e}")))?;
    let used = robot.mapping().slot_mask();
    for (field, map) in std::iter::once(("actions", &mapping.actions))
        .chain(mapping.states.as_ref().map(|s| ("states", s)))
    {
        for slot in map.slots.iter().filter(|s| !s.is_empty()) {
            let i = pelican_data::lerobot::slot_index(slot).expect("checked by Mapping::check");
            if !used[i] {
                return Err(input(
                    mapping_path,
                    format!("{field}.slots: `{slot}` is not a slot robot `{robot_name}` uses"),
                ));
            }
        }
    }
    let first_camera = mapping
        .cameras
        .first()
        .ok_or_else(|| input(mapping_path, "cameras: training needs a camera"))?;
    let shape = &dataset.info().features[&first_camera.key].shape;
    let video = (shape[1] as u32, shape[0] as u32);
    let camera = camera_of(robot, first_camera, video, size, mapping_path)?;
    let fps = dataset.info().fps;
    let stride = match clips {
        Clips::Strided(s) => s.unwrap_or_else(|| (fps / REFERENCE_FPS).round().max(1.0) as usize),
        Clips::WholeEpisodes => 0,
    };
    let span = (CLIP_FRAMES - 1) * stride;
    let clips_of = |length: usize| match clips {
        Clips::Strided(_) if length > span => (length - 1) / span,
        Clips::Strided(_) => 0,
        Clips::WholeEpisodes => usize::from(length >= CLIP_FRAMES),
    };
    // rows of clip c of an episode of `length` rows
    let rows_of = |c: usize, length: usize| -> Vec<usize> {
        match clips {
            Clips::Strided(_) => (0..CLIP_FRAMES).map(|k| c * span + k * stride).collect(),
            Clips::WholeEpisodes => (0..CLIP_FRAMES)
                .map(|k| ((k * (length - 1)) as f64 / (CLIP_FRAMES - 1) as f64).round() as usize)
                .collect(),
        }
    };
    let total: usize = dataset.episodes().iter().map(|e| clips_of(e.length)).sum();
    let skipped = dataset
        .episodes()
        .iter()
        .filter(|e| clips_of(e.length) == 0)
        .count();
    if total == 0 {
        return Err(input(
            dataset_dir,
            format!(
                "no episode has the {} rows one clip of {CLIP_FRAMES} frames needs",
                (span + 1).max(CLIP_FRAMES)
            ),
        ));
    }
    let dof = robot.model().dof();
    let mut writer = DatasetWriter::create(out, total, CLIP_FRAMES, size.1, size.0, dof)?;
    let policy_name = format!(
        "lerobot:{}",
        dataset_dir
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default()
    );
    let mut clip = 0usize;
    let mut instruction = String::new();
    for i in 0..dataset.episodes().len() {
        let length = dataset.episodes()[i].length;
        if clips_of(length) == 0 {
            continue;
        }
        let episode = mapping
            .read_episode(
                &dataset,
                i,
                Some(size),
                pelican_data::lerobot::DEFAULT_TOLERANCE_S,
            )
            .map_err(pelican_data::DataError::from)?;
        if instruction.is_empty() {
            instruction = episode.instruction.clone();
        }
        let recorded_seed = dataset.episodes()[i]
            .fields
            .get("seed")
            .copied()
            .filter(|s| s.fract() == 0.0 && (0.0..9.0e15).contains(s))
            .map(|s| s as u64);
        for c in 0..clips_of(length) {
            let rows = rows_of(c, length);
            let unified: Vec<[f64; UNIFIED_DIM]> =
                rows.iter().map(|&r| episode.actions[r]).collect();
            let joints = native_rows(robot, &unified).map_err(|reason| {
                input(
                    dataset_dir,
                    format!(
                        "episode {}, column `{}`: {reason}",
                        episode.episode, mapping.actions.column
                    ),
                )
            })?;
            let rgb: Vec<image::RgbImage> =
                rows.iter().map(|&r| episode.frames[0][r].clone()).collect();
            let action_video =
                render_action_video(robot, &camera, ActionRows::Native(&joints), Clamp::Reject)
                    .map_err(|e| {
                        input(
                            dataset_dir,
                            format!("episode {}: action video: {e}", episode.episode),
                        )
                    })?;
            let last = rows[CLIP_FRAMES - 1] == length - 1;
            // The initial-condition id an evaluation suite's matched-action check compares:
            // the episode's recorded `seed` field where the dataset has one (pelican's exports
            // do; a clip after the first gets a hash of it and the clip number), else a hash
            // of the clip's decoded first frame and first action row, so that two datasets
            // share seeds only where they share initial conditions, never by position.
            let seed = match (recorded_seed, c) {
                (Some(s), 0) => s,
                (Some(s), c) => fnv1a(&[s.to_le_bytes(), (c as u64).to_le_bytes()].concat()) >> 1,
                (None, _) => {
                    let mut id = rgb[0].as_raw().clone();
                    id.extend(unified[0].iter().flat_map(|v| (*v as f32).to_le_bytes()));
                    fnv1a(&id) >> 1
                }
            };
            let success = last && episode.success == Some(true);
            writer.write(
                clip,
                &EpisodeRecord {
                    seed,
                    policy: 0,
                    policy_name: &policy_name,
                    rgb: &rgb,
                    action_video: &action_video,
                    joints: &joints,
                    unified: &unified,
                    success,
                    progress: if success { 4 } else { 0 },
                    valid: 1,
                },
            )?;
            clip += 1;
        }
    }
    let camera_spec = serde_json::to_value(camera.spec())
        .map_err(|e| input(mapping_path, format!("camera: {e}")))?;
    let mut extra = serde_json::Map::new();
    extra.insert(
        "source".into(),
        serde_json::json!({
            "kind": "LeRobot dataset",
            "dataset": dataset_dir.display().to_string(),
            "codebase_version": dataset.info().codebase_version,
            "mapping": mapping_path.display().to_string(),
            "stride": stride,
            "skipped_episodes": skipped,
        }),
    );
    writer.finish(Manifest {
        format: String::new(),
        task: ManifestTask {
            name: dataset
                .info()
                .robot_type
                .clone()
                .unwrap_or_else(|| "lerobot".into()),
            instruction,
            checklist: Default::default(),
        },
        robot: robot_name,
        camera: first_camera
            .camera
            .clone()
            .unwrap_or_else(|| first_camera.key.clone()),
        camera_spec: Some(camera_spec),
        width: size.0,
        height: size.1,
        frames: CLIP_FRAMES,
        fps: Some(fps / stride as f64),
        split: None,
        seeds: None,
        policies: vec![policy_name.clone()],
        episodes: total,
        successes: 0,
        generator: format!("pelican {} (LeRobot import)", env!("CARGO_PKG_VERSION")),
        extra,
    })?;
    Ok(ImportSummary {
        clips: total,
        episodes: dataset.episodes().len(),
        skipped,
        stride,
    })
}

/// Imports every `--lerobot` dataset with its `--mapping` (one mapping for all, or one each)
/// into `<work>/lerobot-<i>/` (kept: a rerun reuses a complete import) and returns the
/// episodes-v1 folders.
pub fn import_all(
    datasets: &[PathBuf],
    mappings: &[PathBuf],
    work: &Path,
    size: (u32, u32),
) -> Result<Vec<PathBuf>, CliError> {
    if datasets.is_empty() {
        return Ok(Vec::new());
    }
    if !(mappings.len() == 1 || mappings.len() == datasets.len()) {
        return Err(input(
            Path::new("--mapping"),
            format!(
                "{} mapping files for {} --lerobot datasets (give one, or one each)",
                mappings.len(),
                datasets.len()
            ),
        ));
    }
    let robots = super::embodiment::robots_dir(None);
    let mut out = Vec::new();
    for (i, dir) in datasets.iter().enumerate() {
        let mapping = &mappings[if mappings.len() == 1 { 0 } else { i }];
        let target = work.join(format!("lerobot-{i}"));
        if !target.join(pelican_data::episodes::MANIFEST_FILE).is_file() {
            if target.exists() {
                std::fs::remove_dir_all(&target).map_err(|source| CliError::Write {
                    path: target.clone(),
                    source,
                })?;
            }
            let summary = import(dir, mapping, &robots, &target, size, Clips::Strided(None))?;
            tracing::info!(
                dataset = %dir.display(),
                clips = summary.clips,
                episodes = summary.episodes,
                skipped = summary.skipped,
                stride = summary.stride,
                "LeRobot dataset imported"
            );
        }
        out.push(target);
    }
    Ok(out)
}

/// `pelican lerobot ...`.
pub fn run(command: LerobotCommand) -> Result<(), CliError> {
    match command {
        LerobotCommand::Import(args) => import_cmd(args),
    }
}

fn import_cmd(args: LerobotImportArgs) -> Result<(), CliError> {
    let clips = if args.whole_episodes {
        Clips::WholeEpisodes
    } else {
        Clips::Strided(args.stride)
    };
    if args.stride == Some(0) {
        return Err(input(Path::new("--stride"), "must be >= 1"));
    }
    let robots = super::embodiment::robots_dir(args.robots.as_deref());
    let started = std::time::Instant::now();
    let summary = import(
        &args.lerobot,
        &args.mapping,
        &robots,
        &args.out,
        args.size,
        clips,
    )?;
    println!(
        "{}",
        serde_json::json!({
            "out": args.out.display().to_string(),
            "format": pelican_data::episodes::FORMAT,
            "episodes": summary.episodes,
            "clips": summary.clips,
            "skipped_episodes": summary.skipped,
            "stride": summary.stride,
            "seconds": started.elapsed().as_secs_f64(),
        })
    );
    Ok(())
}
