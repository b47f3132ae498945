//! Scripted example motions for demos, examples and benchmarks: a Panda pick planned through
//! Cartesian waypoints with IK, and a joint-space bimanual motion. They give the renderer and
//! the retargeting realistic trajectories without any recorded data.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::error::{EmbodimentError, Result};
use crate::ik::{IkOptions, solve_ik};
use crate::layout::{GRIPPER_OFFSET, UNIFIED_DIM, UnifiedRow};
use crate::registry::Robot;
use crate::urdf_model::Clamp;

/// A planned motion in URDF joint order.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedMotion {
    /// Rows in URDF joint order.
    pub rows: Vec<Vec<f64>>,
    /// Worst IK position error over the frames (m).
    pub worst_position_error: f64,
}

/// Poses between `a` and `b`: `n` steps, excluding `a`, including `b` (lerp + slerp).
pub fn cartesian_segment(a: &Isometry3<f64>, b: &Isometry3<f64>, n: usize) -> Vec<Isometry3<f64>> {
    (1..=n)
        .map(|i| {
            let t = i as f64 / n as f64;
            let p = a.translation.vector.lerp(&b.translation.vector, t);
            let r = a.rotation.slerp(&b.rotation, t);
            Isometry3::from_parts(Translation3::from(p), r)
        })
        .collect()
}

/// Panda home configuration (FCI "ready" pose) with the gripper open.
pub const PANDA_HOME: [f64; 8] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04];

/// A top-down pick of a block at (0.55, 0.15) m: approach, descend, close, lift, carry.
/// 41 frames; the TCP (`panda_tcp`) follows Cartesian waypoints solved with IK.
pub fn panda_pick(robot: &Robot) -> Result<PlannedMotion> {
    let model = robot.model();
    let tcp = model
        .link_index("panda_tcp")
        .ok_or_else(|| EmbodimentError::InvalidArgument {
            field: "robot",
            message: format!("{} has no link panda_tcp", robot.name()),
        })?;
    let gripper = model
        .actuated_index("panda_finger_joint1")
        .unwrap_or(model.dof() - 1);
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_4);
    let at = |x: f64, y: f64, z: f64| Isometry3::from_parts(Translation3::new(x, y, z), down);
    let start = model.forward(&PANDA_HOME)?[tcp];
    // (target pose, frames to reach it, opening at the end of the segment)
    let plan = [
        (at(0.55, 0.15, 0.30), 10, 1.0),
        (at(0.55, 0.15, 0.12), 8, 1.0),
        (at(0.55, 0.15, 0.12), 6, 0.0),
        (at(0.55, 0.15, 0.35), 8, 0.0),
        (at(0.40, -0.20, 0.35), 8, 0.0),
    ];
    let mut rows = vec![PANDA_HOME.to_vec()];
    let mut worst: f64 = 0.0;
    let mut pose = start;
    let mut opening = 1.0;
    let options = IkOptions::default();
    for (target, frames, end_opening) in plan {
        for (i, goal) in cartesian_segment(&pose, &target, frames).iter().enumerate() {
            let seed = rows.last().cloned().unwrap_or_else(|| PANDA_HOME.to_vec());
            let solution = solve_ik(model, tcp, goal, &seed, &options)?;
            worst = worst.max(solution.position_error);
            let mut q = solution.joints;
            let g = opening + (end_opening - opening) * (i + 1) as f64 / frames as f64;
            q[gripper] = 0.04 * g;
            rows.push(q);
        }
        pose = target;
        opening = end_opening;
    }
    Ok(PlannedMotion {
        rows,
        worst_position_error: worst,
    })
}

/// A smooth joint-space motion of every used arm slot of a (typically bimanual) robot, with
/// each gripper closing and reopening, as unified rows. Joint values swing around the middle
/// of each joint's range by a quarter of the range; the two sides move in opposite phase.
pub fn bimanual_wave(robot: &Robot, frames: usize) -> Result<Vec<UnifiedRow>> {
    if frames < 2 {
        return Err(crate::error::invalid(
            "frames",
            format!("need at least 2, got {frames}"),
        ));
    }
    let model = robot.model();
    let mapping = robot.mapping();
    let mut rows = Vec::with_capacity(frames);
    for t in 0..frames {
        let phase = t as f64 / (frames - 1) as f64 * std::f64::consts::TAU;
        // values per actuated joint, already in unified units (opening for grippers)
        let mut q = vec![0.0; model.dof()];
        for (a, &slot) in mapping.joint_slots().iter().enumerate() {
            let side_phase = if slot < UNIFIED_DIM / 2 {
                0.0
            } else {
                std::f64::consts::PI
            };
            if slot % (UNIFIED_DIM / 2) == GRIPPER_OFFSET {
                // the unified gripper slot holds the normalised opening itself
                q[a] = 0.5 + 0.5 * (phase + side_phase).cos();
                continue;
            }
            let (lo, hi) = model.actuated_limits(a).unwrap_or((-1.0, 1.0));
            let mid = 0.5 * (lo + hi);
            let amp = 0.25 * (hi - lo).min(2.0);
            q[a] = mid + amp * (phase + side_phase + a as f64 * 0.7).sin();
        }
        let mut row = [0.0; UNIFIED_DIM];
        for (a, &slot) in mapping.joint_slots().iter().enumerate() {
            row[slot] = q[a];
        }
        // validate through Psi (limits, opening range) so the motion is a legal input
        mapping.unpack_row(model, t, &row, Clamp::Reject)?;
        rows.push(row);
    }
    Ok(rows)
}
