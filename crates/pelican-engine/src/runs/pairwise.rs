//! A finished run's pairwise ranking beside its success-rate ranking (issue 18, item 4;
//! docs/ARCHITECTURE.md, "Reward, GRPO and Bradley-Terry"): at every condition, every pair of
//! policies is judged on the evaluator's q (a win when the difference exceeds the suite's
//! `[pairwise] tie_margin`, a tie otherwise), the judgements are fitted by
//! [`pelican_stats::fit_pairwise`] (Davidson's tie model when there is a tie, plain
//! Bradley-Terry otherwise), and the fit's log-strengths are compared with the success rates by
//! Kendall's tau-b.
//!
//! Data without a finite estimate (one policy never loses, every judgement a tie) is
//! [`PairwiseOutcome::NotRankable`] with a reason naming the policies; it never fails the run.

use pelican_stats::{
    Correlation, Interval, PairwiseDegeneracy, PairwiseFit, PairwiseModel, StatsError,
    fit_pairwise, judgements_from_scores, kendall_tau_b,
};
use serde::Serialize;

/// One policy of a pairwise ranking.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairwisePolicy {
    pub name: String,
    /// Log-strength `theta`, centred so that the policies' sum to 0.
    pub log_strength: f64,
    pub standard_error: f64,
    /// Wald interval `theta +- z SE` at the run's confidence.
    pub interval: Interval,
    /// 1 = strongest; equal strengths share the better rank.
    pub rank: usize,
    /// The range of ranks the intervals allow.
    pub best_rank: usize,
    pub worst_rank: usize,
}

/// A fitted pairwise ranking.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairwiseRanking {
    pub model: PairwiseModel,
    /// Davidson's tie parameter `nu` (None under plain Bradley-Terry).
    pub tie_parameter: Option<f64>,
    pub log_likelihood: f64,
    /// Strongest first.
    pub policies: Vec<PairwisePolicy>,
    /// Kendall's tau-b between the log-strengths and the estimated success rates (None when a
    /// side is constant).
    pub kendall_estimated: Option<Correlation>,
    /// The same against the reference success rates (None when a side is constant or a
    /// reference is missing).
    pub kendall_reference: Option<Correlation>,
}

/// What the fit gave.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum PairwiseOutcome {
    Ranked(PairwiseRanking),
    /// No finite maximum-likelihood estimate (or another reason the fit failed), in words that
    /// name the policies.
    NotRankable {
        reason: String,
    },
}

/// The pairwise section of a finished run's statistics.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairwiseStats {
    pub tie_margin: f64,
    /// Level of the intervals.
    pub confidence: f64,
    /// Judgements: conditions x policy pairs.
    pub judgements: u64,
    pub decisive: u64,
    pub ties: u64,
    pub outcome: PairwiseOutcome,
}

impl PairwiseStats {
    /// The reason when the data could not be ranked.
    pub fn not_rankable(&self) -> Option<&str> {
        match &self.outcome {
            PairwiseOutcome::Ranked(_) => None,
            PairwiseOutcome::NotRankable { reason } => Some(reason),
        }
    }
}

/// The inputs of [`pairwise_stats`], one entry per policy in suite order.
pub struct PairwiseInputs<'a> {
    pub names: &'a [String],
    /// `scores[policy][condition]`: the evaluator's q; every policy has every condition.
    pub scores: &'a [Vec<f64>],
    pub estimated: &'a [f64],
    /// None when some policy has no reference rate.
    pub reference: Option<&'a [f64]>,
    pub tie_margin: f64,
    pub confidence: f64,
}

/// Judges, fits and ranks; `None` with fewer than 2 policies or no conditions.
pub fn pairwise_stats(inputs: &PairwiseInputs<'_>) -> Option<PairwiseStats> {
    let names = inputs.names;
    if names.len() < 2 || inputs.scores.first().is_none_or(Vec::is_empty) {
        return None;
    }
    let mut stats = PairwiseStats {
        tie_margin: inputs.tie_margin,
        confidence: inputs.confidence,
        judgements: 0,
        decisive: 0,
        ties: 0,
        outcome: PairwiseOutcome::NotRankable {
            reason: String::new(),
        },
    };
    let judgements = match judgements_from_scores(inputs.scores, inputs.tie_margin) {
        Ok(j) => j,
        Err(e) => {
            stats.outcome = not_rankable(format!("the judgements could not be formed: {e}"));
            return Some(stats);
        }
    };
    stats.judgements = judgements.len() as u64;
    stats.ties = judgements
        .iter()
        .filter(|j| j.outcome == pelican_stats::Outcome::Tie)
        .count() as u64;
    stats.decisive = stats.judgements - stats.ties;
    stats.outcome = match fit_pairwise(names.len(), &judgements) {
        Ok(fit) => match ranked(&fit, inputs) {
            Ok(r) => PairwiseOutcome::Ranked(r),
            Err(e) => not_rankable(format!("the ranking failed: {e}")),
        },
        Err(e) => not_rankable(reason(&e, names, inputs.tie_margin)),
    };
    Some(stats)
}

fn not_rankable(reason: String) -> PairwiseOutcome {
    PairwiseOutcome::NotRankable { reason }
}

fn ranked(fit: &PairwiseFit, inputs: &PairwiseInputs<'_>) -> Result<PairwiseRanking, StatsError> {
    let policies = fit
        .ranking(inputs.confidence)?
        .into_iter()
        .map(|r| PairwisePolicy {
            name: inputs.names[r.item].clone(),
            log_strength: r.log_strength,
            standard_error: r.standard_error,
            interval: r.interval,
            rank: r.rank,
            best_rank: r.best_rank,
            worst_rank: r.worst_rank,
        })
        .collect();
    let kendall_estimated = kendall_tau_b(&fit.log_strengths, inputs.estimated)?;
    let kendall_reference = match inputs.reference {
        Some(reference) => kendall_tau_b(&fit.log_strengths, reference)?,
        None => None,
    };
    Ok(PairwiseRanking {
        model: fit.model,
        tie_parameter: fit.tie_parameter(),
        log_likelihood: fit.log_likelihood,
        policies,
        kendall_estimated,
        kendall_reference,
    })
}

fn named(items: &[usize], names: &[String]) -> String {
    items
        .iter()
        .map(|&i| names.get(i).map_or_else(|| format!("#{i}"), Clone::clone))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Why the fit has no estimate, naming policies instead of item indices.
fn reason(error: &StatsError, names: &[String], margin: f64) -> String {
    let StatsError::NoMaximumLikelihood { reason, .. } = error else {
        return format!("the fit failed: {error}");
    };
    let all: Vec<usize> = (0..names.len()).collect();
    match reason {
        PairwiseDegeneracy::Unbeaten { items } => format!(
            "{} never lose{} to {} at tie margin {margin}, so their Bradley-Terry strengths \
             would be infinite",
            named(items, names),
            if items.len() == 1 { "s" } else { "" },
            named(
                &all.iter()
                    .copied()
                    .filter(|i| !items.contains(i))
                    .collect::<Vec<_>>(),
                names
            ),
        ),
        PairwiseDegeneracy::Disconnected { items } => format!(
            "{} are never compared, directly or through other policies, with {}",
            named(items, names),
            named(&[0], names)
        ),
        PairwiseDegeneracy::NoTies => format!(
            "no judgement among {} is a tie, so Davidson's tie parameter would be 0",
            named(&all, names)
        ),
        PairwiseDegeneracy::NoDecisiveOutcome => format!(
            "every judgement among {} is a tie at tie margin {margin}, so Davidson's tie \
             parameter would be infinite",
            named(&all, names)
        ),
    }
}
