//! Episode execution. [`execute`] runs any chunk from any state (the engine's oracle and
//! `pelican demo`, acting as the robot for the chosen actions, use it); [`run_episode`] runs a
//! chunk from a seed's initial state and renders everything the dataset stores: the RGB frames,
//! the commanded rows in URDF joint order and in the unified 28-d layout, the skeleton action
//! video through the same camera, success, progress and validity.
//!
//! A chunk is 16 rows (the commands of control steps 1..=16) or 17 rows whose first row is the
//! current configuration (frame 0, as the world model's action conditioning is laid out); in
//! the 17-row form the first row must match the state's joints to 1e-3 per joint.

use image::RgbImage;
use pelican_embodiment::{ActionRows, Clamp, UnifiedRow, render_action_video};

use crate::error::{Result, invalid};
use crate::grasp::apply_row;
use crate::state::SimState;
use crate::tasks::{FRAMES, Outcome, STEPS, Task};

/// Result of executing one chunk.
#[derive(Debug, Clone)]
pub struct Execution {
    /// States of frames 0..=16 (frame 0 is the given state).
    pub states: Vec<SimState>,
    /// Applied rows of frames 0..=16 in URDF joint order (frame 0 = initial configuration;
    /// commands are clamped to the URDF limits).
    pub rows: Vec<Vec<f64>>,
    /// Task outcome at the last frame.
    pub outcome: Outcome,
}

impl Execution {
    /// The last state.
    pub fn last(&self) -> &SimState {
        // `execute` always stores the initial state, so the vector is never empty
        &self.states[self.states.len() - 1]
    }
}

/// Accepts 16 command rows, or 17 rows whose first matches the state; returns the commands.
fn commands<'a>(state: &SimState, chunk: &'a [Vec<f64>]) -> Result<&'a [Vec<f64>]> {
    match chunk.len() {
        n if n == STEPS => Ok(chunk),
        n if n == FRAMES => {
            let first = &chunk[0];
            let mismatch = first.len() != state.joints.len()
                || first
                    .iter()
                    .zip(&state.joints)
                    .any(|(a, b)| !(a - b).abs().le(&1e-3));
            if mismatch {
                return Err(invalid(
                    "chunk[0]",
                    "in a 17-row chunk the first row must be the current configuration (to 1e-3)",
                ));
            }
            Ok(&chunk[1..])
        }
        n => Err(invalid(
            "chunk",
            format!("needs {STEPS} command rows (or {FRAMES} with the current one first), got {n}"),
        )),
    }
}

/// Executes a chunk (URDF joint order) from a copy of `state`; `state` itself is unchanged.
pub fn execute(task: &Task, state: &SimState, chunk: &[Vec<f64>]) -> Result<Execution> {
    let cmds = commands(state, chunk)?;
    let mut s = state.clone();
    let mut states = Vec::with_capacity(FRAMES);
    let mut rows = Vec::with_capacity(FRAMES);
    states.push(s.clone());
    rows.push(s.joints.clone());
    for (i, row) in cmds.iter().enumerate() {
        let applied = apply_row(task.robot(), task.effectors(), &mut s, i + 1, row)?;
        rows.push(applied);
        states.push(s.clone());
    }
    let outcome = task.check(&s);
    Ok(Execution {
        states,
        rows,
        outcome,
    })
}

/// Executes a chunk given in the unified 28-d layout (16 or 17 rows, see [`execute`]).
pub fn execute_unified(task: &Task, state: &SimState, chunk: &[UnifiedRow]) -> Result<Execution> {
    let native = task
        .robot()
        .mapping()
        .unpack(task.robot().model(), chunk, Clamp::Clamp)?;
    execute(task, state, &native)
}

/// One rendered episode: everything a dataset row holds.
#[derive(Debug, Clone)]
pub struct Episode {
    /// Initial-condition seed.
    pub seed: u64,
    /// Simulator frames 0..=16.
    pub rgb: Vec<RgbImage>,
    /// Skeleton action video of the commanded rows, same camera and size.
    pub action_video: Vec<RgbImage>,
    /// Applied rows in URDF joint order (frame 0 = initial configuration).
    pub joints: Vec<Vec<f64>>,
    /// The same rows in the unified 28-d layout.
    pub unified: Vec<UnifiedRow>,
    /// Task success at the last frame.
    pub success: bool,
    /// Five-level progress.
    pub progress: u8,
    /// 1: physically valid by construction (every simulator episode).
    pub valid: u8,
}

/// Runs `chunk` from the initial state of `seed` and renders the episode.
pub fn run_episode(task: &Task, seed: u64, chunk: &[Vec<f64>]) -> Result<Episode> {
    let state = task.initial_state(seed)?;
    let exec = execute(task, &state, chunk)?;
    render_execution(task, seed, &exec)
}

/// Renders an execution into an [`Episode`].
pub fn render_execution(task: &Task, seed: u64, exec: &Execution) -> Result<Episode> {
    let rgb = exec
        .states
        .iter()
        .map(|s| task.renderer().render(s))
        .collect::<Result<Vec<_>>>()?;
    let robot = task.robot();
    let unified = robot
        .mapping()
        .pack(robot.model(), &exec.rows, Clamp::Reject)?;
    let action_video = render_action_video(
        robot,
        task.camera(),
        ActionRows::Native(&exec.rows),
        Clamp::Reject,
    )?;
    Ok(Episode {
        seed,
        rgb,
        action_video,
        joints: exec.rows.clone(),
        unified,
        success: exec.outcome.success,
        progress: exec.outcome.progress,
        valid: 1,
    })
}
