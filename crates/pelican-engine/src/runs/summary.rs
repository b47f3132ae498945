//! A run's numbers (report Sec. 4.6) from its stored results: per policy the estimated success
//! rate SR = mean of z = 1[q >= tau_succ] over conditions with its Wilson interval, mean q, p,
//! a, u, and the reference rate (the suite's, else the episodes' ground truth); across policies
//! the ranking table of [`crate::ranking::rank_policies`] (Pearson, Spearman, Kendall with
//! p-values, MMRV, MAE, paired-bootstrap intervals over conditions); whether neighbouring
//! policies' intervals overlap; and, once every item is done, the gates and the pairwise
//! (Bradley-Terry) ranking beside the success-rate one ([`crate::runs::pairwise`]).
//!
//! [`Tally`] accumulates results one at a time, so a running run's progress snapshot costs
//! O(policies x tasks), not O(results); the finished run's statistics come from the same
//! tally's per-condition outcomes.

use pelican_stats::{BootstrapConfig, Interval, RankingIntervals, RankingMetrics};
use serde::Serialize;

use crate::error::EngineError;
use crate::model_version::ModelVersion;
use crate::ranking::{BootstrapInput, PolicyInput, ValidRankPolicies, rank_policies};
use crate::run_store::{RunState, StoredResult};
use crate::runs::gates::{self, GateInputs, GateOutcome};
use crate::runs::pairwise::{PairwiseInputs, PairwiseStats, pairwise_stats};
use crate::suite::{SuiteGate, ValidSuite};

/// Where a policy's reference success rate comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceSource {
    /// `reference_success_rate` in the suite.
    Suite,
    /// The simulator's ground truth of the evaluated episodes.
    Episodes,
}

/// One task (dataset slot) of one policy.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskStats {
    pub task: String,
    pub conditions: u64,
    pub successes: u64,
    pub estimated_success_rate: Option<f64>,
    pub estimated_wilson: Option<Interval>,
    /// Ground truth of the evaluated episodes of this task.
    pub reference_success_rate: Option<f64>,
}

/// One policy.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PolicyStats {
    pub name: String,
    /// Finished conditions.
    pub conditions: u64,
    /// Estimated successes (z = 1) among them.
    pub successes: u64,
    pub estimated_success_rate: Option<f64>,
    pub estimated_wilson: Option<Interval>,
    pub reference_success_rate: Option<f64>,
    pub reference_source: ReferenceSource,
    /// Ground-truth successes among the finished conditions.
    pub reference_successes: u64,
    pub mean_q: Option<f64>,
    pub mean_p: Option<f64>,
    pub mean_a: Option<f64>,
    pub mean_u: Option<f64>,
    /// 1 = best; ties share the average rank. Present once every policy has a result.
    pub estimated_rank: Option<f64>,
    pub reference_rank: Option<f64>,
    pub tasks: Vec<TaskStats>,
}

/// The ranking table across policies.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RankingStats {
    pub metrics: RankingMetrics,
    /// Paired-bootstrap intervals over conditions; only for a finished run (before that the
    /// policies have different numbers of conditions and nothing is paired).
    pub intervals: Option<RankingIntervals>,
    pub bootstrap: Option<BootstrapConfig>,
}

/// Two neighbours in the estimated order whose intervals overlap.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct UnresolvedPair {
    /// The policy estimated higher.
    pub higher: String,
    pub lower: String,
}

/// Everything a run's numbers say.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunStatistics {
    pub completed: u64,
    pub total: u64,
    /// Every item finished (the ranking has intervals and the gates were evaluated).
    pub complete: bool,
    /// The utility weight and success threshold the evaluator applied (None before any result).
    pub lambda: Option<f64>,
    pub tau_succ: Option<f64>,
    /// Level of the Wilson and bootstrap intervals.
    pub confidence: f64,
    /// Task names, per dataset slot (empty string until a result of that task is in).
    pub tasks: Vec<String>,
    pub policies: Vec<PolicyStats>,
    pub ranking: Option<RankingStats>,
    /// True when some neighbours in the estimated order have overlapping Wilson intervals.
    pub ranking_unresolved: bool,
    pub unresolved_pairs: Vec<UnresolvedPair>,
    /// Evaluated only once every item finished; empty before.
    pub gates: Vec<GateOutcome>,
    /// The Bradley-Terry ranking from pairwise judgements on q, once every item finished and
    /// with at least two policies (docs/ARCHITECTURE.md, "Reward, GRPO and Bradley-Terry").
    pub pairwise: Option<PairwiseStats>,
}

impl RunStatistics {
    /// True when every evaluated gate passed (also when there are none).
    pub fn gates_passed(&self) -> bool {
        self.gates.iter().all(|g| g.passed)
    }
}

/// A run as a caller sees it: identity, state and statistics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    pub run_id: String,
    pub suite_name: String,
    pub suite_sha256: String,
    /// Hash of the episodes' contents the run evaluates (empty when unknown, e.g. a summary
    /// built from a server's answer).
    pub inputs_sha256: String,
    pub state: RunState,
    /// Why the run failed, or that its process stopped (interrupted).
    pub error: Option<String>,
    /// The record says running, but no process works on it: resume it.
    pub interrupted: bool,
    pub models: Vec<ModelVersion>,
    /// Unix seconds.
    pub created: i64,
    pub finished: Option<i64>,
    pub statistics: RunStatistics,
}

#[derive(Debug, Clone, Default)]
struct Counts {
    n: u64,
    successes: u64,
    reference: u64,
}

#[derive(Debug, Clone)]
struct PolicyTally {
    counts: Counts,
    sums: [f64; 4],
    /// Per condition: (estimated z, ground truth) once finished.
    outcomes: Vec<Option<(bool, bool)>>,
    /// Per condition: the evaluator's q once finished (the pairwise judgements').
    scores: Vec<Option<f64>>,
    tasks: Vec<Counts>,
}

/// Accumulated results of one run.
#[derive(Debug, Clone)]
pub struct Tally {
    names: Vec<String>,
    given_reference: Vec<Option<f64>>,
    conditions_per_dataset: usize,
    confidence: f64,
    bootstrap: BootstrapConfig,
    tie_margin: f64,
    gates: Vec<SuiteGate>,
    tasks: Vec<String>,
    policies: Vec<PolicyTally>,
    completed: u64,
    lambda: Option<f64>,
    tau_succ: Option<f64>,
}

impl Tally {
    pub fn new(suite: &ValidSuite) -> Self {
        let per_policy = suite.conditions_per_policy();
        let datasets = suite.datasets_per_policy();
        Self {
            names: suite.policies().iter().map(|p| p.name.clone()).collect(),
            given_reference: suite
                .policies()
                .iter()
                .map(|p| p.reference_success_rate)
                .collect(),
            conditions_per_dataset: suite.conditions(),
            confidence: suite.bootstrap().confidence,
            bootstrap: suite.bootstrap(),
            tie_margin: suite.tie_margin(),
            gates: suite.gates().to_vec(),
            tasks: vec![String::new(); datasets],
            policies: suite
                .policies()
                .iter()
                .map(|_| PolicyTally {
                    counts: Counts::default(),
                    sums: [0.0; 4],
                    outcomes: vec![None; per_policy],
                    scores: vec![None; per_policy],
                    tasks: vec![Counts::default(); datasets],
                })
                .collect(),
            completed: 0,
            lambda: None,
            tau_succ: None,
        }
    }

    /// A tally of `results` (e.g. everything stored for a run).
    pub fn of(suite: &ValidSuite, results: &[StoredResult]) -> Result<Self, EngineError> {
        let mut tally = Self::new(suite);
        for result in results {
            tally.add(result)?;
        }
        Ok(tally)
    }

    /// Every item of the run.
    pub fn total(&self) -> u64 {
        (self.names.len() * self.per_policy()) as u64
    }

    pub fn completed(&self) -> u64 {
        self.completed
    }

    fn per_policy(&self) -> usize {
        self.policies.first().map_or(0, |p| p.outcomes.len())
    }

    /// Adds one result; a second result for the same item is ignored (returns false). A result
    /// that does not belong to the suite (unknown policy, condition out of range) is an error:
    /// the store and the suite disagree.
    pub fn add(&mut self, result: &StoredResult) -> Result<bool, EngineError> {
        let policy = self
            .names
            .iter()
            .position(|n| *n == result.policy)
            .ok_or_else(|| {
                EngineError::Internal(format!(
                    "stored result of policy `{}`, which the suite does not have",
                    result.policy
                ))
            })?;
        let condition = usize::try_from(result.condition).unwrap_or(usize::MAX);
        let per_dataset = self.conditions_per_dataset.max(1);
        let tally = &mut self.policies[policy];
        let Some(slot) = tally.outcomes.get_mut(condition) else {
            return Err(EngineError::Internal(format!(
                "stored result of condition {condition}, the suite has {} per policy",
                tally.outcomes.len()
            )));
        };
        if slot.is_some() {
            return Ok(false);
        }
        *slot = Some((result.success, result.reference_success));
        tally.scores[condition] = Some(result.q);
        let dataset = condition / per_dataset;
        for counts in [&mut tally.counts, &mut tally.tasks[dataset]] {
            counts.n += 1;
            counts.successes += u64::from(result.success);
            counts.reference += u64::from(result.reference_success);
        }
        for (sum, value) in tally
            .sums
            .iter_mut()
            .zip([result.q, result.p, result.a, result.u])
        {
            *sum += value;
        }
        if self.tasks[dataset].is_empty() {
            self.tasks[dataset] = result.task.clone();
        }
        self.lambda.get_or_insert(result.lambda);
        self.tau_succ.get_or_insert(result.tau_succ);
        self.completed += 1;
        Ok(true)
    }

    /// The statistics of what has been added so far.
    pub fn statistics(&self) -> Result<RunStatistics, EngineError> {
        let complete = self.completed == self.total();
        let mut policies: Vec<PolicyStats> = self
            .names
            .iter()
            .zip(&self.policies)
            .zip(&self.given_reference)
            .map(|((name, tally), given)| self.policy_stats(name, tally, *given))
            .collect::<Result<_, _>>()?;
        let ranking = self.ranking(complete, &mut policies)?;
        let unresolved_pairs = unresolved_pairs(&policies);
        let gates = match (complete, &ranking) {
            (true, ranking) => {
                let outcomes: Vec<Vec<bool>> = self
                    .policies
                    .iter()
                    .map(|t| {
                        t.outcomes
                            .iter()
                            .map(|o| o.is_some_and(|(z, _)| z))
                            .collect()
                    })
                    .collect();
                let estimated: Vec<f64> = policies
                    .iter()
                    .map(|p| p.estimated_success_rate.unwrap_or(0.0))
                    .collect();
                let inputs = GateInputs {
                    names: &self.names,
                    outcomes: &outcomes,
                    estimated: &estimated,
                    metrics: ranking.as_ref().map(|r| &r.metrics),
                };
                self.gates
                    .iter()
                    .map(|g| gates::evaluate(g, &inputs))
                    .collect()
            }
            (false, _) => Vec::new(),
        };
        let pairwise = if complete {
            self.pairwise(&policies)
        } else {
            None
        };
        Ok(RunStatistics {
            completed: self.completed,
            total: self.total(),
            complete,
            lambda: self.lambda,
            tau_succ: self.tau_succ,
            confidence: self.confidence,
            tasks: self.tasks.clone(),
            policies,
            ranking,
            ranking_unresolved: !unresolved_pairs.is_empty(),
            unresolved_pairs,
            gates,
            pairwise,
        })
    }

    /// The pairwise ranking of a finished run: q of every policy at every shared condition
    /// (condition c is the same initial condition for every policy).
    fn pairwise(&self, policies: &[PolicyStats]) -> Option<PairwiseStats> {
        let scores: Vec<Vec<f64>> = self
            .policies
            .iter()
            .map(|t| t.scores.iter().copied().collect::<Option<Vec<f64>>>())
            .collect::<Option<_>>()?;
        let estimated: Vec<f64> = policies
            .iter()
            .map(|p| p.estimated_success_rate.unwrap_or(0.0))
            .collect();
        let reference: Option<Vec<f64>> =
            policies.iter().map(|p| p.reference_success_rate).collect();
        pairwise_stats(&PairwiseInputs {
            names: &self.names,
            scores: &scores,
            estimated: &estimated,
            reference: reference.as_deref(),
            tie_margin: self.tie_margin,
            confidence: self.confidence,
        })
    }

    fn policy_stats(
        &self,
        name: &str,
        tally: &PolicyTally,
        given: Option<f64>,
    ) -> Result<PolicyStats, EngineError> {
        let Counts {
            n,
            successes,
            reference,
        } = tally.counts;
        let rate = |k: u64, n: u64| (n > 0).then(|| k as f64 / n as f64);
        let mean = |i: usize| (n > 0).then(|| tally.sums[i] / n as f64);
        let tasks = self
            .tasks
            .iter()
            .zip(&tally.tasks)
            .map(|(task, c)| {
                Ok(TaskStats {
                    task: task.clone(),
                    conditions: c.n,
                    successes: c.successes,
                    estimated_success_rate: rate(c.successes, c.n),
                    estimated_wilson: self.wilson(c.successes, c.n)?,
                    reference_success_rate: rate(c.reference, c.n),
                })
            })
            .collect::<Result<Vec<_>, EngineError>>()?;
        Ok(PolicyStats {
            name: name.to_string(),
            conditions: n,
            successes,
            estimated_success_rate: rate(successes, n),
            estimated_wilson: self.wilson(successes, n)?,
            reference_success_rate: given.or_else(|| rate(reference, n)),
            reference_source: match given {
                Some(_) => ReferenceSource::Suite,
                None => ReferenceSource::Episodes,
            },
            reference_successes: reference,
            mean_q: mean(0),
            mean_p: mean(1),
            mean_a: mean(2),
            mean_u: mean(3),
            estimated_rank: None,
            reference_rank: None,
            tasks,
        })
    }

    fn wilson(&self, successes: u64, n: u64) -> Result<Option<Interval>, EngineError> {
        if n == 0 {
            return Ok(None);
        }
        pelican_stats::wilson_interval(successes, n, self.confidence)
            .map(Some)
            .map_err(|e| EngineError::Internal(format!("wilson interval: {e}")))
    }

    /// The ranking table, via [`rank_policies`]: with per-condition outcomes (and so paired
    /// bootstrap intervals) once every item is done, on the rates of the finished items before.
    fn ranking(
        &self,
        complete: bool,
        policies: &mut [PolicyStats],
    ) -> Result<Option<RankingStats>, EngineError> {
        if policies.len() < 2 || policies.iter().any(|p| p.conditions == 0) {
            return Ok(None);
        }
        let per_condition_reference = self.given_reference.iter().all(Option::is_none);
        let inputs: Vec<PolicyInput> = policies
            .iter()
            .zip(&self.policies)
            .map(|(stats, tally)| {
                let mut input = PolicyInput {
                    name: stats.name.clone(),
                    estimated_success_rate: stats.estimated_success_rate.unwrap_or(0.0),
                    reference_success_rate: stats.reference_success_rate.unwrap_or(0.0),
                    ..PolicyInput::default()
                };
                if complete {
                    let outcomes = tally.outcomes.iter().flatten();
                    input.estimated_outcomes = outcomes
                        .clone()
                        .map(|&(z, _)| f64::from(u8::from(z)))
                        .collect();
                    if per_condition_reference {
                        input.reference_outcomes =
                            outcomes.map(|&(_, r)| f64::from(u8::from(r))).collect();
                    }
                }
                input
            })
            .collect();
        let bootstrap = complete.then_some(BootstrapInput {
            resamples: u32::try_from(self.bootstrap.resamples).unwrap_or(u32::MAX),
            confidence: self.bootstrap.confidence,
            seed: self.bootstrap.seed,
        });
        let request = ValidRankPolicies::new(inputs, bootstrap)
            .map_err(|e| EngineError::Internal(format!("ranking of a validated suite: {e}")))?;
        let report = rank_policies(&request)?;
        for (stats, ranked) in policies.iter_mut().zip(&report.policies) {
            stats.estimated_rank = Some(ranked.estimated_rank);
            stats.reference_rank = Some(ranked.reference_rank);
        }
        Ok(Some(RankingStats {
            metrics: report.metrics,
            bootstrap: report.intervals.as_ref().map(|_| report.bootstrap),
            intervals: report.intervals,
        }))
    }
}

/// Neighbours in descending estimated order (ties in suite order) whose Wilson intervals
/// overlap: the data cannot tell their order apart.
fn unresolved_pairs(policies: &[PolicyStats]) -> Vec<UnresolvedPair> {
    let mut order: Vec<&PolicyStats> = policies
        .iter()
        .filter(|p| p.estimated_wilson.is_some())
        .collect();
    order.sort_by(|a, b| {
        b.estimated_success_rate
            .unwrap_or(0.0)
            .total_cmp(&a.estimated_success_rate.unwrap_or(0.0))
    });
    order
        .windows(2)
        .filter_map(|pair| {
            let (hi, lo) = (pair[0], pair[1]);
            let (h, l) = (hi.estimated_wilson?, lo.estimated_wilson?);
            (h.lower <= l.upper).then(|| UnresolvedPair {
                higher: hi.name.clone(),
                lower: lo.name.clone(),
            })
        })
        .collect()
}
