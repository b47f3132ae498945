//! The built-in reference world as the demo uses it: test conditions (disjoint from the seeds
//! the demo models were trained and validated on), the five demo checkpoints, the stochastic
//! candidate sampler, and execution of any chunk from a clone of a condition's state (the
//! simulator acting as the robot and as the oracle).

use std::path::PathBuf;

use image::RgbImage;
use pelican_embodiment::{ActionRows, Clamp, render_overlay};
use pelican_models::evaluator::Checklist;
use pelican_sim::tasks::FPS;
use pelican_sim::{CandidateSampler, NamedPolicy, SimState, Split, Task, TaskKind, checkpoints};

use crate::error::CliError;

/// Selection states come from the second half of the test seed range, so they never repeat a
/// policy-evaluation condition.
const SELECTION_OFFSET: u64 = 500_000;
/// Test-split seeds between the condition sets of consecutive demo seeds: demo seed `s` draws
/// its conditions from `(s mod CONDITION_SETS) * CONDITION_STRIDE` on (seed 0: the first ones),
/// so another seed measures on conditions the models were never judged on.
const CONDITION_STRIDE: u64 = 1000;
const CONDITION_SETS: u64 = SELECTION_OFFSET / CONDITION_STRIDE - 1;

fn sim(e: pelican_sim::SimError) -> CliError {
    CliError::Model(format!("reference world: {e}"))
}

/// One initial condition: its seed, state and the camera's view of it.
pub struct Condition {
    pub seed: u64,
    pub state: SimState,
    pub frame: RgbImage,
}

/// What executing a chunk did.
pub struct Executed {
    pub success: bool,
    pub progress: u8,
    pub frames: Vec<RgbImage>,
}

pub struct ReferenceWorld {
    task: Task,
    checklist: Checklist,
    checkpoints: Vec<NamedPolicy>,
    sampler: CandidateSampler,
    /// First test-split index of this demo seed's conditions.
    condition_offset: u64,
}

impl ReferenceWorld {
    pub fn new(task: &str, seed: u64) -> Result<Self, CliError> {
        let kind = TaskKind::parse(task).map_err(|e| CliError::Input {
            path: PathBuf::from("--task"),
            reason: e.to_string(),
        })?;
        let task = Task::bundled(kind).map_err(sim)?;
        let c = task.checklist();
        Ok(Self {
            checklist: Checklist {
                success: c.success,
                failure: c.failure,
            },
            task,
            checkpoints: checkpoints(),
            sampler: CandidateSampler::default(),
            condition_offset: (seed % CONDITION_SETS) * CONDITION_STRIDE,
        })
    }

    pub fn instruction(&self) -> &str {
        self.task.instruction()
    }

    pub fn checklist(&self) -> &Checklist {
        &self.checklist
    }

    pub fn robot_name(&self) -> &str {
        self.task.robot().name()
    }

    pub fn camera_name(&self) -> &'static str {
        pelican_sim::tasks::CAMERA
    }

    pub fn fps(&self) -> f64 {
        FPS
    }

    pub fn checkpoint_names(&self) -> Vec<String> {
        self.checkpoints.iter().map(|p| p.name.clone()).collect()
    }

    fn condition(&self, index: u64) -> Result<Condition, CliError> {
        let seed = Split::Test.seed(index).map_err(sim)?;
        let state = self.task.initial_state(seed).map_err(sim)?;
        let frame = self.task.renderer().render(&state).map_err(sim)?;
        Ok(Condition { seed, state, frame })
    }

    /// Policy-evaluation condition `i` (test split).
    pub fn test_condition(&self, i: usize) -> Result<Condition, CliError> {
        self.condition(self.condition_offset + i as u64)
    }

    /// Best-of-N state `i` (test split, second half).
    pub fn selection_condition(&self, i: usize) -> Result<Condition, CliError> {
        self.condition(SELECTION_OFFSET + self.condition_offset + i as u64)
    }

    /// The 17 rows (current configuration first) checkpoint `k` commands from `condition`,
    /// as the simulator applies them (within the URDF limits).
    pub fn checkpoint_trajectory(
        &self,
        k: usize,
        condition: &Condition,
    ) -> Result<Vec<Vec<f64>>, CliError> {
        let policy = self
            .checkpoints
            .get(k)
            .ok_or_else(|| CliError::Model(format!("no checkpoint {k}")))?;
        let chunk = policy
            .act(&self.task, &condition.state, condition.seed)
            .map_err(sim)?;
        self.applied(condition, &chunk)
    }

    /// `m` candidates from the stochastic sampler, each 17 applied rows.
    pub fn sample_candidates(
        &self,
        condition: &Condition,
        m: usize,
    ) -> Result<Vec<Vec<Vec<f64>>>, CliError> {
        self.sampler
            .sample_many(&self.task, &condition.state, condition.seed, m as u32)
            .map_err(sim)?
            .iter()
            .map(|chunk| self.applied(condition, chunk))
            .collect()
    }

    fn applied(
        &self,
        condition: &Condition,
        chunk: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, CliError> {
        Ok(pelican_sim::execute(&self.task, &condition.state, chunk)
            .map_err(sim)?
            .rows)
    }

    /// Executes `rows` (17 rows, current configuration first) from a clone of the condition's
    /// state and renders what the camera saw.
    pub fn execute(&self, condition: &Condition, rows: &[Vec<f64>]) -> Result<Executed, CliError> {
        let exec = pelican_sim::execute(&self.task, &condition.state, rows).map_err(sim)?;
        let frames = exec
            .states
            .iter()
            .map(|s| self.task.renderer().render(s))
            .collect::<Result<Vec<_>, _>>()
            .map_err(sim)?;
        Ok(Executed {
            success: exec.outcome.success,
            progress: exec.outcome.progress,
            frames,
        })
    }

    /// The commanded skeleton drawn over the observation, one frame per row (VLM-direct input).
    pub fn overlay(
        &self,
        condition: &Condition,
        rows: &[Vec<f64>],
    ) -> Result<Vec<RgbImage>, CliError> {
        let backgrounds = vec![condition.frame.clone(); rows.len()];
        render_overlay(
            self.task.robot(),
            self.task.camera(),
            ActionRows::Native(rows),
            &backgrounds,
            Clamp::Reject,
        )
        .map_err(|e| CliError::Model(format!("overlay: {e}")))
    }
}
