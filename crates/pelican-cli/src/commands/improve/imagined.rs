//! Rollouts of the learned policy inside the world model, through the engine's imagination
//! sessions (the same code the `Imagination.Session` RPC runs; docs/ARCHITECTURE.md,
//! "Imagination sessions"): the policy sees the real first frame, commands the grasp chunk,
//! sees the world model's frame 8, commands the place chunk; the evaluator scores the prefixes
//! asked for. The K rollouts of a group run as K concurrent sessions, so the world model's
//! worker and the evaluator can batch them.

use futures::future::try_join_all;
use image::RgbImage;
use pelican_engine::embodiment::{CameraInput, Layout, TrajectoryInput};
use pelican_engine::session::{PrefixScores, SessionInput, Sessions};
use pelican_models::evaluator::Checklist;
use pelican_train::plan_policy::{Decision, Phase, PlanPolicy};
use rand_chacha::ChaCha8Rng;

use super::world::{ImproveWorld, Start, decide, decisions};
use crate::error::CliError;

/// One imagined rollout: the two decisions, the evaluator's scores of each scored prefix
/// (the last is the whole 17-frame video) and the frames.
pub struct ImaginedRollout {
    pub decisions: [Decision; 2],
    pub scores: Vec<PrefixScores>,
    pub frames: Vec<RgbImage>,
    /// The 16 commanded rows (URDF order), for executing the same actions in the simulator.
    pub rows: Vec<Vec<f64>>,
}

/// One group's request: `k` rollouts from `start`, the `i`-th session seeded `seed + i`;
/// `score_both` scores the prefix after the grasp chunk too (the dense reward needs it; the
/// whole video is always scored).
pub struct GroupRequest<'a> {
    pub start: &'a Start,
    pub k: usize,
    pub seed: u64,
    pub score_both: bool,
}

pub struct Imaginer {
    pub sessions: Sessions,
    pub instruction: String,
    pub robot: String,
    pub camera: String,
    pub checklist: Checklist,
}

impl Imaginer {
    /// The rollouts of one group ([`GroupRequest`]), exploration noise from `rng`.
    pub async fn group(
        &self,
        world: &ImproveWorld,
        policy: &PlanPolicy,
        request: GroupRequest<'_>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<ImaginedRollout>, CliError> {
        let GroupRequest {
            start,
            k,
            seed,
            score_both,
        } = request;
        let dof = start.state.joints.len();
        let mut sessions = Vec::with_capacity(k);
        for i in 0..k {
            sessions.push(
                self.sessions
                    .open(
                        SessionInput {
                            initial_frame: start.frame.clone(),
                            instruction: self.instruction.clone(),
                            robot: self.robot.clone(),
                            camera: CameraInput::Registry(self.camera.clone()),
                            seed: seed.wrapping_add(i as u64),
                            max_frames: 0,
                            score_each_chunk: false,
                            checklist: self.checklist.clone(),
                            lambda: None,
                            tau_succ: None,
                            gamma: None,
                            beta: None,
                        },
                        None,
                    )
                    .await?,
            );
        }
        let first: Vec<&[u8]> = vec![start.frame.as_raw().as_slice(); k];
        let (grasps, grasp_lp) = decide(policy, &first, Phase::Grasp, true, rng)?;
        let mut grasp_rows = Vec::with_capacity(k);
        for g in &grasps {
            grasp_rows.push(world.grasp_rows(&start.state, *g)?);
        }
        let chunk = |current: &[f64], rows: &[Vec<f64>]| TrajectoryInput {
            layout: Some(Layout::UrdfJointOrder),
            row_width: dof,
            values: current
                .iter()
                .chain(rows.iter().flatten())
                .copied()
                .collect(),
            clamp_to_limits: true,
        };
        let firsts = try_join_all(
            sessions
                .iter_mut()
                .zip(&grasp_rows)
                .map(|(s, rows)| s.step(chunk(&start.state.joints, rows), score_both, None)),
        )
        .await?;
        let mids: Vec<RgbImage> = firsts
            .iter()
            .map(|o| {
                o.frames
                    .last()
                    .cloned()
                    .ok_or_else(|| CliError::Model("a chunk without frames".into()))
            })
            .collect::<Result<_, _>>()?;
        let second: Vec<&[u8]> = mids.iter().map(|m| m.as_raw().as_slice()).collect();
        let (places, place_lp) = decide(policy, &second, Phase::Place, true, rng)?;
        let mut place_rows = Vec::with_capacity(k);
        for i in 0..k {
            place_rows.push(world.place_rows(
                &start.state,
                &grasp_rows[i],
                grasps[i],
                places[i],
            )?);
        }
        let seconds = try_join_all(
            sessions
                .iter_mut()
                .zip(grasp_rows.iter().zip(&place_rows))
                .map(|(s, (g, p))| s.step(chunk(&g[g.len() - 1], p), true, None)),
        )
        .await?;
        let mut out = Vec::with_capacity(k);
        for (i, session) in sessions.iter().enumerate() {
            let scores: Vec<PrefixScores> = firsts[i]
                .scores
                .iter()
                .chain(seconds[i].scores.iter())
                .cloned()
                .collect();
            let mut rows = grasp_rows[i].clone();
            rows.extend(place_rows[i].iter().cloned());
            out.push(ImaginedRollout {
                decisions: decisions(
                    (&start.frame, grasps[i], grasp_lp[i]),
                    (&mids[i], places[i], place_lp[i]),
                ),
                scores,
                frames: session.frames().to_vec(),
                rows,
            });
        }
        Ok(out)
    }
}
