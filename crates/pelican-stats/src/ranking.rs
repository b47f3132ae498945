//! All ranking metrics of one estimate-vs-reference comparison (report Sec. 4.6, Table of
//! evaluator ranking results): the bundle the server returns and the report prints.

use serde::Serialize;

use crate::correlation::{Correlation, pearson, spearman};
use crate::error::StatsError;
use crate::kendall::kendall_tau_b;
use crate::mmrv::{mae_pp_unchecked, mmrv_unchecked};
use crate::validation::paired_rates;

/// Ranking agreement between estimated and reference per-policy success rates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RankingMetrics {
    /// Pearson's r (`None` when either side is constant).
    pub pearson: Option<Correlation>,
    /// Spearman's rho (`None` when either side is constant).
    pub spearman: Option<Correlation>,
    /// Kendall's tau-b (`None` when either side is constant).
    pub kendall: Option<Correlation>,
    /// Mean Maximum Rank Violation in reference units (lower is better).
    pub mmrv: f64,
    /// Mean absolute error in percentage points.
    pub mae_pp: f64,
}

/// Computes every ranking metric for rates `estimate` vs `reference` (one per policy).
///
/// Errors: lengths differ, fewer than 2 policies, or a value that is not a finite rate.
pub fn ranking_metrics(estimate: &[f64], reference: &[f64]) -> Result<RankingMetrics, StatsError> {
    paired_rates(estimate, reference)?;
    ranking_metrics_unchecked(estimate, reference)
}

/// Ranking metrics for inputs already validated as paired rates.
pub(crate) fn ranking_metrics_unchecked(
    estimate: &[f64],
    reference: &[f64],
) -> Result<RankingMetrics, StatsError> {
    Ok(RankingMetrics {
        pearson: pearson(estimate, reference)?,
        spearman: spearman(estimate, reference)?,
        kendall: kendall_tau_b(estimate, reference)?,
        mmrv: mmrv_unchecked(estimate, reference),
        mae_pp: mae_pp_unchecked(estimate, reference),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_estimate_leaves_correlations_undefined_but_errors_defined() {
        let metrics = ranking_metrics(&[0.5, 0.5, 0.5], &[0.1, 0.5, 0.9]).unwrap();
        assert_eq!(metrics.pearson, None);
        assert_eq!(metrics.spearman, None);
        assert_eq!(metrics.kendall, None);
        // Only a policy the reference ranks above another can be violated by a tie:
        // policy 0 none, policy 1 by 0.4 (over policy 0), policy 2 by 0.8 (over policy 0).
        assert!((metrics.mmrv - (0.0 + 0.4 + 0.8) / 3.0).abs() < 1e-12);
        assert!((metrics.mae_pp - 100.0 * 0.8 / 3.0).abs() < 1e-9);
    }

    #[test]
    fn rejects_non_rates() {
        let err = ranking_metrics(&[0.1, 0.2], &[0.3, 2.0]).unwrap_err();
        assert!(err.to_string().contains("`reference[1]` = 2"), "{err}");
    }
}
