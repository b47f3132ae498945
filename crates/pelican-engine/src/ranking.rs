//! Policy ranking from success rates (report Sec. 4.6, "Evaluation metrics").
//!
//! Given K policies with estimated success rates s (from imagined rollouts) and reference rates r
//! (from the real robot or the reference world), report how well s orders the policies like r:
//! Pearson, Spearman, Kendall tau-b, MMRV and MAE, with paired-bootstrap intervals over
//! evaluation conditions when per-condition outcomes are given.

use pelican_stats::{
    BootstrapConfig, Interval, RankingIntervals, RankingMetrics, ReferenceOutcomes,
};

use crate::error::EngineError;
use crate::validation::{FieldPath, ValidationError, check_count, check_in_range};

/// Most policies in one ranking request.
pub const MAX_POLICIES: usize = 1024;
/// Most per-condition outcomes per policy.
pub const MAX_OUTCOMES_PER_POLICY: usize = 100_000;
/// Longest policy name in bytes.
pub const MAX_NAME_BYTES: usize = 256;
/// Most bootstrap resamples.
pub const MAX_RESAMPLES: usize = 100_000;
/// Default bootstrap resamples when the request leaves it 0.
pub const DEFAULT_RESAMPLES: usize = 2000;
/// Default confidence level when the request leaves it 0.
pub const DEFAULT_CONFIDENCE: f64 = 0.95;
/// Bound on bootstrap work, resamples x policies x conditions, so one request cannot occupy the
/// server for minutes.
pub const MAX_BOOTSTRAP_WORK: u64 = 2_000_000_000;

/// One policy as a caller describes it (unchecked).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PolicyInput {
    pub name: String,
    pub estimated_success_rate: f64,
    pub reference_success_rate: f64,
    /// Per-condition estimated outcomes in [0, 1]; empty when only rates are known.
    pub estimated_outcomes: Vec<f64>,
    /// Per-condition reference outcomes in [0, 1]; empty when only rates are known.
    pub reference_outcomes: Vec<f64>,
}

/// Bootstrap settings as a caller gives them; zeros select the defaults.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BootstrapInput {
    pub resamples: u32,
    pub confidence: f64,
    pub seed: u64,
}

/// A ranking request whose every invariant holds: 2..=1024 policies, rates and outcomes finite
/// and in [0, 1], per-condition outcomes either for all policies or none, with one count.
#[derive(Debug, Clone)]
pub struct ValidRankPolicies {
    names: Vec<String>,
    estimated: Vec<f64>,
    reference: Vec<f64>,
    estimated_outcomes: Option<Vec<Vec<f64>>>,
    reference_outcomes: Option<Vec<Vec<f64>>>,
    bootstrap: BootstrapConfig,
}

impl ValidRankPolicies {
    /// Checks `policies` (field path `policies`) and `bootstrap` (field path `bootstrap`).
    pub fn new(
        policies: Vec<PolicyInput>,
        bootstrap: Option<BootstrapInput>,
    ) -> Result<Self, ValidationError> {
        let root = FieldPath::root("policies");
        check_count(&root, policies.len(), 2, MAX_POLICIES)?;

        let with_estimated = policies
            .iter()
            .filter(|p| !p.estimated_outcomes.is_empty())
            .count();
        let with_reference = policies
            .iter()
            .filter(|p| !p.reference_outcomes.is_empty())
            .count();
        let conditions = check_outcome_presence(&policies, with_estimated, with_reference)?;

        let mut names = Vec::with_capacity(policies.len());
        let mut estimated = Vec::with_capacity(policies.len());
        let mut reference = Vec::with_capacity(policies.len());
        let mut estimated_outcomes = Vec::new();
        let mut reference_outcomes = Vec::new();
        for (i, policy) in policies.into_iter().enumerate() {
            let path = root.index(i);
            let name = check_name(&path.field("name"), policy.name, &names)?;
            let est_path = path.field("estimated_outcomes");
            let ref_path = path.field("reference_outcomes");
            let est_rate = if with_estimated > 0 {
                let outcomes = check_outcomes(&est_path, &policy.estimated_outcomes)?;
                let rate = mean(&outcomes);
                estimated_outcomes.push(outcomes);
                rate
            } else {
                check_in_range(
                    &path.field("estimated_success_rate"),
                    policy.estimated_success_rate,
                    0.0,
                    1.0,
                )?
            };
            let ref_rate = if with_reference > 0 {
                let outcomes = check_outcomes(&ref_path, &policy.reference_outcomes)?;
                let rate = mean(&outcomes);
                reference_outcomes.push(outcomes);
                rate
            } else {
                check_in_range(
                    &path.field("reference_success_rate"),
                    policy.reference_success_rate,
                    0.0,
                    1.0,
                )?
            };
            names.push(name);
            estimated.push(est_rate);
            reference.push(ref_rate);
        }

        let bootstrap = check_bootstrap(bootstrap.unwrap_or_default(), names.len(), conditions)?;
        Ok(Self {
            names,
            estimated,
            reference,
            estimated_outcomes: (with_estimated > 0).then_some(estimated_outcomes),
            reference_outcomes: (with_reference > 0).then_some(reference_outcomes),
            bootstrap,
        })
    }

    pub fn len(&self) -> usize {
        self.names.len()
    }

    pub fn is_empty(&self) -> bool {
        self.names.is_empty()
    }

    pub fn estimated(&self) -> &[f64] {
        &self.estimated
    }

    pub fn reference(&self) -> &[f64] {
        &self.reference
    }
}

/// Per-condition outcomes must be given for every policy or for none, with one count; the
/// reference outcomes additionally need estimated ones (the pairing is over conditions).
fn check_outcome_presence(
    policies: &[PolicyInput],
    with_estimated: usize,
    with_reference: usize,
) -> Result<usize, ValidationError> {
    let root = FieldPath::root("policies");
    type Outcomes = fn(&PolicyInput) -> &[f64];
    let outcome_lists: [(usize, &str, Outcomes); 2] = [
        (with_estimated, "estimated_outcomes", |p| {
            &p.estimated_outcomes
        }),
        (with_reference, "reference_outcomes", |p| {
            &p.reference_outcomes
        }),
    ];
    for (count, field, outcomes) in outcome_lists {
        if count > 0 && count < policies.len() {
            let missing = policies
                .iter()
                .position(|p| outcomes(p).is_empty())
                .unwrap_or(0);
            return Err(root.index(missing).field(field).error(format!(
                "per-condition outcomes must be given for every policy or for none; \
                 {count} of {} policies have them",
                policies.len()
            )));
        }
    }
    if with_reference > 0 && with_estimated == 0 {
        return Err(root.index(0).field("estimated_outcomes").error(
            "reference_outcomes need estimated_outcomes over the same conditions for a paired bootstrap",
        ));
    }
    if with_estimated == 0 {
        return Ok(0);
    }
    let conditions = policies[0].estimated_outcomes.len();
    for (i, p) in policies.iter().enumerate() {
        let path = root.index(i);
        if p.estimated_outcomes.len() != conditions {
            return Err(path.field("estimated_outcomes").error(format!(
                "every policy needs the same number of conditions: policies[0] has {conditions}, this one has {}",
                p.estimated_outcomes.len()
            )));
        }
        if with_reference > 0 && p.reference_outcomes.len() != conditions {
            return Err(path.field("reference_outcomes").error(format!(
                "must have as many conditions as estimated_outcomes ({conditions}), got {}",
                p.reference_outcomes.len()
            )));
        }
    }
    Ok(conditions)
}

fn check_name(path: &FieldPath, name: String, seen: &[String]) -> Result<String, ValidationError> {
    if name.len() > MAX_NAME_BYTES {
        return Err(path.error(format!(
            "must be at most {MAX_NAME_BYTES} bytes, got {}",
            name.len()
        )));
    }
    if !name.is_empty() && seen.contains(&name) {
        return Err(path.error(format!("must be unique, `{name}` appears twice")));
    }
    Ok(name)
}

fn check_outcomes(path: &FieldPath, outcomes: &[f64]) -> Result<Vec<f64>, ValidationError> {
    check_count(path, outcomes.len(), 1, MAX_OUTCOMES_PER_POLICY)?;
    outcomes
        .iter()
        .enumerate()
        .map(|(j, &v)| check_in_range(&path.index(j), v, 0.0, 1.0))
        .collect()
}

fn check_bootstrap(
    input: BootstrapInput,
    policies: usize,
    conditions: usize,
) -> Result<BootstrapConfig, ValidationError> {
    let path = FieldPath::root("bootstrap");
    let resamples = match input.resamples as usize {
        0 => DEFAULT_RESAMPLES,
        n if n > MAX_RESAMPLES => {
            return Err(path
                .field("resamples")
                .error(format!("must be at most {MAX_RESAMPLES}, got {n}")));
        }
        n => n,
    };
    let confidence = if input.confidence == 0.0 {
        DEFAULT_CONFIDENCE
    } else if input.confidence.is_finite() && input.confidence > 0.0 && input.confidence < 1.0 {
        input.confidence
    } else {
        return Err(path.field("confidence").error(format!(
            "must be inside (0, 1) (or 0 for the default {DEFAULT_CONFIDENCE}), got {}",
            input.confidence
        )));
    };
    let work = resamples as u64 * policies as u64 * conditions as u64;
    if work > MAX_BOOTSTRAP_WORK {
        return Err(path.field("resamples").error(format!(
            "resamples x policies x conditions must be at most {MAX_BOOTSTRAP_WORK}, got {work}"
        )));
    }
    Ok(BootstrapConfig {
        resamples,
        confidence,
        seed: input.seed,
    })
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

/// One policy in a ranking report.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyRank {
    pub name: String,
    pub estimated_success_rate: f64,
    pub reference_success_rate: f64,
    /// 1 = best; ties share the average rank.
    pub estimated_rank: f64,
    pub reference_rank: f64,
    /// Wilson interval of the estimate, when its per-condition outcomes are binary.
    pub estimated_wilson: Option<Interval>,
}

/// The answer to a ranking request.
#[derive(Debug, Clone)]
pub struct RankingReport {
    pub metrics: RankingMetrics,
    /// Paired-bootstrap intervals, when per-condition outcomes were given.
    pub intervals: Option<RankingIntervals>,
    /// Resamples and confidence of `intervals`.
    pub bootstrap: BootstrapConfig,
    pub policies: Vec<PolicyRank>,
}

/// Ranking statistics of `request`.
pub fn rank_policies(request: &ValidRankPolicies) -> Result<RankingReport, EngineError> {
    let metrics = pelican_stats::ranking_metrics(&request.estimated, &request.reference)
        .map_err(|e| EngineError::Internal(format!("ranking metrics on validated input: {e}")))?;
    let intervals = match &request.estimated_outcomes {
        None => None,
        Some(outcomes) => {
            let reference = match &request.reference_outcomes {
                Some(r) => ReferenceOutcomes::PerCondition(r),
                None => ReferenceOutcomes::Rates(&request.reference),
            };
            Some(
                pelican_stats::paired_bootstrap(outcomes, reference, &request.bootstrap).map_err(
                    |e| EngineError::Internal(format!("bootstrap on validated input: {e}")),
                )?,
            )
        }
    };
    let estimated_ranks = descending_average_ranks(&request.estimated);
    let reference_ranks = descending_average_ranks(&request.reference);
    let policies = (0..request.len())
        .map(|i| {
            let estimated_wilson = match &request.estimated_outcomes {
                Some(outcomes) => binary_wilson(&outcomes[i], request.bootstrap.confidence)?,
                None => None,
            };
            Ok(PolicyRank {
                name: request.names[i].clone(),
                estimated_success_rate: request.estimated[i],
                reference_success_rate: request.reference[i],
                estimated_rank: estimated_ranks[i],
                reference_rank: reference_ranks[i],
                estimated_wilson,
            })
        })
        .collect::<Result<Vec<_>, EngineError>>()?;
    Ok(RankingReport {
        metrics,
        intervals,
        bootstrap: request.bootstrap,
        policies,
    })
}

/// Wilson interval when every outcome is exactly 0 or 1; None for graded outcomes.
fn binary_wilson(outcomes: &[f64], confidence: f64) -> Result<Option<Interval>, EngineError> {
    if outcomes.iter().any(|&v| v != 0.0 && v != 1.0) {
        return Ok(None);
    }
    let successes = outcomes.iter().filter(|&&v| v == 1.0).count() as u64;
    pelican_stats::wilson_interval(successes, outcomes.len() as u64, confidence)
        .map(Some)
        .map_err(|e| EngineError::Internal(format!("wilson interval on validated input: {e}")))
}

/// Ranks with 1 = highest value; tied values share the mean of the ranks they span.
pub fn descending_average_ranks(values: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[b].total_cmp(&values[a]));
    let mut ranks = vec![0.0; values.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && values[order[end]] == values[order[start]] {
            end += 1;
        }
        // Positions start..end hold ranks start+1..=end; their mean is (start + 1 + end) / 2.
        let rank = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = rank;
        }
        start = end;
    }
    ranks
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rates(est: &[f64], reference: &[f64]) -> Vec<PolicyInput> {
        est.iter()
            .zip(reference)
            .enumerate()
            .map(|(i, (&e, &r))| PolicyInput {
                name: format!("p{i}"),
                estimated_success_rate: e,
                reference_success_rate: r,
                ..Default::default()
            })
            .collect()
    }

    #[test]
    fn average_ranks_share_ties() {
        assert_eq!(
            descending_average_ranks(&[0.2, 0.9, 0.2, 0.5]),
            vec![3.5, 1.0, 3.5, 2.0]
        );
    }

    #[test]
    fn perfect_agreement_ranks_exactly() {
        let req = ValidRankPolicies::new(rates(&[0.1, 0.4, 0.5, 0.9], &[0.2, 0.3, 0.6, 0.8]), None)
            .unwrap();
        let report = rank_policies(&req).unwrap();
        let spearman = report.metrics.spearman.unwrap();
        assert!((spearman.value - 1.0).abs() < 1e-12);
        assert_eq!(report.metrics.mmrv, 0.0);
        // |0.1-0.2| + |0.4-0.3| + |0.5-0.6| + |0.9-0.8| = 0.4 over 4 policies = 10 pp.
        assert!((report.metrics.mae_pp - 10.0).abs() < 1e-9);
        assert!(report.intervals.is_none());
        assert_eq!(report.policies[3].estimated_rank, 1.0);
    }

    #[test]
    fn rejects_bad_rates_with_field_paths() {
        let err = ValidRankPolicies::new(rates(&[0.1, 1.5], &[0.2, 0.3]), None).unwrap_err();
        assert_eq!(err.field, "policies[1].estimated_success_rate");
        let err = ValidRankPolicies::new(rates(&[0.1, 0.2], &[f64::NAN, 0.3]), None).unwrap_err();
        assert_eq!(err.field, "policies[0].reference_success_rate");
        let err = ValidRankPolicies::new(rates(&[0.1], &[0.2]), None).unwrap_err();
        assert_eq!(err.field, "policies");
    }

    #[test]
    fn outcomes_drive_rates_and_intervals() {
        let mut policies = rates(&[0.0, 0.0, 0.0], &[0.2, 0.5, 0.9]);
        policies[0].estimated_outcomes = vec![0.0, 0.0, 1.0, 0.0];
        policies[1].estimated_outcomes = vec![1.0, 0.0, 1.0, 0.0];
        policies[2].estimated_outcomes = vec![1.0, 1.0, 1.0, 0.0];
        let req = ValidRankPolicies::new(
            policies,
            Some(BootstrapInput {
                resamples: 200,
                confidence: 0.9,
                seed: 7,
            }),
        )
        .unwrap();
        assert_eq!(req.estimated(), &[0.25, 0.5, 0.75]);
        let report = rank_policies(&req).unwrap();
        assert!(report.intervals.is_some());
        let wilson = report.policies[1].estimated_wilson.unwrap();
        assert!(wilson.lower < 0.5 && wilson.upper > 0.5);
    }

    #[test]
    fn outcomes_must_be_all_or_none_with_one_count() {
        let mut policies = rates(&[0.0, 0.0], &[0.2, 0.5]);
        policies[0].estimated_outcomes = vec![1.0, 0.0];
        let err = ValidRankPolicies::new(policies.clone(), None).unwrap_err();
        assert_eq!(err.field, "policies[1].estimated_outcomes");
        policies[1].estimated_outcomes = vec![1.0];
        let err = ValidRankPolicies::new(policies, None).unwrap_err();
        assert_eq!(err.field, "policies[1].estimated_outcomes");
    }

    #[test]
    fn duplicate_names_and_bad_bootstrap_are_rejected() {
        let mut policies = rates(&[0.1, 0.2], &[0.2, 0.5]);
        policies[1].name = "p0".into();
        let err = ValidRankPolicies::new(policies, None).unwrap_err();
        assert_eq!(err.field, "policies[1].name");
        let err = ValidRankPolicies::new(
            rates(&[0.1, 0.2], &[0.2, 0.5]),
            Some(BootstrapInput {
                resamples: 0,
                confidence: 1.5,
                seed: 0,
            }),
        )
        .unwrap_err();
        assert_eq!(err.field, "bootstrap.confidence");
    }
}
