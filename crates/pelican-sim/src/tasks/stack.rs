//! `stack` (Panda): the red and the green cube lie at random places in the workspace
//! (x 0.40..0.62 m, y -0.20..0.20 m, at least 0.14 m apart). Success: at the last frame the
//! red cube rests on top of the green cube (its centre over the green cube's footprint) and
//! the gripper is open.

use rand_chacha::ChaCha8Rng;

use super::{Goal, Outcome, empty_scene, grasp_progress, spread_points};
use crate::grasp::CLOSED_BELOW;
use crate::scene::{Cube, CubeColour, Scene, Support};
use crate::state::SimState;

pub(super) fn scene(rng: &mut ChaCha8Rng) -> Scene {
    let area = super::pick_place::AREA;
    let p = spread_points(rng, &[area, area], 0.14);
    let mut scene = empty_scene();
    scene
        .cubes
        .push(Cube::on_table(CubeColour::Red, p[0][0], p[0][1]));
    scene
        .cubes
        .push(Cube::on_table(CubeColour::Green, p[1][0], p[1][1]));
    scene
}

pub(super) fn check(state: &SimState) -> Outcome {
    let (Some(red), Some(green)) = (
        state.scene.cube_index(CubeColour::Red),
        state.scene.cube_index(CubeColour::Green),
    ) else {
        return Outcome {
            success: false,
            progress: 0,
        };
    };
    let open = state.effectors.iter().all(|e| e.opening >= CLOSED_BELOW);
    let success = open && state.scene.resting_on(red) == Some(Support::Cube(green));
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
    let red = state.scene.cube_index(CubeColour::Red).unwrap_or(0);
    let green = state.scene.cube_index(CubeColour::Green).unwrap_or(1);
    let g = &state.scene.cubes[green];
    vec![Goal::Place {
        cube: red,
        target: [g.centre[0], g.centre[1]],
        surface: g.top(),
        precision: 0.5,
    }]
}
