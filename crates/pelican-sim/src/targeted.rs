//! Pick-and-place commanded by targets, in two chunks: what a learned closed-loop policy emits
//! (report Sec. 4.8, a policy acting in imagination chunk by chunk; docs/ARCHITECTURE.md,
//! "Policy improvement").
//!
//! The scripted policies of [`crate::policy`] plan all 16 rows from the initial state. A
//! learned policy here chooses only where to go, from what it sees: the **grasp chunk** (rows
//! 1-8: above the grasp point, descend, close, lift to the carry height) goes to a grasp point
//! `(x, y)` it picks from frame 0, and the **place chunk** (rows 9-16: above the place point,
//! descend, open, retreat) to a place point it picks from frame 8, the frame after the first
//! chunk. Heights, timing and orientation follow the script's table exactly (the same rows
//! close and open the gripper), so the rows a target pair yields are those of the noise-free
//! script aimed at those points. The TCP's place point is where the TCP goes, so a policy that
//! grasped off-centre must compensate.

use crate::error::{Result, invalid};
use crate::policy::{APPROACH_Z, CARRY_Z, RELEASE_GAP, ik_row};
use crate::scene::CUBE_HALF;
use crate::state::SimState;
use crate::tasks::{Goal, STEPS, Task};

/// Rows of the grasp chunk (rows 1-8 of the episode).
pub const GRASP_CHUNK_ROWS: usize = 8;
/// Rows of the place chunk (rows 9-16).
pub const PLACE_CHUNK_ROWS: usize = STEPS - GRASP_CHUNK_ROWS;
/// Index within the grasp chunk of the row that closes the gripper (episode row 6).
const CLOSE_AT: usize = 5;
/// Index within the place chunk of the row that opens it (episode row 14).
const OPEN_AT: usize = 5;

/// The grasp chunk's 8 joint rows (URDF order, without the current row) from `state`, with
/// the TCP aimed at `grasp` (x, y; m) at the cube's resting height.
///
/// Errors: a task that is not a single-arm placement (pick_place), or a non-finite target.
pub fn grasp_chunk(task: &Task, state: &SimState, grasp: [f64; 2]) -> Result<Vec<Vec<f64>>> {
    placement(task, state)?;
    finite("grasp", &grasp)?;
    let start = state.effectors[0].tcp;
    let point = [grasp[0], grasp[1], CUBE_HALF];
    let above = [grasp[0], grasp[1], APPROACH_Z];
    let lifted = [grasp[0], grasp[1], CARRY_Z];
    let mut path = Vec::with_capacity(GRASP_CHUNK_ROWS);
    segment(&mut path, start, above, 3);
    segment(&mut path, above, point, 2);
    path.push(point);
    segment(&mut path, point, lifted, 2);
    rows(task, &state.joints, &path, |i| i >= CLOSE_AT)
}

/// The place chunk's 8 joint rows from the end of a grasp chunk aimed at `grasp` (its last row
/// `last_row`, its TCP at the carry height over `grasp`), with the TCP aimed at `place` (x, y;
/// m) and lowered until a cube held at the TCP would rest 1 cm above the task's surface.
///
/// Errors: as [`grasp_chunk`], or a `last_row` of the wrong length.
pub fn place_chunk(
    task: &Task,
    initial: &SimState,
    last_row: &[f64],
    grasp: [f64; 2],
    place: [f64; 2],
) -> Result<Vec<Vec<f64>>> {
    let surface = placement(task, initial)?;
    finite("grasp", &grasp)?;
    finite("place", &place)?;
    let dof = task.robot().model().dof();
    if last_row.len() != dof {
        return Err(invalid(
            "last_row",
            format!("needs {dof} joint values, got {}", last_row.len()),
        ));
    }
    let lifted = [grasp[0], grasp[1], CARRY_Z];
    let over = [place[0], place[1], CARRY_Z];
    let down = [place[0], place[1], surface + CUBE_HALF + RELEASE_GAP];
    let up = [place[0], place[1], APPROACH_Z];
    let mut path = Vec::with_capacity(PLACE_CHUNK_ROWS);
    segment(&mut path, lifted, over, 3);
    segment(&mut path, over, down, 2);
    path.push(down);
    segment(&mut path, down, up, 2);
    rows(task, last_row, &path, |i| i < OPEN_AT)
}

/// The surface height of the task's one placement goal.
fn placement(task: &Task, state: &SimState) -> Result<f64> {
    let goals = task.goals(state);
    match (task.effectors().len(), goals.as_slice()) {
        (1, [Goal::Place { surface, .. }]) => Ok(*surface),
        _ => Err(invalid(
            "task",
            format!(
                "targeted chunks need one arm and one placement goal (pick_place); `{}` has {} \
                 arm(s) and {} goal(s)",
                task.kind().name(),
                task.effectors().len(),
                goals.len()
            ),
        )),
    }
}

fn finite(field: &'static str, xy: &[f64; 2]) -> Result<()> {
    if xy.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(invalid(field, format!("must be finite, got {xy:?}")))
    }
}

fn segment(out: &mut Vec<[f64; 3]>, from: [f64; 3], to: [f64; 3], n: usize) {
    for i in 1..=n {
        let t = i as f64 / n as f64;
        out.push([0, 1, 2].map(|k| from[k] + (to[k] - from[k]) * t));
    }
}

/// IK for each TCP point, warm-started from the previous row, gripper closed where `closed`.
fn rows(
    task: &Task,
    from: &[f64],
    path: &[[f64; 3]],
    closed: impl Fn(usize) -> bool,
) -> Result<Vec<Vec<f64>>> {
    let mut prev = from.to_vec();
    let mut out = Vec::with_capacity(path.len());
    for (i, &p) in path.iter().enumerate() {
        let opening = if closed(i) { 0.0 } else { 1.0 };
        let q = ik_row(task, &prev, &[(p, opening)])?;
        prev.clone_from(&q);
        out.push(q);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episode::execute;
    use crate::split::Split;
    use crate::tasks::TaskKind;

    fn pick_place() -> Task {
        Task::bundled(TaskKind::parse("pick_place").unwrap()).unwrap()
    }

    /// Aimed at the cube and at the plate, the two chunks succeed; aimed 6 cm off the cube
    /// (beyond the 2.5 cm grasp tolerance), they fail.
    #[test]
    fn chunks_aimed_at_the_cube_and_target_succeed_and_off_target_ones_fail() {
        let task = pick_place();
        let mut successes = 0;
        let mut misses = 0;
        for i in 0..10 {
            let state = task.initial_state(Split::Test.seed(i).unwrap()).unwrap();
            let Goal::Place { cube, target, .. } = task.goals(&state)[0] else {
                panic!("pick_place places");
            };
            let c = state.scene.cubes[cube].centre;
            for (offset, expect) in [(0.0, true), (0.06, false)] {
                let grasp = [c[0] + offset, c[1]];
                let first = grasp_chunk(&task, &state, grasp).unwrap();
                assert_eq!(first.len(), GRASP_CHUNK_ROWS);
                // The TCP carries the cube at the grasp offset: aim the TCP so the cube lands
                // on the target.
                let place = [target[0] + grasp[0] - c[0], target[1] + grasp[1] - c[1]];
                let second =
                    place_chunk(&task, &state, first.last().unwrap(), grasp, place).unwrap();
                assert_eq!(second.len(), PLACE_CHUNK_ROWS);
                let chunk: Vec<Vec<f64>> = first.into_iter().chain(second).collect();
                let outcome = execute(&task, &state, &chunk).unwrap().outcome;
                if expect {
                    successes += usize::from(outcome.success);
                } else {
                    misses += usize::from(!outcome.success);
                }
            }
        }
        assert_eq!(successes, 10, "aimed chunks succeed on every condition");
        assert_eq!(misses, 10, "6 cm off the cube never grasps");
    }

    #[test]
    fn other_tasks_and_bad_targets_are_refused() {
        let task = pick_place();
        let state = task.initial_state(Split::Test.seed(0).unwrap()).unwrap();
        let e = grasp_chunk(&task, &state, [f64::NAN, 0.0]).unwrap_err();
        assert!(e.to_string().contains("grasp"), "{e}");
        let e = place_chunk(&task, &state, &[0.0; 2], [0.5, 0.0], [0.5, 0.1]).unwrap_err();
        assert!(e.to_string().contains("last_row"), "{e}");
        let stack = Task::bundled(TaskKind::parse("bimanual_lift").unwrap()).unwrap();
        let s = stack.initial_state(Split::Test.seed(0).unwrap()).unwrap();
        let e = grasp_chunk(&stack, &s, [0.5, 0.0]).unwrap_err();
        assert!(e.to_string().contains("pick_place"), "{e}");
    }
}
