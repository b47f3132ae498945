//! The compared improvement methods (report Sec. 4.8, its policy-improvement table) and the
//! loop they share: each iteration draws `groups` fresh train-split starts, makes `K` rollouts
//! from each with the current policy, turns them into returns, and updates the policy.
//!
//! | method | rollouts in | return of a rollout | update |
//! |---|---|---|---|
//! | `iter_sft` | world model | kept when the evaluator calls it a success (`q >= tau_succ`) with `a_J >= 0.5` | maximum likelihood on the kept ones |
//! | `grpo_terminal` | world model | `a_J q` (the terminal term alone) | GRPO |
//! | `grpo_dense` | world model | `sum_j a_j (p_j - p_(j-1)) + a_J q` over the two prefixes | GRPO |
//! | `grpo_oracle` | simulator | 1 when the simulator says success, else 0 | GRPO |
//!
//! Every method gets the same budget: the same iterations, groups and rollouts per group
//! (`iterations x groups x K` rollouts). A group that `pelican_stats::reward::assess_group`
//! flags (fewer than 2 valid rollouts, or no spread of returns) is left out of that
//! iteration's update and counted, and the next iteration draws new starts: the report's
//! resampling, within a fixed budget. GRPO advantages are normalised within each group.

use std::time::Instant;

use pelican_sim::Split;
use pelican_stats::reward::{GroupConfig, RewardConfig, RolloutScores, assess_group};
use pelican_train::plan_policy::{PolicyLearner, TrajectorySample};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::imagined::{GroupRequest, ImaginedRollout, Imaginer};
use super::world::{ImproveWorld, Start, policy_error};
use crate::error::CliError;

/// A compared method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    IterSft,
    GrpoTerminal,
    GrpoDense,
    GrpoOracle,
}

impl Method {
    pub const ALL: [Method; 4] = [
        Method::IterSft,
        Method::GrpoTerminal,
        Method::GrpoDense,
        Method::GrpoOracle,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Method::IterSft => "iter_sft",
            Method::GrpoTerminal => "grpo_terminal",
            Method::GrpoDense => "grpo_dense",
            Method::GrpoOracle => "grpo_oracle",
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Method::IterSft => "Iter-SFT on evaluator-filtered rollouts",
            Method::GrpoTerminal => "GRPO, terminal success estimate only",
            Method::GrpoDense => "GRPO, dense evaluator reward",
            Method::GrpoOracle => "GRPO, simulator's true outcome (oracle)",
        }
    }

    pub fn parse(name: &str) -> Result<Self, CliError> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == name)
            .ok_or_else(|| CliError::Input {
                path: "--methods".into(),
                reason: format!(
                    "unknown method {name:?}; expected one of {}",
                    Self::ALL.map(Method::name).join(", ")
                ),
            })
    }

    fn imagined(self) -> bool {
        self != Method::GrpoOracle
    }

    /// Stream id of this method's exploration noise.
    fn stream(self) -> u64 {
        match self {
            Method::IterSft => 1,
            Method::GrpoTerminal => 2,
            Method::GrpoDense => 3,
            Method::GrpoOracle => 4,
        }
    }
}

/// Sizes of one method's run.
#[derive(Debug, Clone, Serialize)]
pub struct Budget {
    pub iterations: usize,
    pub groups: usize,
    pub group_size: usize,
    pub curve_episodes: usize,
}

/// One point of a learning curve.
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    /// Iterations done (0: the initial policy).
    pub iteration: usize,
    /// Rollouts spent so far.
    pub rollouts: usize,
    /// Simulator success of the stochastic policy on the validation episodes.
    pub success: f64,
    /// Mean return of the iteration's rollouts under the method's own reward (`None` at 0).
    pub mean_return: Option<f64>,
    /// Simulator success of the iteration's rollouts' actions (imagined methods: the same
    /// commanded rows executed in the simulator; it shows how far the reward is from the
    /// truth on the very samples it judged).
    pub rollout_true_success: Option<f64>,
    /// Groups used in the update (GRPO) or rollouts kept (Iter-SFT).
    pub used: usize,
    /// Groups left out for resampling (GRPO).
    pub left_out: usize,
    /// Exploration spread of the grasp decision (m, mean of both axes).
    pub grasp_sigma: f64,
    /// Median distance of the validation episodes' grasp decisions from the cube (m); the
    /// simulator grasps within 0.025 m.
    pub grasp_miss: f64,
    pub seconds: f64,
}

pub struct Context<'a> {
    pub world: &'a ImproveWorld,
    pub imaginer: &'a Imaginer,
    pub runtime: &'a tokio::runtime::Runtime,
    pub curve_starts: &'a [Start],
    pub seed: u64,
    pub start_offset: u64,
    pub reward: RewardConfig,
    pub group: GroupConfig,
}

/// Success rate of `learner`'s stochastic policy on `starts` (noise stream `stream`) and the
/// median distance of its grasp decisions from the cube's centre (m).
pub fn sim_success(
    ctx: &Context,
    learner: &PolicyLearner,
    starts: &[Start],
    stream: u64,
) -> Result<(f64, f64), CliError> {
    let mut rng = ChaCha8Rng::seed_from_u64(ctx.seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let eps = ctx
        .world
        .episodes(&learner.policy, starts, true, &mut rng)?;
    let rate = eps.iter().filter(|e| e.success).count() as f64 / eps.len().max(1) as f64;
    let mut misses: Vec<f64> = eps.iter().map(|e| e.grasp_miss).collect();
    misses.sort_by(f64::total_cmp);
    let median = misses.get(misses.len() / 2).copied().unwrap_or(f64::NAN);
    Ok((rate, median))
}

/// Runs `method` from `learner`'s policy for `budget`, returning its learning curve.
pub fn improve(
    ctx: &Context,
    method: Method,
    learner: &mut PolicyLearner,
    budget: &Budget,
    mut progress: impl FnMut(&CurvePoint),
) -> Result<Vec<CurvePoint>, CliError> {
    let curve_stream = 0xC0C0;
    let (success, grasp_miss) = sim_success(ctx, learner, ctx.curve_starts, curve_stream)?;
    let first = CurvePoint {
        iteration: 0,
        rollouts: 0,
        success,
        grasp_miss,
        mean_return: None,
        rollout_true_success: None,
        used: 0,
        left_out: 0,
        grasp_sigma: grasp_sigma(learner)?,
        seconds: 0.0,
    };
    progress(&first);
    let mut curve = vec![first];
    let mut rollouts = 0;
    for it in 0..budget.iterations {
        let started = Instant::now();
        let mut samples: Vec<TrajectorySample> = Vec::new();
        let mut returns_all = Vec::new();
        let mut true_successes = 0usize;
        let mut used = 0;
        let mut left_out = 0;
        for g in 0..budget.groups {
            // Every method sees the same starts at the same iteration (paired comparison).
            let index = ctx.start_offset + (it * budget.groups + g) as u64;
            let start = ctx.world.start(Split::Train, index)?;
            let rollout_seed = ctx.seed ^ (index << 8) ^ (method.stream() << 56);
            let mut rng = ChaCha8Rng::seed_from_u64(rollout_seed);
            let (decisions, scores, truth, judged_success) = if method.imagined() {
                let request = GroupRequest {
                    start: &start,
                    k: budget.group_size,
                    seed: rollout_seed,
                    score_both: method == Method::GrpoDense,
                };
                let group = ctx.runtime.block_on(ctx.imaginer.group(
                    ctx.world,
                    &learner.policy,
                    request,
                    &mut rng,
                ))?;
                let truth = true_outcomes(ctx, &start, &group)?;
                let scores = group
                    .iter()
                    .map(|r| rollout_scores(method, r))
                    .collect::<Result<Vec<_>, _>>()?;
                // The evaluator's success decision on the whole video (q >= tau_succ).
                let judged: Vec<bool> = group
                    .iter()
                    .map(|r| r.scores.last().is_some_and(|s| s.score.z))
                    .collect();
                let decisions: Vec<_> = group.into_iter().map(|r| r.decisions).collect();
                (decisions, scores, truth, judged)
            } else {
                let starts: Vec<Start> = (0..budget.group_size)
                    .map(|_| ctx.world.start(Split::Train, index))
                    .collect::<Result<_, _>>()?;
                let eps = ctx
                    .world
                    .episodes(&learner.policy, &starts, true, &mut rng)?;
                let truth: Vec<bool> = eps.iter().map(|e| e.success).collect();
                let scores = eps
                    .iter()
                    .map(|e| RolloutScores {
                        progress: vec![0.0],
                        validity: vec![1.0],
                        success: if e.success { 1.0 } else { 0.0 },
                    })
                    .collect();
                let decisions = eps.into_iter().map(|e| e.decisions).collect();
                (decisions, scores, truth.clone(), truth)
            };
            rollouts += decisions.len();
            true_successes += truth.iter().filter(|&&t| t).count();
            let assessment = assess_group(&scores, &ctx.reward, &ctx.group)?;
            returns_all.extend(assessment.returns.iter().copied());
            match method {
                Method::IterSft => {
                    for (k, d) in decisions.into_iter().enumerate() {
                        let s = &scores[k];
                        let valid =
                            s.validity[s.validity.len() - 1] >= ctx.group.validity_threshold;
                        if valid && judged_success[k] {
                            used += 1;
                            samples.push(TrajectorySample {
                                decisions: d,
                                advantage: 1.0,
                            });
                        }
                    }
                }
                Method::GrpoTerminal | Method::GrpoDense | Method::GrpoOracle => {
                    if assessment.resample.is_some() {
                        left_out += 1;
                        continue;
                    }
                    used += 1;
                    for (d, a) in decisions.into_iter().zip(&assessment.advantages) {
                        if let Some(a) = a {
                            samples.push(TrajectorySample {
                                decisions: d,
                                advantage: *a,
                            });
                        }
                    }
                }
            }
        }
        if !samples.is_empty() {
            match method {
                Method::IterSft => learner.sft_step(&samples),
                Method::GrpoTerminal | Method::GrpoDense | Method::GrpoOracle => {
                    learner.grpo_step(&samples)
                }
            }
            .map_err(policy_error)?;
        }
        let n = returns_all.len().max(1) as f64;
        let (success, grasp_miss) = sim_success(ctx, learner, ctx.curve_starts, curve_stream)?;
        let point = CurvePoint {
            iteration: it + 1,
            rollouts,
            success,
            grasp_miss,
            mean_return: Some(returns_all.iter().sum::<f64>() / n),
            rollout_true_success: Some(true_successes as f64 / n),
            used,
            left_out,
            grasp_sigma: grasp_sigma(learner)?,
            seconds: started.elapsed().as_secs_f64(),
        };
        progress(&point);
        curve.push(point);
    }
    Ok(curve)
}

fn grasp_sigma(learner: &PolicyLearner) -> Result<f64, CliError> {
    let s = learner.policy.stds().map_err(policy_error)?;
    Ok((s[0][0] + s[0][1]) / 2.0)
}

/// The simulator's verdict on the very rows each imagined rollout commanded.
fn true_outcomes(
    ctx: &Context,
    start: &Start,
    group: &[ImaginedRollout],
) -> Result<Vec<bool>, CliError> {
    group
        .iter()
        .map(|r| {
            pelican_sim::execute(ctx.world.task(), &start.state, &r.rows)
                .map(|e| e.outcome.success)
                .map_err(super::world::sim)
        })
        .collect()
}

/// The method's view of an imagined rollout's scores.
fn rollout_scores(method: Method, r: &ImaginedRollout) -> Result<RolloutScores, CliError> {
    let last = r
        .scores
        .last()
        .ok_or_else(|| CliError::Model("an imagined rollout without scores".into()))?;
    Ok(match method {
        Method::GrpoDense => RolloutScores {
            progress: r.scores.iter().map(|s| s.score.p).collect(),
            validity: r.scores.iter().map(|s| s.score.a).collect(),
            success: last.score.q,
        },
        // The terminal term alone: R = a_J q.
        Method::IterSft | Method::GrpoTerminal | Method::GrpoOracle => RolloutScores {
            progress: vec![0.0],
            validity: vec![last.score.a],
            success: last.score.q,
        },
    })
}
