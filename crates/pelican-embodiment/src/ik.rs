//! Damped-least-squares inverse kinematics and Cartesian retargeting between robots (report
//! Sec. 4.9, "Robot-embodiment OOD": the source robot's end-effector pose trajectory is
//! extracted and IK is solved for each target robot, giving embodiment-specific joint
//! trajectories that are then packed into unified values and rendered).
//!
//! Each iteration solves dq = J^T (J J^T + lambda^2 I)^-1 e with the geometric Jacobian J of
//! the end-effector link in the root frame and the 6-d error e = [p* - p; w * log(R* R^T)],
//! limits the step, and keeps joints inside their URDF limits. Mimic joints add their
//! multiplier times their column to the master's column.

use nalgebra::{Isometry3, Matrix6, Matrix6xX, Vector3, Vector6};

use crate::error::{EmbodimentError, Result, invalid};
use crate::layout::Side;
use crate::registry::Robot;
use crate::urdf_model::{Clamp, JointKind, KinematicModel};

/// Solver settings.
#[derive(Debug, Clone, PartialEq)]
pub struct IkOptions {
    /// Iteration cap per target.
    pub max_iterations: usize,
    /// Damping lambda of the least-squares step.
    pub damping: f64,
    /// Converged when the position error is below this (m) ...
    pub position_tolerance: f64,
    /// ... and the rotation error below this (rad).
    pub rotation_tolerance: f64,
    /// Metres per radian in the error vector (weight of orientation against position).
    pub rotation_weight: f64,
    /// Largest change of any joint in one iteration (rad or m).
    pub max_step: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 300,
            damping: 0.02,
            position_tolerance: 1e-4,
            rotation_tolerance: 1e-3,
            rotation_weight: 0.2,
            max_step: 0.2,
        }
    }
}

/// Result of one IK solve.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IkSolution {
    /// Joint values in URDF joint order.
    pub joints: Vec<f64>,
    /// Remaining position error (m).
    pub position_error: f64,
    /// Remaining rotation error (rad).
    pub rotation_error: f64,
    /// Iterations used.
    pub iterations: usize,
    /// Whether both tolerances were met.
    pub converged: bool,
}

fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    (dp, dr)
}

/// Geometric Jacobian (6 x dof, linear rows first) of `link` for link poses `poses`.
fn jacobian(model: &KinematicModel, link: usize, poses: &[Isometry3<f64>]) -> Matrix6xX<f64> {
    let mut jac = Matrix6xX::zeros(model.dof());
    let p_ee = poses[link].translation.vector;
    let mut current = link;
    while let Some(joint) = model.parent_joint(current) {
        let (column, scale) = match (joint.actuated, joint.mimic) {
            (Some(a), _) => (Some(a), 1.0),
            (None, Some(m)) => (Some(m.master), m.multiplier),
            (None, None) => (None, 0.0),
        };
        if let Some(a) = column {
            let frame = &poses[joint.child];
            let axis = frame.rotation * joint.axis.into_inner();
            let (lin, ang) = match joint.kind {
                JointKind::Revolute | JointKind::Continuous => {
                    (axis.cross(&(p_ee - frame.translation.vector)), axis)
                }
                JointKind::Prismatic => (axis, Vector3::zeros()),
                JointKind::Fixed => (Vector3::zeros(), Vector3::zeros()),
            };
            for r in 0..3 {
                jac[(r, a)] += scale * lin[r];
                jac[(r + 3, a)] += scale * ang[r];
            }
        }
        current = joint.parent;
    }
    jac
}

/// Solves IK for the pose of `link` (root frame), starting from `seed` (URDF joint order,
/// inside the limits).
pub fn solve_ik(
    model: &KinematicModel,
    link: usize,
    target: &Isometry3<f64>,
    seed: &[f64],
    options: &IkOptions,
) -> Result<IkSolution> {
    if link >= model.link_names().len() {
        return Err(invalid("link", format!("link index {link} out of range")));
    }
    if !(options.damping >= 0.0 && options.max_step > 0.0 && options.rotation_weight >= 0.0) {
        return Err(invalid(
            "options",
            "damping and rotation_weight must be >= 0, max_step > 0",
        ));
    }
    let mut q = seed.to_vec();
    model.check_row(0, &mut q, Clamp::Reject)?;
    let limits: Vec<Option<(f64, f64)>> =
        (0..model.dof()).map(|a| model.actuated_limits(a)).collect();
    let w = options.rotation_weight;
    let mut poses = Vec::new();
    let mut iterations = 0;
    loop {
        model.forward_into(&q, &mut poses)?;
        let (dp, dr) = pose_error(target, &poses[link]);
        let (pos_err, rot_err) = (dp.norm(), dr.norm());
        let converged =
            pos_err < options.position_tolerance && rot_err < options.rotation_tolerance;
        if converged || iterations >= options.max_iterations {
            return Ok(IkSolution {
                joints: q,
                position_error: pos_err,
                rotation_error: rot_err,
                iterations,
                converged,
            });
        }
        let mut jac = jacobian(model, link, &poses);
        for r in 3..6 {
            jac.row_mut(r).scale_mut(w);
        }
        let e = Vector6::new(dp.x, dp.y, dp.z, w * dr.x, w * dr.y, w * dr.z);
        let jjt = &jac * jac.transpose() + Matrix6::identity() * options.damping.powi(2);
        let Some(y) = jjt.lu().solve(&e) else {
            return Err(EmbodimentError::InvalidArgument {
                field: "ik",
                message: "singular damped system (use damping > 0)".into(),
            });
        };
        let mut dq = jac.transpose() * y;
        let largest = dq.amax();
        if largest > options.max_step {
            dq *= options.max_step / largest;
        }
        for (a, value) in q.iter_mut().enumerate() {
            *value += dq[a];
            if let Some((lo, hi)) = limits[a] {
                *value = value.clamp(lo, hi);
            }
        }
        iterations += 1;
    }
}

/// Per-frame convergence report of a retargeting.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RetargetFrame {
    /// Remaining position error (m).
    pub position_error: f64,
    /// Remaining rotation error (rad).
    pub rotation_error: f64,
    /// Iterations used.
    pub iterations: usize,
    /// Whether both tolerances were met.
    pub converged: bool,
}

/// A retargeted trajectory.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Retargeted {
    /// Target rows in URDF joint order.
    pub rows: Vec<Vec<f64>>,
    /// One report per frame.
    pub frames: Vec<RetargetFrame>,
}

/// How a source trajectory maps onto a target robot.
#[derive(Debug, Clone)]
pub struct RetargetSpec<'a> {
    /// End-effector link of the source robot.
    pub source_link: &'a str,
    /// End-effector link of the target robot.
    pub target_link: &'a str,
    /// Target root frame from source root frame (where the target stands relative to the
    /// source's base).
    pub target_from_source: Isometry3<f64>,
    /// Source side whose gripper opening is copied (None: leave the target's grippers at
    /// their seed values).
    pub gripper_side: Option<Side>,
    /// Initial configuration of the target (URDF joint order); later frames are warm-started
    /// from the previous solution.
    pub seed: Vec<f64>,
}

fn link_of(robot: &Robot, name: &str) -> Result<usize> {
    robot
        .model()
        .link_index(name)
        .ok_or_else(|| EmbodimentError::InvalidArgument {
            field: "link",
            message: format!("{} has no link {name:?}", robot.name()),
        })
}

/// Retargets source rows (URDF joint order) to the target robot by matching the end-effector
/// pose frame by frame; the gripper opening is copied across when asked.
pub fn retarget(
    source: &Robot,
    source_rows: &[Vec<f64>],
    target: &Robot,
    spec: &RetargetSpec<'_>,
    options: &IkOptions,
) -> Result<Retargeted> {
    let src_link = link_of(source, spec.source_link)?;
    let dst_link = link_of(target, spec.target_link)?;
    let mut seed = spec.seed.clone();
    let mut rows = Vec::with_capacity(source_rows.len());
    let mut frames = Vec::with_capacity(source_rows.len());
    for (i, row) in source_rows.iter().enumerate() {
        let mut q_src = row.clone();
        source.model().check_row(i, &mut q_src, Clamp::Reject)?;
        let poses = source.model().forward(&q_src)?;
        let goal = spec.target_from_source * poses[src_link];
        let solution = solve_ik(target.model(), dst_link, &goal, &seed, options)?;
        let mut q = solution.joints.clone();
        if let Some(side) = spec.gripper_side
            && let Some(g) = source.mapping().opening_from_native(side, &q_src)
        {
            copy_opening(target, &mut q, g);
        }
        frames.push(RetargetFrame {
            position_error: solution.position_error,
            rotation_error: solution.rotation_error,
            iterations: solution.iterations,
            converged: solution.converged,
        });
        seed = q.clone();
        rows.push(q);
    }
    Ok(Retargeted { rows, frames })
}

/// Sets every gripper of `robot` in `q` (URDF joint order) to normalised opening `g`.
fn copy_opening(robot: &Robot, q: &mut [f64], g: f64) {
    for (value, &slot) in q.iter_mut().zip(robot.mapping().joint_slots()) {
        if let Some(crate::layout::SlotTarget::Gripper { closed, open, .. }) =
            robot.mapping().slot(slot)
        {
            *value = closed + g.clamp(0.0, 1.0) * (open - closed);
        }
    }
}
