//! `lift` (Panda): the red cube lies at a random place in the workspace (x 0.40..0.62 m,
//! y -0.20..0.20 m). Success: at the last frame the cube is held and its bottom face is at
//! least [`LIFT_HEIGHT`] above the table.

use rand_chacha::ChaCha8Rng;

use super::{Goal, Outcome, empty_scene, grasp_progress, spread_points};
use crate::scene::{Cube, CubeColour, Scene};
use crate::state::SimState;

/// Height of the cube's bottom above the table that counts as lifted (m).
pub const LIFT_HEIGHT: f64 = 0.10;
/// Centre height the scripted policy aims for (bottom at 0.17 m).
pub const LIFT_TARGET: f64 = 0.20;

pub(super) fn scene(rng: &mut ChaCha8Rng) -> Scene {
    let p = spread_points(rng, &[super::pick_place::AREA], 0.0);
    let mut scene = empty_scene();
    scene
        .cubes
        .push(Cube::on_table(CubeColour::Red, p[0][0], p[0][1]));
    scene
}

/// Whether effector `e` holds cube `i` lifted by at least [`LIFT_HEIGHT`].
pub(crate) fn lifted_by(state: &SimState, e: usize, i: usize) -> bool {
    state.holds(e, i) && state.scene.cubes[i].bottom() >= LIFT_HEIGHT - 1e-9
}

pub(super) fn check(state: &SimState) -> Outcome {
    let Some(red) = state.scene.cube_index(CubeColour::Red) else {
        return Outcome {
            success: false,
            progress: 0,
        };
    };
    let success = (0..state.effectors.len()).any(|e| lifted_by(state, e, red));
    Outcome {
        success,
        progress: if success {
            4
        } else {
            grasp_progress(state, red)
        },
    }
}

pub(super) fn goals(state: &SimState) -> Vec<Goal> {
    let cube = state.scene.cube_index(CubeColour::Red).unwrap_or(0);
    vec![Goal::Lift {
        cube,
        height: LIFT_TARGET,
    }]
}
