//! `pelican rollout`: world-model rollouts of candidate trajectories from one frame, written as
//! PNG frames and a GIF per candidate (report Sec. 3.4).

use std::path::{Path, PathBuf};

use pelican_embodiment::{CameraSpec, UNIFIED_DIM, write_gif, write_png};
use pelican_engine::embodiment::{CameraInput, Embodiments, Layout, TrajectoryInput};
use pelican_engine::world_model::{
    RolloutsInput, ValidGenerateRollouts, WorldModelHandle, WorldModelQueueConfig,
};

use crate::cli::RolloutArgs;
use crate::error::CliError;

/// `--actions`: one trajectory (a list of rows) or several candidates (a list of those).
#[derive(serde::Deserialize)]
#[serde(untagged)]
enum ActionsFile {
    One(Vec<Vec<f64>>),
    Many(Vec<Vec<Vec<f64>>>),
}

fn read_text(path: &Path) -> Result<String, CliError> {
    std::fs::read_to_string(path).map_err(|source| CliError::Read {
        path: path.to_path_buf(),
        source,
    })
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path, expected: &str) -> Result<T, CliError> {
    serde_json::from_str(&read_text(path)?).map_err(|e| CliError::Input {
        path: path.to_path_buf(),
        reason: format!("expected {expected}: {e}"),
    })
}

/// Rows of 28 values are the unified layout, any other width the robot's URDF joint order
/// (the engine checks the width against the robot).
fn trajectory(rows: Vec<Vec<f64>>, unified_is_native: bool) -> TrajectoryInput {
    let row_width = rows.first().map_or(0, Vec::len);
    let layout = if row_width == UNIFIED_DIM && !unified_is_native {
        Layout::Unified
    } else {
        Layout::UrdfJointOrder
    };
    TrajectoryInput {
        layout: Some(layout),
        row_width,
        values: rows.into_iter().flatten().collect(),
        clamp_to_limits: false,
    }
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> CliError + '_ {
    move |source| CliError::Read {
        path: path.to_path_buf(),
        source,
    }
}

pub fn run(args: RolloutArgs) -> Result<(), CliError> {
    super::backend::check(
        &args.backend.config(),
        pelican_engine::components::Component::WorldModel,
    )?;
    let embodiments = Embodiments::load(&super::embodiment::robots_dir(args.robots.as_deref()))?;
    let frame = image::open(&args.frame)
        .map_err(|e| CliError::Input {
            path: args.frame.clone(),
            reason: format!("cannot decode the image: {e}"),
        })?
        .to_rgb8();
    let camera_path = Path::new(&args.camera);
    let camera = if camera_path.is_file() {
        CameraInput::Spec(read_json::<CameraSpec>(camera_path, "a camera object")?)
    } else {
        CameraInput::Registry(args.camera.clone())
    };
    let candidates = match read_json::<ActionsFile>(
        &args.actions,
        "a JSON list of rows, or a list of candidates' lists of rows",
    )? {
        ActionsFile::One(rows) => vec![rows],
        ActionsFile::Many(candidates) => candidates,
    };
    let robot = embodiments.robot(
        &pelican_engine::validation::FieldPath::root("robot"),
        &args.robot,
    )?;
    let unified_is_native = robot.model().actuated_joints().count() == UNIFIED_DIM;
    let request = ValidGenerateRollouts::new(
        &embodiments,
        RolloutsInput {
            initial_frame: frame,
            instruction: args.instruction.clone(),
            robot: args.robot.clone(),
            camera,
            candidates: candidates
                .into_iter()
                .map(|rows| trajectory(rows, unified_is_native))
                .collect(),
            seed: args.seed,
            sampling_steps: args.sampling_steps,
        },
    )?;
    let several = request.num_candidates() > 1;
    let handle = WorldModelHandle::load(
        &args.model,
        &WorldModelQueueConfig {
            backend: args.backend.config(),
            ..WorldModelQueueConfig::default()
        },
    )?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .build()
        .map_err(CliError::Runtime)?;
    let mut written = Vec::new();
    runtime.block_on(async {
        let mut stream = handle.generate(request, None)?;
        while let Some(candidate) = stream.next().await {
            let candidate = candidate?;
            let dir: PathBuf = if several {
                args.out.join(format!("candidate_{:02}", candidate.index))
            } else {
                args.out.clone()
            };
            std::fs::create_dir_all(&dir).map_err(io_error(&dir))?;
            for (t, frame) in candidate.frames.iter().enumerate() {
                write_png(&dir.join(format!("frame_{t:04}.png")), frame)
                    .map_err(|e| CliError::Model(e.to_string()))?;
            }
            let gif = dir.join("rollout.gif");
            write_gif(&gif, &candidate.frames, args.fps)
                .map_err(|e| CliError::Model(e.to_string()))?;
            written.push(serde_json::json!({
                "candidate": candidate.index,
                "frames": candidate.frames.len(),
                "gif": gif.display().to_string(),
                "rollout_ms": candidate.timings.rollout.as_secs_f64() * 1e3,
            }));
        }
        Ok::<_, CliError>(())
    })?;
    println!(
        "{}",
        serde_json::json!({
            "models": handle.versions(),
            "candidates": written,
        })
    );
    Ok(())
}
