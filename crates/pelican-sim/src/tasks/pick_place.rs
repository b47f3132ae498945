//! `pick_place` (Panda): the red cube and the plate lie at random places in the workspace
//! (x 0.40..0.62 m, y -0.20..0.20 m, centres at least 0.17 m apart so the cube starts off the
//! plate). Success: at the last frame the red cube rests on the plate (its centre within the
//! plate radius, on the plate top) and the gripper is open.

use rand_chacha::ChaCha8Rng;

use super::{Goal, Outcome, empty_scene, grasp_progress, spread_points};
use crate::grasp::CLOSED_BELOW;
use crate::scene::{Cube, CubeColour, PLATE_HEIGHT, Plate, Scene, Support};
use crate::state::SimState;

/// Workspace box of the cube and the plate (x range, y range).
pub const AREA: ([f64; 2], [f64; 2]) = ([0.40, 0.62], [-0.20, 0.20]);

pub(super) fn scene(rng: &mut ChaCha8Rng) -> Scene {
    let p = spread_points(rng, &[AREA, AREA], 0.17);
    let mut scene = empty_scene();
    scene
        .cubes
        .push(Cube::on_table(CubeColour::Red, p[0][0], p[0][1]));
    scene.plate = Some(Plate { centre: p[1] });
    scene
}

pub(super) fn check(state: &SimState) -> Outcome {
    let Some(red) = state.scene.cube_index(CubeColour::Red) else {
        return Outcome {
            success: false,
            progress: 0,
        };
    };
    let open = state.effectors.iter().all(|e| e.opening >= CLOSED_BELOW);
    let success = open && state.scene.resting_on(red) == Some(Support::Plate);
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
    let target = state.scene.plate.map_or([0.5, 0.0], |p| p.centre);
    vec![Goal::Place {
        cube,
        target,
        surface: PLATE_HEIGHT,
        precision: 1.0,
    }]
}
