//! Policy evaluation on the reference world (report Sec. 4.6, the policy-evaluation table):
//! every demo checkpoint acts from the same test conditions; the simulator gives the ground
//! truth, the service imagines the same actions and judges them. Along the way the same data
//! gives world-model fidelity (PSNR / SSIM against the simulator's frames, beside a
//! copy-the-first-frame baseline) and evaluator validation on simulator and generated videos.

use futures::StreamExt;
use image::RgbImage;
use pelican_proto::v1;
use serde::Serialize;

use super::world::ReferenceWorld;
use super::{Clients, ScoreRow, wire};
use crate::error::CliError;

/// Bootstrap resamples for the ranking intervals (the report uses 1,000).
const RESAMPLES: u32 = 1000;

/// What one checkpoint did on one condition, in the world and in imagination.
#[derive(Debug, Clone, Serialize)]
pub struct ConditionOutcome {
    pub policy: usize,
    pub condition: usize,
    pub seed: u64,
    pub true_success: bool,
    pub true_progress: u8,
    /// Scores of the imagined (world-model) video.
    pub imagined: ScoreRow,
    /// Scores of the simulator's own video.
    pub real: ScoreRow,
    /// Scores of the world model's video of another checkpoint's actions from the same
    /// condition (the shuffled-action control: the outcome no longer follows the actions).
    pub shuffled: ScoreRow,
    /// Scores of the simulator's video passed through the world model's own input and output
    /// resolution (the floor of what its frames can show), when the model has one.
    pub round_trip: Option<ScoreRow>,
    /// Distance (px) between the cube's centre in the last predicted frame and in the
    /// simulator's; absent when the cube is visible in only one of them or in neither.
    pub cube_error_px: Option<f64>,
    /// The same for the round trip of the simulator's last frame.
    pub round_trip_cube_error_px: Option<f64>,
    /// Whether the cube is visible in the simulator's and in the predicted last frame.
    pub cube_visible: (bool, bool),
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct Fidelity {
    /// Mean over clips and predicted frames (frame 0 excluded) of PSNR in dB.
    pub psnr_db: f64,
    pub ssim: f64,
    /// The same for repeating the observed first frame.
    pub copy_first_psnr_db: f64,
    pub copy_first_ssim: f64,
    /// Mean PSNR per frame index (1..F).
    pub psnr_by_frame: Vec<f64>,
    /// Mean SSIM per frame index (1..F).
    pub ssim_by_frame: Vec<f64>,
    /// Copy-the-first-frame PSNR and SSIM per frame index (1..F).
    pub copy_first_psnr_by_frame: Vec<f64>,
    pub copy_first_ssim_by_frame: Vec<f64>,
    pub clips: usize,
}

/// Predicted and true frames of one clip kept for the report's GIF strips.
pub struct Strip {
    pub name: String,
    pub predicted: Vec<RgbImage>,
    pub truth: Vec<RgbImage>,
}

pub struct PolicyEvaluation {
    pub outcomes: Vec<ConditionOutcome>,
    /// Ranking of the success decisions on imagined (world-model) videos.
    pub ranking: v1::RankPoliciesResponse,
    /// Ranking of the evaluator's decisions on the simulator's own videos: the evaluator's
    /// share of the error, without the world model's.
    pub ranking_on_simulator_video: v1::RankPoliciesResponse,
    /// Ranking of the decisions on shuffled-action rollouts (the action control).
    pub ranking_shuffled: v1::RankPoliciesResponse,
    pub fidelity: Fidelity,
    pub strips: Vec<Strip>,
    pub seconds: f64,
}

/// Sums of per-frame image quality.
#[derive(Default)]
struct FidelitySums {
    psnr: f64,
    ssim: f64,
    copy_psnr: f64,
    copy_ssim: f64,
    frames: usize,
    /// Per frame index: (PSNR, SSIM, copy PSNR, copy SSIM, count).
    by_frame: Vec<(f64, f64, f64, f64, usize)>,
    clips: usize,
}

impl FidelitySums {
    fn add(&mut self, predicted: &[RgbImage], truth: &[RgbImage]) -> Result<(), CliError> {
        let stats = |e: pelican_stats::StatsError| CliError::Model(format!("image quality: {e}"));
        if self.by_frame.len() < truth.len() {
            self.by_frame.resize(truth.len(), (0.0, 0.0, 0.0, 0.0, 0));
        }
        for t in 1..truth.len().min(predicted.len()) {
            let (w, h) = (truth[t].width() as usize, truth[t].height() as usize);
            let psnr = capped_psnr(
                pelican_stats::psnr_rgb8(truth[t].as_raw(), predicted[t].as_raw(), w, h)
                    .map_err(stats)?,
            );
            let ssim = pelican_stats::ssim_rgb8(truth[t].as_raw(), predicted[t].as_raw(), w, h)
                .map_err(stats)?;
            let copy_psnr = capped_psnr(
                pelican_stats::psnr_rgb8(truth[t].as_raw(), truth[0].as_raw(), w, h)
                    .map_err(stats)?,
            );
            let copy_ssim = pelican_stats::ssim_rgb8(truth[t].as_raw(), truth[0].as_raw(), w, h)
                .map_err(stats)?;
            self.psnr += psnr;
            self.ssim += ssim;
            self.copy_psnr += copy_psnr;
            self.copy_ssim += copy_ssim;
            self.frames += 1;
            let slot = &mut self.by_frame[t];
            slot.0 += psnr;
            slot.1 += ssim;
            slot.2 += copy_psnr;
            slot.3 += copy_ssim;
            slot.4 += 1;
        }
        self.clips += 1;
        Ok(())
    }

    fn per_frame(&self, pick: fn(&(f64, f64, f64, f64, usize)) -> f64) -> Vec<f64> {
        self.by_frame
            .iter()
            .skip(1)
            .map(|f| pick(f) / f.4.max(1) as f64)
            .collect()
    }

    fn finish(self) -> Fidelity {
        let n = self.frames.max(1) as f64;
        Fidelity {
            psnr_db: self.psnr / n,
            ssim: self.ssim / n,
            copy_first_psnr_db: self.copy_psnr / n,
            copy_first_ssim: self.copy_ssim / n,
            psnr_by_frame: self.per_frame(|f| f.0),
            ssim_by_frame: self.per_frame(|f| f.1),
            copy_first_psnr_by_frame: self.per_frame(|f| f.2),
            copy_first_ssim_by_frame: self.per_frame(|f| f.3),
            clips: self.clips,
        }
    }
}

/// Identical frames have infinite PSNR; averages use 100 dB for them (documented in the report).
fn capped_psnr(db: f64) -> f64 {
    if db.is_finite() { db.min(100.0) } else { 100.0 }
}

/// ScoreRollouts of `videos` with the task's instruction and checklist.
pub(super) async fn score(
    clients: &mut Clients,
    world: &ReferenceWorld,
    videos: Vec<v1::Video>,
) -> Result<Vec<v1::Scores>, CliError> {
    let reply = clients
        .evaluator
        .score_rollouts(v1::ScoreRolloutsRequest {
            videos,
            instruction: world.instruction().to_string(),
            checklist: Some(wire::checklist(world.checklist())),
            lambda: None,
            tau_succ: None,
        })
        .await
        .map_err(wire::rpc("ScoreRollouts"))?
        .into_inner();
    Ok(reply.scores)
}

/// Rolls out `candidates` (URDF rows) from `frame`; frames per candidate in index order.
pub async fn imagine(
    clients: &mut Clients,
    world: &ReferenceWorld,
    frame: &RgbImage,
    candidates: &[Vec<Vec<f64>>],
    seed: u64,
) -> Result<Vec<Vec<v1::Image>>, CliError> {
    let mut stream = clients
        .rollouts
        .generate_rollouts(v1::GenerateRolloutsRequest {
            initial_frame: Some(wire::image(frame)),
            instruction: world.instruction().to_string(),
            robot: world.robot_name().to_string(),
            camera: Some(wire::camera(world.camera_name())),
            candidates: candidates.iter().map(|c| wire::trajectory(c)).collect(),
            seed,
            frame_format: v1::ImageFormat::RawRgb8 as i32,
            sampling_steps: 0,
        })
        .await
        .map_err(wire::rpc("GenerateRollouts"))?
        .into_inner();
    let mut frames: Vec<Option<Vec<v1::Image>>> = vec![None; candidates.len()];
    while let Some(candidate) = stream.next().await {
        let candidate = candidate.map_err(wire::rpc("GenerateRollouts"))?;
        if let Some(slot) = frames.get_mut(candidate.candidate_index as usize) {
            *slot = Some(candidate.frames);
        }
    }
    frames
        .into_iter()
        .enumerate()
        .map(|(i, f)| f.ok_or_else(|| CliError::Model(format!("candidate {i} never arrived"))))
        .collect()
}

/// Index of the checkpoint whose actions stand in for checkpoint `k` at condition `c` in the
/// shuffled-action control: a seeded uniform permutation of the checkpoints per condition, so
/// over conditions every checkpoint is imagined with every checkpoint's actions equally often
/// and its shuffled estimate carries no information about its own actions (chance agreement).
pub fn shuffled_source(k: usize, c: usize, policies: usize, seed: u64) -> usize {
    let mut order: Vec<usize> = (0..policies).collect();
    let mut state = seed ^ (c as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5EED_5A11;
    // Fisher-Yates with SplitMix64 draws.
    for i in (1..policies).rev() {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        order.swap(i, (z % (i as u64 + 1)) as usize);
    }
    order[k]
}

pub async fn run(
    clients: &mut Clients,
    world: &ReferenceWorld,
    conditions: usize,
    seed: u64,
    round_trip: Option<&super::diagnostics::RoundTrip>,
    bar: &indicatif::ProgressBar,
) -> Result<PolicyEvaluation, CliError> {
    let started = std::time::Instant::now();
    let policies = world.checkpoint_names();
    let mut outcomes = Vec::with_capacity(conditions * policies.len());
    let mut fidelity = FidelitySums::default();
    let mut strips = Vec::new();
    for c in 0..conditions {
        let condition = world.test_condition(c)?;
        let trajectories: Vec<Vec<Vec<f64>>> = (0..policies.len())
            .map(|k| world.checkpoint_trajectory(k, &condition))
            .collect::<Result<_, _>>()?;
        let truths = trajectories
            .iter()
            .map(|t| world.execute(&condition, t))
            .collect::<Result<Vec<_>, _>>()?;
        let imagined = imagine(
            clients,
            world,
            &condition.frame,
            &trajectories,
            seed ^ condition.seed,
        )
        .await?;
        let shuffled_trajectories: Vec<Vec<Vec<f64>>> = (0..policies.len())
            .map(|k| trajectories[shuffled_source(k, c, policies.len(), seed)].clone())
            .collect();
        let shuffled = imagine(
            clients,
            world,
            &condition.frame,
            &shuffled_trajectories,
            seed ^ condition.seed,
        )
        .await?;
        let fps = world.fps();
        let shuffled_scores = score(
            clients,
            world,
            shuffled
                .iter()
                .map(|f| wire::video(f.clone(), fps))
                .collect(),
        )
        .await?;
        let round_trip_frames: Option<Vec<Vec<RgbImage>>> = round_trip.map(|rt| {
            truths
                .iter()
                .map(|t| t.frames.iter().map(|f| rt.apply(f)).collect())
                .collect()
        });
        let round_trip_scores = match &round_trip_frames {
            Some(videos) => Some(
                score(
                    clients,
                    world,
                    videos
                        .iter()
                        .map(|v| wire::video(v.iter().map(wire::image).collect(), fps))
                        .collect(),
                )
                .await?,
            ),
            None => None,
        };
        let imagined_scores = score(
            clients,
            world,
            imagined
                .iter()
                .map(|f| wire::video(f.clone(), fps))
                .collect(),
        )
        .await?;
        let real_scores = score(
            clients,
            world,
            truths
                .iter()
                .map(|t| wire::video(t.frames.iter().map(wire::image).collect(), fps))
                .collect(),
        )
        .await?;
        for (k, ((truth, frames), (imagined, real))) in truths
            .iter()
            .zip(&imagined)
            .zip(imagined_scores.into_iter().zip(real_scores))
            .enumerate()
        {
            let predicted = frames
                .iter()
                .map(wire::decode_raw)
                .collect::<Result<Vec<_>, _>>()?;
            fidelity.add(&predicted, &truth.frames)?;
            let last_truth = truth.frames.last();
            let truth_cube = last_truth.and_then(super::diagnostics::cube_centre);
            let predicted_cube = predicted.last().and_then(super::diagnostics::cube_centre);
            let round_trip_cube = round_trip_frames
                .as_ref()
                .and_then(|v| v[k].last())
                .and_then(super::diagnostics::cube_centre);
            if c < 2 && (k == 0 || k + 1 == policies.len()) {
                strips.push(Strip {
                    name: format!("condition{c}_{}", policies[k]),
                    predicted,
                    truth: truth.frames.clone(),
                });
            }
            outcomes.push(ConditionOutcome {
                policy: k,
                condition: c,
                seed: condition.seed,
                true_success: truth.success,
                true_progress: truth.progress,
                imagined: ScoreRow::from(&imagined),
                real: ScoreRow::from(&real),
                shuffled: ScoreRow::from(&shuffled_scores[k]),
                round_trip: round_trip_scores.as_ref().map(|s| ScoreRow::from(&s[k])),
                cube_error_px: super::diagnostics::distance(truth_cube, predicted_cube),
                round_trip_cube_error_px: super::diagnostics::distance(truth_cube, round_trip_cube),
                cube_visible: (truth_cube.is_some(), predicted_cube.is_some()),
            });
        }
        bar.inc(1);
    }
    let ranking = rank(clients, &policies, &outcomes, conditions, seed, |o| {
        &o.imagined
    })
    .await?;
    let ranking_on_simulator_video =
        rank(clients, &policies, &outcomes, conditions, seed, |o| &o.real).await?;
    let ranking_shuffled = rank(clients, &policies, &outcomes, conditions, seed, |o| {
        &o.shuffled
    })
    .await?;
    Ok(PolicyEvaluation {
        outcomes,
        ranking,
        ranking_on_simulator_video,
        ranking_shuffled,
        fidelity: fidelity.finish(),
        strips,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Ranking statistics through the service's own RankPolicies (with paired-bootstrap CIs over
/// conditions): estimated = the success decisions `scores` picks (on imagined or simulator
/// videos), reference = the simulator.
async fn rank(
    clients: &mut Clients,
    policies: &[String],
    outcomes: &[ConditionOutcome],
    conditions: usize,
    seed: u64,
    scores: fn(&ConditionOutcome) -> &ScoreRow,
) -> Result<v1::RankPoliciesResponse, CliError> {
    let per_policy = |k: usize| outcomes.iter().filter(move |o| o.policy == k);
    let request = v1::RankPoliciesRequest {
        policies: policies
            .iter()
            .enumerate()
            .map(|(k, name)| {
                let estimated: Vec<f64> = per_policy(k)
                    .map(|o| f64::from(u8::from(scores(o).success)))
                    .collect();
                let reference: Vec<f64> = per_policy(k)
                    .map(|o| f64::from(u8::from(o.true_success)))
                    .collect();
                v1::PolicyOutcomes {
                    name: name.clone(),
                    estimated_success_rate: estimated.iter().sum::<f64>() / conditions as f64,
                    reference_success_rate: reference.iter().sum::<f64>() / conditions as f64,
                    estimated_outcomes: estimated,
                    reference_outcomes: reference,
                }
            })
            .collect(),
        bootstrap: Some(v1::BootstrapOptions {
            resamples: RESAMPLES,
            confidence: 0.95,
            seed,
        }),
    };
    Ok(clients
        .evaluation
        .rank_policies(request)
        .await
        .map_err(wire::rpc("RankPolicies"))?
        .into_inner())
}
