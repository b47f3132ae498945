//! Best-of-N action selection on the reference world (report Sec. 4.7): the action-selection
//! table (single sample, random of M, VLM-direct, pelican, the evaluator on the simulator's
//! videos of the candidates, oracle) and the test-time-scaling
//! table (success and seconds per decision against M).
//!
//! For every test state the stochastic candidate sampler draws M chunks; the oracle executes
//! all of them from a clone of the state, which gives every candidate's true outcome, so each
//! method's choice is graded against the same pool.

use std::time::Instant;

use pelican_proto::v1;
use serde::Serialize;

use super::world::ReferenceWorld;
use super::{Clients, ScoreRow, wire};
use crate::error::CliError;

/// One Best-of-N state: the pool's true outcomes and every method's choice.
#[derive(Debug, Clone, Serialize)]
pub struct SelectionState {
    pub state: usize,
    pub seed: u64,
    pub candidate_success: Vec<bool>,
    pub pelican_choice: usize,
    pub pelican_scores: Vec<ScoreRow>,
    pub vlm_direct_choice: usize,
    /// Argmax utility of the evaluator on the simulator's own videos of the candidates: the
    /// ceiling pelican would reach with a perfect world model.
    pub simulator_video_choice: usize,
    pub random_choice: usize,
    /// The shuffled-action control: slot `i` of the SelectAction call carried candidate
    /// `i + 1`'s actions (cyclically) while the choice is graded by candidate `i`'s own
    /// outcome, so a choice that follows the imagined outcome of the actions is at chance.
    pub shuffled_choice: usize,
    /// Seconds for the SelectAction call, client side.
    pub pelican_seconds: f64,
    /// Choice and seconds for each M of the scaling sweep (first M candidates of the pool).
    pub scaling: Vec<ScalingPoint>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ScalingPoint {
    pub m: usize,
    pub choice: usize,
    pub seconds: f64,
}

/// SelectAction over `candidates`; (chosen index, per-candidate scores, client seconds).
async fn select(
    clients: &mut Clients,
    world: &ReferenceWorld,
    frame: &image::RgbImage,
    candidates: &[Vec<Vec<f64>>],
    seed: u64,
) -> Result<(usize, Vec<ScoreRow>, f64, Vec<v1::ModelVersion>), CliError> {
    let started = Instant::now();
    let reply = clients
        .selection
        .select_action(v1::SelectActionRequest {
            initial_frame: Some(wire::image(frame)),
            instruction: world.instruction().to_string(),
            checklist: Some(wire::checklist(world.checklist())),
            robot: world.robot_name().to_string(),
            camera: Some(wire::camera(world.camera_name())),
            candidates: candidates.iter().map(|c| wire::trajectory(c)).collect(),
            seed,
            ..Default::default()
        })
        .await
        .map_err(wire::rpc("SelectAction"))?
        .into_inner();
    let seconds = started.elapsed().as_secs_f64();
    let scores = reply
        .candidates
        .iter()
        .map(|c| c.scores.as_ref().map(ScoreRow::from).unwrap_or_default())
        .collect();
    Ok((reply.chosen_index as usize, scores, seconds, reply.models))
}

/// VLM-direct: the evaluator judges the observation with each candidate's commanded skeleton
/// drawn over it, without imagining the outcome; argmax utility.
async fn vlm_direct(
    clients: &mut Clients,
    world: &ReferenceWorld,
    condition: &super::world::Condition,
    candidates: &[Vec<Vec<f64>>],
) -> Result<usize, CliError> {
    let videos = candidates
        .iter()
        .map(|c| {
            let frames = world.overlay(condition, c)?;
            Ok(wire::video(
                frames.iter().map(wire::image).collect(),
                world.fps(),
            ))
        })
        .collect::<Result<Vec<_>, CliError>>()?;
    let scores = super::policy_eval::score(clients, world, videos).await?;
    Ok(argmax_u(&scores))
}

/// Index of the highest utility (the first on ties).
fn argmax_u(scores: &[v1::Scores]) -> usize {
    let mut best = (0, f64::NEG_INFINITY);
    for (i, s) in scores.iter().enumerate() {
        if s.u > best.1 {
            best = (i, s.u);
        }
    }
    best.0
}

/// A reproducible uniform index in 0..m for state `state` (SplitMix64 of the seed).
fn random_index(seed: u64, state: usize, m: usize) -> usize {
    let mut z = seed ^ (state as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z % m as u64) as usize
}

pub async fn run(
    clients: &mut Clients,
    world: &ReferenceWorld,
    states: usize,
    pool: usize,
    scaling: &[usize],
    seed: u64,
    bar: &indicatif::ProgressBar,
) -> Result<(Vec<SelectionState>, Vec<(String, String, String)>), CliError> {
    let mut out = Vec::with_capacity(states);
    let mut models = Vec::new();
    for s in 0..states {
        let condition = world.selection_condition(s)?;
        let candidates = world.sample_candidates(&condition, pool)?;
        let executed = candidates
            .iter()
            .map(|c| world.execute(&condition, c))
            .collect::<Result<Vec<_>, _>>()?;
        let candidate_success: Vec<bool> = executed.iter().map(|o| o.success).collect();
        let simulator_videos = executed
            .iter()
            .map(|o| wire::video(o.frames.iter().map(wire::image).collect(), world.fps()))
            .collect();
        let simulator_video_choice =
            argmax_u(&super::policy_eval::score(clients, world, simulator_videos).await?);
        let request_seed = seed ^ condition.seed;
        let (pelican_choice, pelican_scores, pelican_seconds, versions) =
            select(clients, world, &condition.frame, &candidates, request_seed).await?;
        if models.is_empty() {
            models = versions
                .into_iter()
                .map(|m| (m.component, m.name, m.sha256))
                .collect();
        }
        let vlm_direct_choice = vlm_direct(clients, world, &condition, &candidates).await?;
        let rotated: Vec<Vec<Vec<f64>>> = (0..candidates.len())
            .map(|i| candidates[(i + 1) % candidates.len()].clone())
            .collect();
        let (shuffled_choice, _, _, _) =
            select(clients, world, &condition.frame, &rotated, request_seed).await?;
        let mut points = Vec::with_capacity(scaling.len());
        for &m in scaling {
            let point = if m == pool {
                ScalingPoint {
                    m,
                    choice: pelican_choice,
                    seconds: pelican_seconds,
                }
            } else {
                let (choice, _, seconds, _) = select(
                    clients,
                    world,
                    &condition.frame,
                    &candidates[..m],
                    request_seed,
                )
                .await?;
                ScalingPoint { m, choice, seconds }
            };
            points.push(point);
        }
        out.push(SelectionState {
            state: s,
            seed: condition.seed,
            candidate_success,
            pelican_choice,
            pelican_scores,
            vlm_direct_choice,
            simulator_video_choice,
            random_choice: random_index(seed, s, pool),
            shuffled_choice,
            pelican_seconds,
            scaling: points,
        });
        bar.inc(1);
    }
    Ok((out, models))
}

#[cfg(test)]
mod tests {
    use super::random_index;

    #[test]
    fn random_choices_cover_the_pool_reproducibly() {
        let picks: Vec<usize> = (0..200).map(|s| random_index(7, s, 10)).collect();
        assert!(picks.iter().all(|&p| p < 10));
        for i in 0..10 {
            let n = picks.iter().filter(|&&p| p == i).count();
            assert!((5..=40).contains(&n), "index {i} drawn {n} times of 200");
        }
        assert_eq!(
            picks,
            (0..200).map(|s| random_index(7, s, 10)).collect::<Vec<_>>()
        );
    }
}
