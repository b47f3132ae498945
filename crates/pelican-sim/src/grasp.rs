//! Kinematic grasping. The robot is kinematic: every commanded joint row is applied exactly
//! (clamped to the URDF limits, which a real arm cannot leave either). Objects move only
//! through grasps:
//!
//! - **Attach.** On the step where a gripper *closes* (its normalised opening drops from at
//!   least [`CLOSED_BELOW`] = 0.5 to below it), the nearest free cube whose centre lies within
//!   [`GRASP_XY`] = 0.025 m horizontally and [`GRASP_Z`] = 0.03 m vertically of the TCP
//!   (the point between the fingertips) attaches to that gripper. 0.025 m is a little under
//!   half the cube edge: a TCP further off would close a finger on the cube's edge or miss it
//!   entirely. 0.03 m vertically is half the cube: above that the fingers close over the top
//!   face. A gripper that is already closed never picks anything up.
//! - **Carry.** A held cube keeps the offset to the TCP it had when grasped (translation only:
//!   grasps are top-down with a fixed yaw, so cubes never rotate) and is pushed up so that it
//!   never sinks into the table, the plate or a cube below its centre.
//! - **Release.** When the gripper opens (opening back to at least [`CLOSED_BELOW`]) the cube is
//!   released and falls straight down onto the highest support under its footprint centre
//!   (table, plate or another cube's top). Cubes whose support was removed fall too.
//!
//! There are no contact dynamics: fingers and links pass through objects they do not hold.

use nalgebra::Isometry3;
use pelican_embodiment::{Clamp, Robot};

use crate::error::Result;
use crate::scene::{CUBE_HALF, Support};
use crate::state::{EffectorSpec, SimState, position};

/// A gripper counts as closed below this normalised opening (half its range).
pub const CLOSED_BELOW: f64 = 0.5;
/// Horizontal grasp tolerance between TCP and cube centre (m).
pub const GRASP_XY: f64 = 0.025;
/// Vertical grasp tolerance between TCP and cube centre (m).
pub const GRASP_Z: f64 = 0.03;
/// "Reached" milestone: the TCP came within twice the horizontal tolerance ...
pub const REACH_XY: f64 = 2.0 * GRASP_XY;
/// ... and twice the vertical tolerance of the cube centre.
pub const REACH_Z: f64 = 2.0 * GRASP_Z;

/// Applies one commanded row (URDF joint order) to the state: moves the robot, runs the
/// grasp / carry / release rules above and updates the milestones. The row must have the
/// robot's width and finite values (errors name row and joint); values outside the URDF
/// limits are clamped. Returns the applied row.
pub fn apply_row(
    robot: &Robot,
    specs: &[EffectorSpec],
    state: &mut SimState,
    row_index: usize,
    row: &[f64],
) -> Result<Vec<f64>> {
    let model = robot.model();
    state.check_shape(model.dof(), specs)?;
    let mut q = row.to_vec();
    model.check_row(row_index, &mut q, Clamp::Clamp)?;
    let poses: Vec<Isometry3<f64>> = model.forward(&q)?;
    for (e, spec) in specs.iter().enumerate() {
        let tcp = position(&poses[spec.tcp_link]);
        let opening = spec.opening(&q);
        let was_open = state.effectors[e].opening >= CLOSED_BELOW;
        let now_closed = opening < CLOSED_BELOW;
        state.effectors[e].tcp = tcp;
        state.effectors[e].opening = opening;
        match state.effectors[e].held {
            Some(i) if !now_closed => {
                state.scene.cubes[i].held_by = None;
                state.effectors[e].held = None;
            }
            Some(_) => {}
            None if was_open && now_closed => {
                if let Some(i) = graspable(state, tcp) {
                    let c = state.scene.cubes[i].centre;
                    state.effectors[e].held = Some(i);
                    state.effectors[e].grasp_offset = [c[0] - tcp[0], c[1] - tcp[1], c[2] - tcp[2]];
                    state.scene.cubes[i].held_by = Some(e);
                    state.milestones[i].grasped = true;
                }
            }
            None => {}
        }
    }
    // carry held cubes with their TCPs, never below the support under their centre
    for e in 0..specs.len() {
        if let Some(i) = state.effectors[e].held {
            let tcp = state.effectors[e].tcp;
            let off = state.effectors[e].grasp_offset;
            let (x, y) = (tcp[0] + off[0], tcp[1] + off[1]);
            let mut z = tcp[2] + off[2];
            let (_, top) = state.scene.support_under(
                x,
                y,
                state.scene.cubes[i].bottom().max(z - CUBE_HALF),
                i,
            );
            z = z.max(top + CUBE_HALF);
            state.scene.cubes[i].centre = [x, y, z];
            let rise = z - state.milestones[i].start_z;
            state.milestones[i].max_rise = state.milestones[i].max_rise.max(rise);
        }
    }
    state.scene.settle();
    for (i, cube) in state.scene.cubes.iter().enumerate() {
        if state
            .effectors
            .iter()
            .any(|s| near(s.tcp, cube.centre, REACH_XY, REACH_Z))
        {
            state.milestones[i].reached = true;
        }
    }
    state.joints.clone_from(&q);
    state.step += 1;
    Ok(q)
}

fn near(tcp: [f64; 3], c: [f64; 3], xy: f64, z: f64) -> bool {
    (c[0] - tcp[0]).hypot(c[1] - tcp[1]) <= xy && (c[2] - tcp[2]).abs() <= z
}

/// The nearest free cube within the grasp tolerance of `tcp`.
fn graspable(state: &SimState, tcp: [f64; 3]) -> Option<usize> {
    state
        .scene
        .cubes
        .iter()
        .enumerate()
        .filter(|(_, c)| c.held_by.is_none() && near(tcp, c.centre, GRASP_XY, GRASP_Z))
        .min_by(|(_, a), (_, b)| dist2(tcp, a.centre).total_cmp(&dist2(tcp, b.centre)))
        .map(|(i, _)| i)
}

fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

/// Whether cube `i` rests on `support` in `state` (free and settled on it).
pub fn rests_on(state: &SimState, i: usize, support: Support) -> bool {
    state.scene.resting_on(i) == Some(support)
}
