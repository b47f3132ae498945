//! `bimanual_lift` (Piper bimanual): the red cube lies in front of and inside the left arm
//! (x 0.24..0.40 m, y 0.08..0.24 m; the arm's base is at y 0.30 m), the blue cube likewise
//! for the right arm (mirrored). Success: at the
//! last frame the left gripper holds the red cube and the right gripper the blue cube, both
//! with their bottoms at least 10 cm above the table. Progress is the floor of the mean of the
//! two arms' `lift` levels (4 only when both succeed).

use rand_chacha::ChaCha8Rng;

use super::lift::{LIFT_TARGET, lifted_by};
use super::{Goal, Outcome, empty_scene, grasp_progress, spread_points};
use crate::scene::{Cube, CubeColour, Scene};
use crate::state::SimState;

/// Cube box of the left arm (x range, y range); the right arm's is mirrored in y.
pub const LEFT_AREA: ([f64; 2], [f64; 2]) = ([0.24, 0.40], [0.08, 0.24]);

pub(super) fn scene(rng: &mut ChaCha8Rng) -> Scene {
    let right = (LEFT_AREA.0, [-LEFT_AREA.1[1], -LEFT_AREA.1[0]]);
    let p = spread_points(rng, &[LEFT_AREA, right], 0.0);
    let mut scene = empty_scene();
    scene
        .cubes
        .push(Cube::on_table(CubeColour::Red, p[0][0], p[0][1]));
    scene
        .cubes
        .push(Cube::on_table(CubeColour::Blue, p[1][0], p[1][1]));
    scene
}

/// (effector, cube) pairs: the left arm (effector 0) lifts red, the right arm blue.
fn pairs(state: &SimState) -> [(usize, usize); 2] {
    [
        (0, state.scene.cube_index(CubeColour::Red).unwrap_or(0)),
        (1, state.scene.cube_index(CubeColour::Blue).unwrap_or(1)),
    ]
}

pub(super) fn check(state: &SimState) -> Outcome {
    if state.effectors.len() < 2 || state.scene.cubes.len() < 2 {
        return Outcome {
            success: false,
            progress: 0,
        };
    }
    let levels = pairs(state).map(|(e, i)| {
        if lifted_by(state, e, i) {
            4
        } else {
            grasp_progress(state, i)
        }
    });
    let success = levels == [4, 4];
    Outcome {
        success,
        progress: ((levels[0] + levels[1]) / 2).min(if success { 4 } else { 3 }),
    }
}

pub(super) fn goals(state: &SimState) -> Vec<Goal> {
    pairs(state)
        .map(|(_, cube)| Goal::Lift {
            cube,
            height: LIFT_TARGET,
        })
        .to_vec()
}
