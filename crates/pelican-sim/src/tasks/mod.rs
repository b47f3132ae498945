//! The tasks of the reference world. Each task fixes a robot, draws its initial conditions from
//! a seed (cube and plate positions, a small jitter of the start configuration), states an
//! instruction and a success / failure checklist for the evaluator, and checks a final state:
//! success (bool) and a five-level progress 0..=4 where 4 means success. Progress uses the
//! per-cube milestones of the episode (see [`crate::state::CubeMilestones`]):
//!
//! | task | 0 | 1 | 2 | 3 | 4 |
//! |---|---|---|---|---|---|
//! | `pick_place` | nothing | TCP reached the red cube | red cube grasped | red cube lifted >= 3 cm while held | resting on the plate, gripper open |
//! | `lift` | nothing | TCP reached the cube | grasped | lifted >= 3 cm while held | bottom >= 10 cm above the table and held at the last frame |
//! | `stack` | nothing | TCP reached the red cube | grasped | lifted >= 3 cm while held | red cube resting on the green one, gripper open |
//! | `bimanual_lift` | floor of the mean of the two arms' `lift` levels; 4 only when both arms succeed |||||
//!
//! Tasks with a place step fail when the cube ends elsewhere, is still held, or was never
//! grasped; `lift` fails when the cube is down or under 10 cm at the last frame.

mod bimanual_lift;
mod lift;
mod pick_place;
mod stack;

use pelican_embodiment::{Camera, Clamp, Registry, Robot};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Result, SimError, invalid};
use crate::render::{Renderer, scale_camera};
use crate::scene::Scene;
use crate::state::{EffectorSpec, SimState, effectors};

/// Name of the registry camera the reference world renders through.
pub const CAMERA: &str = "tabletop";
/// Frames per episode: frame 0 (the initial state) + 16 control steps.
pub const FRAMES: usize = 17;
/// Control steps per episode (one chunk).
pub const STEPS: usize = FRAMES - 1;
/// Nominal control rate of the 17-frame episodes (frames per second).
pub const FPS: f64 = 4.0;

/// The built-in tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    /// Panda: put the red cube on the plate.
    PickPlace,
    /// Panda: lift the red cube at least 10 cm.
    Lift,
    /// Panda: stack the red cube on the green cube.
    Stack,
    /// Piper bimanual: each arm lifts its own cube.
    BimanualLift,
}

impl TaskKind {
    /// All tasks.
    pub const ALL: [TaskKind; 4] = [
        TaskKind::PickPlace,
        TaskKind::Lift,
        TaskKind::Stack,
        TaskKind::BimanualLift,
    ];

    /// The task's name (`pick_place`, `lift`, `stack`, `bimanual_lift`).
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::PickPlace => "pick_place",
            TaskKind::Lift => "lift",
            TaskKind::Stack => "stack",
            TaskKind::BimanualLift => "bimanual_lift",
        }
    }

    /// Parses a task name.
    pub fn parse(name: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| SimError::UnknownTask {
                name: name.to_string(),
                known: Self::ALL.iter().map(|k| k.name()).collect(),
            })
    }

    /// Registry robot of the task.
    pub fn robot(self) -> &'static str {
        match self {
            TaskKind::PickPlace | TaskKind::Lift | TaskKind::Stack => "franka_panda",
            TaskKind::BimanualLift => "piper_bimanual",
        }
    }

    /// Instruction given to the evaluator and the world model.
    pub fn instruction(self) -> &'static str {
        match self {
            TaskKind::PickPlace => "put the red cube on the plate",
            TaskKind::Lift => "lift the red cube",
            TaskKind::Stack => "stack the red cube on the green cube",
            TaskKind::BimanualLift => {
                "lift the red cube with the left arm and the blue cube with the right arm"
            }
        }
    }

    /// Success criteria and failure modes, for the evaluator prompt.
    pub fn checklist(self) -> Checklist {
        let (success, failure): (&[&str], &[&str]) = match self {
            TaskKind::PickPlace => (
                &[
                    "the gripper closes on the red cube",
                    "the red cube is carried to the plate",
                    "at the end the red cube rests on the plate and the gripper is open",
                ],
                &[
                    "the gripper closes beside or above the cube and misses it",
                    "the cube is released off the plate",
                    "the cube is still held at the end",
                ],
            ),
            TaskKind::Lift => (
                &[
                    "the gripper closes on the red cube",
                    "at the end the red cube is held at least 10 cm above the table",
                ],
                &[
                    "the gripper closes beside or above the cube and misses it",
                    "the cube is dropped or not lifted high enough",
                ],
            ),
            TaskKind::Stack => (
                &[
                    "the gripper closes on the red cube",
                    "the red cube is carried above the green cube",
                    "at the end the red cube rests on top of the green cube and the gripper is open",
                ],
                &[
                    "the gripper closes beside or above the red cube and misses it",
                    "the red cube is released beside the green cube and falls to the table",
                    "the red cube is still held at the end",
                ],
            ),
            TaskKind::BimanualLift => (
                &[
                    "the left gripper closes on the red cube and the right gripper on the blue cube",
                    "at the end both cubes are held at least 10 cm above the table",
                ],
                &[
                    "either gripper misses its cube",
                    "either cube is not lifted high enough at the end",
                ],
            ),
        };
        Checklist {
            success: success.iter().map(|s| s.to_string()).collect(),
            failure: failure.iter().map(|s| s.to_string()).collect(),
        }
    }
}

impl std::fmt::Display for TaskKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

pub use pelican_data::Checklist;

/// Result of checking a final state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Outcome {
    /// Task success at the last frame.
    pub success: bool,
    /// Five-level progress 0..=4 (4 iff success).
    pub progress: u8,
}

/// What a scripted policy should do with one effector (the task's intent, before noise).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// Grasp `cube`, carry it over `target` and release it with its bottom on `surface` (z).
    Place {
        /// Cube index.
        cube: usize,
        /// Target centre (x, y).
        target: [f64; 2],
        /// Height of the surface to put it on.
        surface: f64,
        /// Scale of the policy's place error for this goal (1 = as configured; stacking on a
        /// 6 cm cube is done more carefully than placing on a 16 cm plate).
        precision: f64,
    },
    /// Grasp `cube` and hold its centre at `height` (z) until the end.
    Lift {
        /// Cube index.
        cube: usize,
        /// Target height of the cube centre.
        height: f64,
    },
}

/// A task bound to its robot and to the rendering camera.
#[derive(Debug, Clone)]
pub struct Task {
    kind: TaskKind,
    robot: Robot,
    effectors: Vec<EffectorSpec>,
    renderer: Renderer,
    home: Vec<f64>,
}

/// Uniform draw in [lo, hi).
pub(crate) fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// Stream ids separating the random draws of one seed.
pub(crate) const STREAM_SCENE: u64 = 0x5CE4E;

/// A ChaCha8 generator for (seed, stream): independent streams from one seed.
pub(crate) fn rng_for(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

impl Task {
    /// Loads the task's robot from `registry` and renders through its `tabletop` camera at the
    /// camera's own resolution (64x64 for the bundled robots).
    pub fn new(kind: TaskKind, registry: &Registry) -> Result<Self> {
        let robot = registry.get(kind.robot())?.clone();
        let camera = robot.camera(CAMERA)?.clone();
        Self::with_camera(kind, robot, &camera)
    }

    /// [`Task::new`] over the bundled `robots/` registry.
    pub fn bundled(kind: TaskKind) -> Result<Self> {
        let registry = Registry::load(&pelican_embodiment::registry::bundled_robots_dir())?;
        Self::new(kind, &registry)
    }

    /// The same task rendered at `width` x `height` (intrinsics rescaled, see
    /// [`scale_camera`]).
    pub fn with_resolution(&self, width: u32, height: u32) -> Result<Self> {
        let camera = scale_camera(self.camera(), width, height)?;
        Self::with_camera(self.kind, self.robot.clone(), &camera)
    }

    /// A task for `robot` (which must be the task's robot) rendered through `camera`.
    pub fn with_camera(kind: TaskKind, robot: Robot, camera: &Camera) -> Result<Self> {
        if robot.name() != kind.robot() {
            return Err(invalid(
                "robot",
                format!("task {kind} runs on {}, got {}", kind.robot(), robot.name()),
            ));
        }
        let effectors = effectors(&robot)?;
        let renderer = Renderer::new(&robot, camera)?;
        let home = crate::policy::home_configuration(&robot, &effectors, kind)?;
        Ok(Self {
            kind,
            robot,
            effectors,
            renderer,
            home,
        })
    }

    /// Which task.
    pub fn kind(&self) -> TaskKind {
        self.kind
    }

    /// Task name.
    pub fn name(&self) -> &'static str {
        self.kind.name()
    }

    /// Instruction text.
    pub fn instruction(&self) -> &'static str {
        self.kind.instruction()
    }

    /// Success criteria and failure modes.
    pub fn checklist(&self) -> Checklist {
        self.kind.checklist()
    }

    /// The robot.
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// The grippers of the robot.
    pub fn effectors(&self) -> &[EffectorSpec] {
        &self.effectors
    }

    /// The renderer (and through it the camera).
    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// The rendering camera.
    pub fn camera(&self) -> &Camera {
        self.renderer.camera()
    }

    /// The nominal start configuration (TCPs above the workspace, grippers open, top-down).
    pub fn home(&self) -> &[f64] {
        &self.home
    }

    /// The initial state of episode `seed`: the task's scene drawn from the seed and the home
    /// configuration with every arm joint jittered by up to +-0.03 rad.
    pub fn initial_state(&self, seed: u64) -> Result<SimState> {
        let mut rng = rng_for(seed, STREAM_SCENE);
        let scene = match self.kind {
            TaskKind::PickPlace => pick_place::scene(&mut rng),
            TaskKind::Lift => lift::scene(&mut rng),
            TaskKind::Stack => stack::scene(&mut rng),
            TaskKind::BimanualLift => bimanual_lift::scene(&mut rng),
        };
        let mut q = self.home.clone();
        for spec in &self.effectors {
            for &a in &spec.arm {
                q[a] += uniform(&mut rng, -0.03, 0.03);
            }
        }
        self.robot.model().check_row(0, &mut q, Clamp::Clamp)?;
        SimState::new(&self.robot, &self.effectors, q, scene)
    }

    /// Success and progress of a state (normally the last frame of an episode).
    pub fn check(&self, state: &SimState) -> Outcome {
        match self.kind {
            TaskKind::PickPlace => pick_place::check(state),
            TaskKind::Lift => lift::check(state),
            TaskKind::Stack => stack::check(state),
            TaskKind::BimanualLift => bimanual_lift::check(state),
        }
    }

    /// What each effector should do from `state` (one goal per effector).
    pub fn goals(&self, state: &SimState) -> Vec<Goal> {
        match self.kind {
            TaskKind::PickPlace => pick_place::goals(state),
            TaskKind::Lift => lift::goals(state),
            TaskKind::Stack => stack::goals(state),
            TaskKind::BimanualLift => bimanual_lift::goals(state),
        }
    }
}

/// Progress of a grasp-and-lift of cube `i` by any effector: 0 nothing, 1 reached, 2 grasped,
/// 3 lifted >= 3 cm while held (levels 0..=3; level 4 is the task's own success).
pub(crate) fn grasp_progress(state: &SimState, i: usize) -> u8 {
    let Some(m) = state.milestones.get(i) else {
        return 0;
    };
    if m.max_rise >= 0.03 {
        3
    } else if m.grasped {
        2
    } else if m.reached {
        1
    } else {
        0
    }
}

/// Rejection-samples positions in a box with pairwise distance >= `min_dist` (bounded tries;
/// the boxes are large enough that the fallback, the last draw, is never needed in practice).
pub(crate) fn spread_points(
    rng: &mut ChaCha8Rng,
    boxes: &[([f64; 2], [f64; 2])],
    min_dist: f64,
) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = Vec::with_capacity(boxes.len());
    for (xr, yr) in boxes {
        let mut p = [0.0; 2];
        for _ in 0..200 {
            p = [uniform(rng, xr[0], xr[1]), uniform(rng, yr[0], yr[1])];
            if out
                .iter()
                .all(|o| (o[0] - p[0]).hypot(o[1] - p[1]) >= min_dist)
            {
                break;
            }
        }
        out.push(p);
    }
    out
}

pub(crate) fn empty_scene() -> Scene {
    Scene {
        cubes: Vec::new(),
        plate: None,
    }
}
