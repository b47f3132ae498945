//! The world state: the robot's joint configuration, the scene, each effector's gripper state
//! and what it holds, and per-cube milestones for the progress levels. `SimState` is plain
//! data and `Clone`, so the oracle can clone one initial state and execute every candidate
//! chunk from it; everything in it follows deterministically from the task seed and the
//! applied joint rows.

use nalgebra::Isometry3;
use pelican_embodiment::{Robot, Side};

use crate::error::{Result, SimError, invalid};
use crate::scene::Scene;

/// Static description of one gripper of a robot: the TCP link (between the fingertips) and the
/// gripper joint with its closed / open joint values.
#[derive(Debug, Clone, PartialEq)]
pub struct EffectorSpec {
    /// Side of the unified layout the gripper belongs to.
    pub side: Side,
    /// Link index of the TCP frame.
    pub tcp_link: usize,
    /// Index of the gripper joint in URDF joint order.
    pub gripper: usize,
    /// Gripper joint value when closed.
    pub closed: f64,
    /// Gripper joint value when fully open.
    pub open: f64,
    /// Indices (URDF joint order) of the arm joints of this side.
    pub arm: Vec<usize>,
}

impl EffectorSpec {
    /// Normalised opening (0 closed, 1 open) of this gripper in a row.
    pub fn opening(&self, q: &[f64]) -> f64 {
        ((q[self.gripper] - self.closed) / (self.open - self.closed)).clamp(0.0, 1.0)
    }

    /// Joint value for a normalised opening.
    pub fn joint_value(&self, opening: f64) -> f64 {
        self.closed + opening.clamp(0.0, 1.0) * (self.open - self.closed)
    }
}

/// Finds the grippers of a robot from its registry entry: for each side with a gripper, the
/// TCP is the link named `*tcp` attached to the same link (the hand) as the gripper joint.
pub fn effectors(robot: &Robot) -> Result<Vec<EffectorSpec>> {
    let model = robot.model();
    let mut out = Vec::new();
    for side in &robot.entry().sides {
        let Some(gripper) = &side.gripper else {
            continue;
        };
        let g = model.actuated_index(&gripper.joint).ok_or_else(|| {
            invalid(
                "robot",
                format!(
                    "{}: gripper joint {:?} is not actuated",
                    robot.name(),
                    gripper.joint
                ),
            )
        })?;
        let hand = model
            .joints()
            .iter()
            .find(|j| j.name == gripper.joint)
            .map(|j| j.parent)
            .ok_or_else(|| invalid("robot", format!("no joint {:?}", gripper.joint)))?;
        let tcp_link = (0..model.link_names().len())
            .find(|&l| {
                model.link_names()[l].ends_with("tcp")
                    && model.parent_joint(l).is_some_and(|j| j.parent == hand)
            })
            .ok_or_else(|| {
                invalid(
                    "robot",
                    format!(
                        "{}: no `*tcp` link on the hand of side {}",
                        robot.name(),
                        side.side.name()
                    ),
                )
            })?;
        let arm = side
            .arm
            .iter()
            .map(|name| {
                model
                    .actuated_index(name)
                    .ok_or_else(|| invalid("robot", format!("arm joint {name:?} is not actuated")))
            })
            .collect::<Result<Vec<_>>>()?;
        out.push(EffectorSpec {
            side: side.side,
            tcp_link,
            gripper: g,
            closed: gripper.closed,
            open: gripper.open,
            arm,
        });
    }
    if out.is_empty() {
        return Err(invalid(
            "robot",
            format!(
                "{} has no gripper; the reference world needs one",
                robot.name()
            ),
        ));
    }
    Ok(out)
}

/// Gripper state of one effector.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EffectorState {
    /// TCP position (m, robot base frame) at the current configuration.
    pub tcp: [f64; 3],
    /// Normalised opening at the current configuration.
    pub opening: f64,
    /// Cube being carried.
    pub held: Option<usize>,
    /// Cube centre minus TCP at the moment of grasping (carried rigidly in translation).
    pub grasp_offset: [f64; 3],
}

impl EffectorState {
    /// Whether the gripper counts as closed (opening below half its range).
    pub fn is_closed(&self) -> bool {
        self.opening < crate::grasp::CLOSED_BELOW
    }
}

/// Milestones of one cube over an episode, for the five-level progress.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CubeMilestones {
    /// Centre height at the start of the episode.
    pub start_z: f64,
    /// Some TCP came within [`crate::grasp::REACH_XY`] / [`crate::grasp::REACH_Z`] of it.
    pub reached: bool,
    /// It was grasped at some frame.
    pub grasped: bool,
    /// Largest rise of its centre above `start_z` while held (m).
    pub max_rise: f64,
}

/// The full world state.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SimState {
    /// Current joint row, URDF joint order (as applied: clamped to the URDF limits).
    pub joints: Vec<f64>,
    /// Objects.
    pub scene: Scene,
    /// One per gripper of the robot, in registry side order.
    pub effectors: Vec<EffectorState>,
    /// One per cube.
    pub milestones: Vec<CubeMilestones>,
    /// Control steps applied so far.
    pub step: usize,
}

impl SimState {
    /// A state at configuration `joints` with `scene` (cubes are settled onto their supports,
    /// grippers start holding nothing).
    pub fn new(
        robot: &Robot,
        specs: &[EffectorSpec],
        joints: Vec<f64>,
        mut scene: Scene,
    ) -> Result<Self> {
        let mut q = joints;
        robot
            .model()
            .check_row(0, &mut q, pelican_embodiment::Clamp::Reject)?;
        for cube in &mut scene.cubes {
            if cube.centre.iter().any(|v| !v.is_finite()) {
                return Err(invalid("scene.cubes", "cube centres must be finite"));
            }
            cube.held_by = None;
        }
        scene.settle();
        let poses = robot.model().forward(&q)?;
        let effectors = specs
            .iter()
            .map(|s| EffectorState {
                tcp: position(&poses[s.tcp_link]),
                opening: s.opening(&q),
                held: None,
                grasp_offset: [0.0; 3],
            })
            .collect();
        let milestones = scene
            .cubes
            .iter()
            .map(|c| CubeMilestones {
                start_z: c.centre[2],
                reached: false,
                grasped: false,
                max_rise: 0.0,
            })
            .collect();
        Ok(Self {
            joints: q,
            scene,
            effectors,
            milestones,
            step: 0,
        })
    }

    /// Whether effector `e` holds cube `i`.
    pub fn holds(&self, e: usize, i: usize) -> bool {
        self.effectors.get(e).is_some_and(|s| s.held == Some(i))
    }

    /// Checks that the state fits a robot with `specs` grippers and `dof` joints.
    pub fn check_shape(&self, dof: usize, specs: &[EffectorSpec]) -> Result<()> {
        if self.joints.len() != dof {
            return Err(SimError::InvalidArgument {
                field: "state.joints",
                message: format!(
                    "has {} values, the robot has {dof} joints",
                    self.joints.len()
                ),
            });
        }
        if self.effectors.len() != specs.len() || self.milestones.len() != self.scene.cubes.len() {
            return Err(invalid(
                "state",
                "effector or milestone count does not match the robot and scene",
            ));
        }
        Ok(())
    }
}

pub(crate) fn position(pose: &Isometry3<f64>) -> [f64; 3] {
    let t = pose.translation.vector;
    [t.x, t.y, t.z]
}
