//! The reference world as policy improvement uses it: start states, the weak checkpoint's
//! demonstrations, the two targeted chunks, and closed-loop episodes of a learned policy
//! (the simulator renders what the policy sees and says whether it succeeded).

use image::RgbImage;
use pelican_sim::targeted::{GRASP_CHUNK_ROWS, grasp_chunk, place_chunk};
use pelican_sim::{NamedPolicy, SimState, Split, Task, TaskKind, execute};
use pelican_train::plan_policy::{Decision, Phase, PhaseExamples, PlanPolicy};
use rand_chacha::ChaCha8Rng;

use crate::error::CliError;

pub fn sim(e: pelican_sim::SimError) -> CliError {
    CliError::Model(format!("reference world: {e}"))
}

pub fn policy_error(e: pelican_train::plan_policy::PolicyError) -> CliError {
    CliError::Model(format!("policy: {e}"))
}

/// One start: its seed, state and the camera's view of it.
pub struct Start {
    pub seed: u64,
    pub state: SimState,
    pub frame: RgbImage,
}

/// A closed-loop episode in the simulator.
pub struct SimEpisode {
    pub decisions: [Decision; 2],
    pub success: bool,
    /// Horizontal distance of the grasp decision from the target cube's centre (m).
    pub grasp_miss: f64,
}

pub struct ImproveWorld {
    task: Task,
}

impl ImproveWorld {
    pub fn new() -> Result<Self, CliError> {
        let task = Task::bundled(TaskKind::parse("pick_place").map_err(sim)?).map_err(sim)?;
        Ok(Self { task })
    }

    pub fn task(&self) -> &Task {
        &self.task
    }

    /// Centre of the cube the task moves.
    pub fn target_cube(&self, state: &SimState) -> [f64; 3] {
        match self.task.goals(state).first() {
            Some(pelican_sim::tasks::Goal::Place { cube, .. })
            | Some(pelican_sim::tasks::Goal::Lift { cube, .. }) => state.scene.cubes[*cube].centre,
            None => [f64::NAN; 3],
        }
    }

    /// Start `index` of `split`.
    pub fn start(&self, split: Split, index: u64) -> Result<Start, CliError> {
        let seed = split.seed(index).map_err(sim)?;
        let state = self.task.initial_state(seed).map_err(sim)?;
        let frame = self.task.renderer().render(&state).map_err(sim)?;
        Ok(Start { seed, state, frame })
    }

    /// What `weak` did on `n` train-split episodes from `offset` on, as the two decisions
    /// the learned policy makes: the TCP's (x, y) on the row that closes the gripper (seen
    /// from frame 0) and on the row that opens it (seen from frame 8).
    pub fn demonstrations(
        &self,
        weak: &NamedPolicy,
        offset: u64,
        n: usize,
    ) -> Result<[PhaseExamples; 2], CliError> {
        let mut grasp = PhaseExamples::default();
        let mut place = PhaseExamples::default();
        for i in 0..n as u64 {
            let start = self.start(Split::Train, offset + i)?;
            let chunk = weak
                .act(&self.task, &start.state, start.seed)
                .map_err(sim)?;
            let exec = execute(&self.task, &start.state, &chunk).map_err(sim)?;
            // states[r] is the state after row r (states[0] the initial one): the script's
            // grasp point is row 6, its release point row 14 (pelican_sim::policy's table).
            let tcp = |r: usize| {
                let p = exec.states[r].effectors[0].tcp;
                [p[0], p[1]]
            };
            let mid = self
                .task
                .renderer()
                .render(&exec.states[GRASP_CHUNK_ROWS])
                .map_err(sim)?;
            grasp.frames.push(start.frame.into_raw());
            grasp.actions.push(tcp(6));
            place.frames.push(mid.into_raw());
            place.actions.push(tcp(14));
        }
        Ok([grasp, place])
    }

    /// The grasp chunk's 8 rows (without the current row) aimed at `grasp`.
    pub fn grasp_rows(&self, state: &SimState, grasp: [f64; 2]) -> Result<Vec<Vec<f64>>, CliError> {
        grasp_chunk(&self.task, state, grasp).map_err(sim)
    }

    /// The place chunk's 8 rows after `grasp_rows`.
    pub fn place_rows(
        &self,
        state: &SimState,
        grasp_rows: &[Vec<f64>],
        grasp: [f64; 2],
        place: [f64; 2],
    ) -> Result<Vec<Vec<f64>>, CliError> {
        let last = grasp_rows
            .last()
            .ok_or_else(|| CliError::Model("an empty grasp chunk".into()))?;
        place_chunk(&self.task, state, last, grasp, place).map_err(sim)
    }

    /// The camera's view after the grasp chunk: the chunk is executed (padded with its last
    /// row to a full episode; execution is causal, so frame 8 does not depend on the padding).
    pub fn frame_after_grasp(
        &self,
        state: &SimState,
        grasp_rows: &[Vec<f64>],
    ) -> Result<RgbImage, CliError> {
        let mut padded = grasp_rows.to_vec();
        let last = padded[padded.len() - 1].clone();
        while padded.len() < pelican_sim::tasks::STEPS {
            padded.push(last.clone());
        }
        let exec = execute(&self.task, state, &padded).map_err(sim)?;
        self.task
            .renderer()
            .render(&exec.states[GRASP_CHUNK_ROWS])
            .map_err(sim)
    }

    /// The simulator's frames (17, the first included) of `rows` executed from `state`, and
    /// whether they succeed.
    pub fn render_rows(
        &self,
        state: &SimState,
        rows: &[Vec<f64>],
    ) -> Result<(Vec<RgbImage>, bool), CliError> {
        let exec = execute(&self.task, state, rows).map_err(sim)?;
        let frames = exec
            .states
            .iter()
            .map(|s| self.task.renderer().render(s))
            .collect::<Result<Vec<_>, _>>()
            .map_err(sim)?;
        Ok((frames, exec.outcome.success))
    }

    /// Closed-loop episodes of `policy` from `starts`, the policy seeing the simulator's
    /// frames: decisions drawn from the policy (`stochastic`) or its means.
    pub fn episodes(
        &self,
        policy: &PlanPolicy,
        starts: &[Start],
        stochastic: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<SimEpisode>, CliError> {
        let first: Vec<&[u8]> = starts.iter().map(|s| s.frame.as_raw().as_slice()).collect();
        let (grasps, grasp_lp) = decide(policy, &first, Phase::Grasp, stochastic, rng)?;
        let mut rows = Vec::with_capacity(starts.len());
        let mut mids = Vec::with_capacity(starts.len());
        for (s, g) in starts.iter().zip(&grasps) {
            let r = self.grasp_rows(&s.state, *g)?;
            mids.push(self.frame_after_grasp(&s.state, &r)?);
            rows.push(r);
        }
        let second: Vec<&[u8]> = mids.iter().map(|m| m.as_raw().as_slice()).collect();
        let (places, place_lp) = decide(policy, &second, Phase::Place, stochastic, rng)?;
        let mut out = Vec::with_capacity(starts.len());
        for (i, s) in starts.iter().enumerate() {
            let mut chunk = rows[i].clone();
            chunk.extend(self.place_rows(&s.state, &rows[i], grasps[i], places[i])?);
            let outcome = execute(&self.task, &s.state, &chunk).map_err(sim)?.outcome;
            let cube = self.target_cube(&s.state);
            out.push(SimEpisode {
                decisions: decisions(
                    (&s.frame, grasps[i], grasp_lp[i]),
                    (&mids[i], places[i], place_lp[i]),
                ),
                success: outcome.success,
                grasp_miss: (grasps[i][0] - cube[0]).hypot(grasps[i][1] - cube[1]),
            });
        }
        Ok(out)
    }
}

/// An episode's two decisions from (frame seen, action, its log-probability) each.
pub fn decisions(
    grasp: (&RgbImage, [f64; 2], f64),
    place: (&RgbImage, [f64; 2], f64),
) -> [Decision; 2] {
    [grasp, place].map(|(frame, action, old_log_prob)| Decision {
        frame: frame.as_raw().clone(),
        action,
        old_log_prob,
    })
}

/// The policy's decisions on `frames` with their log-probabilities (0 for the means).
pub fn decide(
    policy: &PlanPolicy,
    frames: &[&[u8]],
    phase: Phase,
    stochastic: bool,
    rng: &mut ChaCha8Rng,
) -> Result<(Vec<[f64; 2]>, Vec<f64>), CliError> {
    let x = policy.frames(frames).map_err(policy_error)?;
    if stochastic {
        policy.sample(&x, phase, rng).map_err(policy_error)
    } else {
        let means = policy.act_mean(&x, phase).map_err(policy_error)?;
        let zeros = vec![0.0; means.len()];
        Ok((means, zeros))
    }
}
