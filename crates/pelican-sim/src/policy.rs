//! Scripted policies. A policy sees the initial state of an episode and emits one chunk: the 16
//! commanded joint rows of the episode (the world model predicts the whole episode from frame
//! 0, so a chunk is open-loop). The script plans Cartesian TCP waypoints with a top-down grasp
//! orientation and solves damped-least-squares IK ([`pelican_embodiment::ik::solve_ik`]) for
//! each row, warm-started from the previous row:
//!
//! | rows | pick-and-place goals | lift goals |
//! |---|---|---|
//! | 1-3 | above the grasp point (TCP z 0.20 m) | same |
//! | 4-5 | descend to the grasp point | same |
//! | 6 | close the gripper | same |
//! | 7-8 | lift to the carry height | 7-9: lift to the lift height |
//! | 9-11 | move above the target | 10-16: hold |
//! | 12-13 | descend until the cube is 1 cm above the surface | |
//! | 14 | open the gripper | |
//! | 15-16 | retreat up | |
//!
//! [`PolicyParams`] are the noise and bias knobs that make policies of graded quality: a grasp
//! offset (bias along +x and per-axis Gaussian spread) around the 2.5 cm grasp tolerance, so
//! that near-miss grasps are the main failure mode, a vertical grasp error, a place offset,
//! per-row joint noise, a carry-height error, a chance of closing one row too early or too late
//! (the TCP is then 8-10 cm above the cube and misses), and a chance of dropping the cube.
//! [`checkpoints`] are five such policies, `ckpt_1` (weakest) to `ckpt_5`; the
//! [`CandidateSampler`] is a stochastic policy of moderate quality for Best-of-N whose
//! candidates draw independent noise from (seed, candidate index); [`oracle`] executes every
//! candidate from a cloned state and reports which succeed.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use pelican_embodiment::ik::{IkOptions, solve_ik};
use pelican_embodiment::{Clamp, Robot};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::episode::execute;
use crate::error::{Result, SimError, invalid};
use crate::grasp::GRASP_XY;
use crate::scene::CUBE_HALF;
use crate::state::{EffectorSpec, SimState};
use crate::tasks::{Goal, Outcome, STEPS, Task, TaskKind, rng_for};

/// TCP height above the grasp point on approach and retreat (m).
pub const APPROACH_Z: f64 = 0.20;
/// TCP height while carrying a cube to its target (m).
pub const CARRY_Z: f64 = 0.22;
/// Gap between the carried cube's bottom and the target surface at release (m).
pub const RELEASE_GAP: f64 = 0.01;

/// Noise and bias knobs of a scripted policy (lengths in m, angles in rad).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PolicyParams {
    /// Constant grasp offset along +x (towards the camera).
    pub grasp_bias: f64,
    /// Per-axis (x, y) standard deviation of the grasp offset.
    pub grasp_std: f64,
    /// Standard deviation of the grasp height.
    pub grasp_z_std: f64,
    /// Per-axis standard deviation of the place point.
    pub place_std: f64,
    /// Standard deviation of the carry / lift height.
    pub height_std: f64,
    /// Per-row Gaussian noise on every arm joint.
    pub joint_noise_std: f64,
    /// Probability that the gripper closes one row early or late (then it misses).
    pub close_slip_prob: f64,
    /// Probability that the gripper opens while carrying (drops the cube).
    pub drop_prob: f64,
    /// Draw the grasp offset with a magnitude uniform in [0.8, 1.3] x the grasp tolerance
    /// (contact-boundary data for the world model) instead of from bias and spread.
    pub near_miss: bool,
}

impl PolicyParams {
    /// A noise-free policy (the script as planned).
    pub const EXACT: PolicyParams = PolicyParams {
        grasp_bias: 0.0,
        grasp_std: 0.0,
        grasp_z_std: 0.0,
        place_std: 0.0,
        height_std: 0.0,
        joint_noise_std: 0.0,
        close_slip_prob: 0.0,
        drop_prob: 0.0,
        near_miss: false,
    };

    fn check(&self) -> Result<()> {
        let lengths = [
            ("policy.grasp_bias", self.grasp_bias),
            ("policy.grasp_std", self.grasp_std),
            ("policy.grasp_z_std", self.grasp_z_std),
            ("policy.place_std", self.place_std),
            ("policy.height_std", self.height_std),
            ("policy.joint_noise_std", self.joint_noise_std),
        ];
        for (field, v) in lengths {
            if !(v.is_finite() && v.abs() <= 0.5) {
                return Err(invalid(
                    field,
                    format!("must be finite and within +-0.5, got {v}"),
                ));
            }
        }
        for (field, v) in [
            ("policy.close_slip_prob", self.close_slip_prob),
            ("policy.drop_prob", self.drop_prob),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(invalid(field, format!("must be within [0, 1], got {v}")));
            }
        }
        Ok(())
    }
}

/// A policy with a name (the names index `policy` in the dataset).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct NamedPolicy {
    /// `ckpt_1` .. `ckpt_5`, `candidate_sampler` or `near_miss`.
    pub name: String,
    /// Its knobs.
    pub params: PolicyParams,
}

impl NamedPolicy {
    /// The chunk this policy emits for episode `seed` from `state` (its noise stream is
    /// derived from the seed and the policy name, so two policies on one seed differ).
    pub fn act(&self, task: &Task, state: &SimState, seed: u64) -> Result<Vec<Vec<f64>>> {
        let mut rng = rng_for(seed, name_stream(&self.name));
        plan(task, state, &self.params, &mut rng)
    }
}

fn name_stream(name: &str) -> u64 {
    // FNV-1a: a fixed, platform-independent stream id per policy name
    name.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

const fn ckpt(
    grasp_bias: f64,
    grasp_std: f64,
    place_std: f64,
    close_slip_prob: f64,
    drop_prob: f64,
) -> PolicyParams {
    PolicyParams {
        grasp_bias,
        grasp_std,
        grasp_z_std: 0.006,
        place_std,
        height_std: 0.02,
        joint_noise_std: 0.004,
        close_slip_prob,
        drop_prob,
        near_miss: false,
    }
}

/// Knobs of `ckpt_1` .. `ckpt_5` (weakest first).
pub const CHECKPOINT_PARAMS: [PolicyParams; 5] = [
    ckpt(0.020, 0.020, 0.060, 0.12, 0.08),
    ckpt(0.016, 0.017, 0.050, 0.10, 0.06),
    ckpt(0.012, 0.014, 0.045, 0.07, 0.05),
    ckpt(0.008, 0.011, 0.035, 0.05, 0.03),
    ckpt(0.004, 0.008, 0.028, 0.03, 0.02),
];

/// Knobs of the Best-of-N candidate sampler (single-sample success roughly 35-50 %).
pub const SAMPLER_PARAMS: PolicyParams = ckpt(0.004, 0.018, 0.045, 0.06, 0.04);

/// Knobs of the near-miss policy of the dataset mix.
pub const NEAR_MISS_PARAMS: PolicyParams = PolicyParams {
    near_miss: true,
    ..ckpt(0.0, 0.0, 0.02, 0.0, 0.0)
};

/// The five checkpoints `ckpt_1` .. `ckpt_5`, weakest first.
pub fn checkpoints() -> Vec<NamedPolicy> {
    CHECKPOINT_PARAMS
        .iter()
        .enumerate()
        .map(|(i, p)| NamedPolicy {
            name: format!("ckpt_{}", i + 1),
            params: *p,
        })
        .collect()
}

/// Every named policy: the checkpoints, `candidate_sampler` and `near_miss` (the dataset mix).
pub fn all_policies() -> Vec<NamedPolicy> {
    let mut out = checkpoints();
    out.push(NamedPolicy {
        name: "candidate_sampler".into(),
        params: SAMPLER_PARAMS,
    });
    out.push(NamedPolicy {
        name: "near_miss".into(),
        params: NEAR_MISS_PARAMS,
    });
    out
}

/// A named policy by name.
pub fn policy_by_name(name: &str) -> Result<NamedPolicy> {
    let all = all_policies();
    all.iter()
        .find(|p| p.name == name)
        .cloned()
        .ok_or_else(|| SimError::UnknownPolicy {
            name: name.to_string(),
            known: all.iter().map(|p| p.name.clone()).collect(),
        })
}

/// A stochastic policy for Best-of-N, like a diffusion policy sampling M chunks independently:
/// candidate `index` for episode `seed` draws its own noise from (seed, index).
#[derive(Debug, Clone, PartialEq)]
pub struct CandidateSampler {
    /// The knobs every candidate is drawn with.
    pub params: PolicyParams,
}

impl Default for CandidateSampler {
    fn default() -> Self {
        Self {
            params: SAMPLER_PARAMS,
        }
    }
}

const STREAM_CANDIDATE: u64 = 0xCA4D_0000_0000;

impl CandidateSampler {
    /// Candidate `index` (16 joint rows) for episode `seed` from `state`.
    pub fn sample(
        &self,
        task: &Task,
        state: &SimState,
        seed: u64,
        index: u32,
    ) -> Result<Vec<Vec<f64>>> {
        let mut rng = rng_for(seed, STREAM_CANDIDATE + u64::from(index));
        plan(task, state, &self.params, &mut rng)
    }

    /// Candidates 0..m.
    pub fn sample_many(
        &self,
        task: &Task,
        state: &SimState,
        seed: u64,
        m: u32,
    ) -> Result<Vec<Vec<Vec<f64>>>> {
        (0..m).map(|i| self.sample(task, state, seed, i)).collect()
    }
}

/// Executes every candidate from a clone of `state` and reports each outcome (ground truth
/// for Best-of-N: which candidates would have succeeded).
pub fn oracle(task: &Task, state: &SimState, candidates: &[Vec<Vec<f64>>]) -> Result<Vec<Outcome>> {
    candidates
        .iter()
        .map(|c| execute(task, state, c).map(|e| e.outcome))
        .collect()
}

/// Standard normal draw (Box-Muller; no extra dependency).
pub(crate) fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Top-down TCP orientation of `robot`: TCP z along world -z, fingers closing along world y
/// (for the Piper-style arms turned by pi about z, which keeps their wrist roll mid-range).
pub fn top_down(robot: &Robot) -> UnitQuaternion<f64> {
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    if robot.name() == "franka_panda" {
        down
    } else {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI) * down
    }
}

/// IK settings per robot. The Panda (7-DoF) reaches a top-down TCP everywhere in the
/// workspace. The 6-DoF Piper-style arms reach it only near the table (their wrist pitch is
/// limited to +-1.22 rad), so their orientation is weighted low (5 mm per rad): the TCP
/// position is met (to < 1 mm at grasp heights, < 1 cm high above the table) and the gripper
/// tilts forward as far as the wrist needs when lifted.
fn ik_options(robot: &Robot) -> IkOptions {
    if robot.name() == "franka_panda" {
        IkOptions {
            max_iterations: 150,
            ..IkOptions::default()
        }
    } else {
        IkOptions {
            max_iterations: 200,
            rotation_weight: 0.005,
            ..IkOptions::default()
        }
    }
}

fn pose(robot: &Robot, p: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), top_down(robot))
}

/// Start TCP positions of the tasks' robots (above the workspace, in view of the camera).
fn home_tcp(kind: TaskKind, side: usize) -> [f64; 3] {
    match (kind, side) {
        (TaskKind::BimanualLift, 0) => [0.30, 0.16, 0.24],
        (TaskKind::BimanualLift, _) => [0.30, -0.16, 0.24],
        (TaskKind::PickPlace | TaskKind::Lift | TaskKind::Stack, _) => [0.42, 0.0, 0.32],
    }
}

/// IK seed from which the home configuration is solved.
fn ik_seed(robot: &Robot, effectors: &[EffectorSpec]) -> Vec<f64> {
    let model = robot.model();
    let mut q: Vec<f64> = (0..model.dof())
        .map(|a| {
            model
                .actuated_limits(a)
                .map_or(0.0, |(lo, hi)| 0.5 * (lo + hi))
        })
        .collect();
    if robot.name() == "franka_panda" {
        q[..7].copy_from_slice(&pelican_embodiment::motions::PANDA_HOME[..7]);
    } else {
        for e in effectors {
            // elbow-up configuration with the gripper pointing down (6-DoF Piper-style arms)
            let guess = [0.0, 1.3, -1.2, 0.0, 1.0, 0.0];
            for (k, &a) in e.arm.iter().enumerate() {
                q[a] = guess.get(k).copied().unwrap_or(0.0);
            }
        }
    }
    for e in effectors {
        q[e.gripper] = e.open;
    }
    let _ = model.check_row(0, &mut q, Clamp::Clamp);
    q
}

/// The task's nominal start configuration: every TCP at its home point, top-down, open.
pub fn home_configuration(
    robot: &Robot,
    effectors: &[EffectorSpec],
    kind: TaskKind,
) -> Result<Vec<f64>> {
    let mut q = ik_seed(robot, effectors);
    for (e, spec) in effectors.iter().enumerate() {
        let target = pose(robot, home_tcp(kind, e));
        let options = IkOptions {
            max_iterations: 1000,
            ..ik_options(robot)
        };
        let sol = solve_ik(robot.model(), spec.tcp_link, &target, &q, &options)?;
        if sol.position_error > 0.01 {
            return Err(invalid(
                "robot",
                format!(
                    "{}: home TCP {:?} unreachable (IK error {:.4} m)",
                    robot.name(),
                    home_tcp(kind, e),
                    sol.position_error
                ),
            ));
        }
        for &a in &spec.arm {
            q[a] = sol.joints[a];
        }
    }
    Ok(q)
}

/// One planned row of one effector: TCP target and normalised opening.
type Waypoint = ([f64; 3], f64);

fn lerp(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * t)
}

/// Appends `n` rows moving linearly from `from` to `to` (excluding `from`).
fn segment(out: &mut Vec<[f64; 3]>, from: [f64; 3], to: [f64; 3], n: usize) {
    for i in 1..=n {
        out.push(lerp(from, to, i as f64 / n as f64));
    }
}

/// The 16 waypoints of one effector for `goal`.
fn waypoints(
    state: &SimState,
    e: usize,
    goal: &Goal,
    p: &PolicyParams,
    rng: &mut ChaCha8Rng,
) -> Vec<Waypoint> {
    let start = state.effectors[e].tcp;
    let cube = match goal {
        Goal::Place { cube, .. } | Goal::Lift { cube, .. } => *cube,
    };
    let c = state
        .scene
        .cubes
        .get(cube)
        .map_or([0.5, 0.0, CUBE_HALF], |c| c.centre);
    let (ox, oy) = if p.near_miss {
        let r = GRASP_XY * (0.8 + 0.5 * rng.random::<f64>());
        let a = std::f64::consts::TAU * rng.random::<f64>();
        (r * a.cos(), r * a.sin())
    } else {
        (
            p.grasp_bias + p.grasp_std * normal(rng),
            p.grasp_std * normal(rng),
        )
    };
    let grasp = [c[0] + ox, c[1] + oy, c[2] + p.grasp_z_std * normal(rng)];
    let above = [grasp[0], grasp[1], APPROACH_Z];
    let height_noise = p.height_std * normal(rng);
    let slip = rng.random::<f64>() < p.close_slip_prob;
    let late = rng.random::<f64>() < 0.5;
    let drop = rng.random::<f64>() < p.drop_prob;
    let mut pts = Vec::with_capacity(STEPS);
    segment(&mut pts, start, above, 3);
    segment(&mut pts, above, grasp, 2);
    pts.push(grasp);
    // rows are 1-based in the docs; index r here is row r + 1
    let close_at = if slip { if late { 6 } else { 3 } } else { 5 };
    let (open_at, drop_at) = match goal {
        Goal::Place {
            target,
            surface,
            precision,
            ..
        } => {
            let lifted = [grasp[0], grasp[1], CARRY_Z + height_noise];
            // the script knows where it meant to grasp, so it aims the TCP at the target plus
            // that planned offset; what it does not know (joint noise) and its place error
            // remain
            let tx = target[0] + (grasp[0] - c[0]) + precision * p.place_std * normal(rng);
            let ty = target[1] + (grasp[1] - c[1]) + precision * p.place_std * normal(rng);
            let over = [tx, ty, CARRY_Z + height_noise];
            let down = [tx, ty, surface + CUBE_HALF + RELEASE_GAP];
            segment(&mut pts, grasp, lifted, 2);
            segment(&mut pts, lifted, over, 3);
            segment(&mut pts, over, down, 2);
            pts.push(down);
            segment(&mut pts, down, [tx, ty, APPROACH_Z], 2);
            (13, 8 + rng.random_range(0..3))
        }
        Goal::Lift { height, .. } => {
            let up = [grasp[0], grasp[1], height + height_noise];
            segment(&mut pts, grasp, up, 3);
            for _ in pts.len()..STEPS {
                pts.push(up);
            }
            (STEPS, 9 + rng.random_range(0..7))
        }
    };
    let open_at = if drop { drop_at } else { open_at };
    pts.into_iter()
        .enumerate()
        .map(|(r, x)| {
            (
                x,
                if r >= close_at && r < open_at {
                    0.0
                } else {
                    1.0
                },
            )
        })
        .collect()
}

/// One joint row that puts every effector's TCP at its target (top-down, see [`top_down`])
/// with its gripper at the given normalised opening, solved by IK warm-started from `seed`
/// (URDF joint order). `targets` has one (TCP position, opening) per effector of the task.
pub fn ik_row(task: &Task, seed: &[f64], targets: &[([f64; 3], f64)]) -> Result<Vec<f64>> {
    let model = task.robot().model();
    let specs = task.effectors();
    if targets.len() != specs.len() {
        return Err(invalid(
            "targets",
            format!(
                "one per effector: {} expected, got {}",
                specs.len(),
                targets.len()
            ),
        ));
    }
    if let Some((p, _)) = targets
        .iter()
        .find(|(p, g)| !(p.iter().all(|v| v.is_finite()) && g.is_finite()))
    {
        return Err(invalid("targets", format!("must be finite, got {p:?}")));
    }
    let options = ik_options(task.robot());
    let mut q = seed.to_vec();
    model.check_row(0, &mut q, Clamp::Clamp)?;
    for (spec, &(target, opening)) in specs.iter().zip(targets) {
        let sol = solve_ik(
            model,
            spec.tcp_link,
            &pose(task.robot(), target),
            &q,
            &options,
        )?;
        for &a in &spec.arm {
            q[a] = sol.joints[a];
        }
        q[spec.gripper] = spec.joint_value(opening);
    }
    Ok(q)
}

/// Plans the 16 joint rows of a chunk from `state` for `task` with knobs `p`.
pub fn plan(
    task: &Task,
    state: &SimState,
    p: &PolicyParams,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Vec<f64>>> {
    p.check()?;
    let model = task.robot().model();
    let specs = task.effectors();
    state.check_shape(model.dof(), specs)?;
    let goals = task.goals(state);
    let plans: Vec<Vec<Waypoint>> = goals
        .iter()
        .enumerate()
        .take(specs.len())
        .map(|(e, g)| waypoints(state, e, g, p, rng))
        .collect();
    let mut prev = state.joints.clone();
    let mut rows = Vec::with_capacity(STEPS);
    for r in 0..STEPS {
        let targets: Vec<Waypoint> = plans
            .iter()
            .map(|w| w.get(r).copied().unwrap_or(([0.0; 3], 1.0)))
            .collect();
        let mut q = ik_row(task, &prev, &targets)?;
        prev.clone_from(&q);
        if p.joint_noise_std > 0.0 {
            for spec in specs {
                for &a in &spec.arm {
                    q[a] += p.joint_noise_std * normal(rng);
                }
            }
        }
        model.check_row(r, &mut q, Clamp::Clamp)?;
        rows.push(q);
    }
    Ok(rows)
}
