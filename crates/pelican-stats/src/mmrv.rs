//! Mean Maximum Rank Violation and mean absolute error between estimated and reference
//! success rates (report Sec. 4.6, docs/ARCHITECTURE.md "Contracts").
//!
//! MMRV is SimplerEnv's definition:
//! `MMRV = (1/K) sum_i max_j |r_i - r_j| * 1[(s_i > s_j) != (r_i > r_j)]`
//! with s the estimate, r the reference, strict comparisons, and the violation measured in
//! reference units. The formula is not symmetric, so the argument order (estimate, reference)
//! is part of the API.

use crate::error::StatsError;
use crate::validation::paired_rates;

/// MMRV of `estimate` against `reference` (success rates in [0, 1], one per policy).
///
/// Errors: lengths differ, fewer than 2 policies, or a value that is not a finite rate.
pub fn mmrv(estimate: &[f64], reference: &[f64]) -> Result<f64, StatsError> {
    paired_rates(estimate, reference)?;
    Ok(mmrv_unchecked(estimate, reference))
}

/// MMRV without input checks (the bootstrap validates once, then calls this per resample).
pub(crate) fn mmrv_unchecked(estimate: &[f64], reference: &[f64]) -> f64 {
    let k = estimate.len();
    let total: f64 = (0..k)
        .map(|i| {
            (0..k)
                .filter(|&j| (estimate[i] > estimate[j]) != (reference[i] > reference[j]))
                .map(|j| (reference[i] - reference[j]).abs())
                .fold(0.0_f64, f64::max)
        })
        .sum();
    total / k as f64
}

/// Mean absolute error in percentage points: `100 * mean |s - r|`.
///
/// Errors: lengths differ, fewer than 2 policies, or a value that is not a finite rate.
pub fn mae_pp(estimate: &[f64], reference: &[f64]) -> Result<f64, StatsError> {
    paired_rates(estimate, reference)?;
    Ok(mae_pp_unchecked(estimate, reference))
}

/// MAE in percentage points without input checks.
pub(crate) fn mae_pp_unchecked(estimate: &[f64], reference: &[f64]) -> f64 {
    let sum: f64 = estimate
        .iter()
        .zip(reference)
        .map(|(s, r)| (s - r).abs())
        .sum();
    100.0 * sum / estimate.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agreeing_order_has_no_violation() {
        assert_eq!(mmrv(&[0.1, 0.5, 0.9], &[0.2, 0.4, 0.8]).unwrap(), 0.0);
    }

    #[test]
    fn argument_order_matters() {
        // Swapping policies 0 and 1 in the estimate: each sees violation |0.2 - 0.6| = 0.4.
        let estimate = [0.6, 0.2, 0.9];
        let reference = [0.2, 0.6, 0.9];
        assert!((mmrv(&estimate, &reference).unwrap() - 0.8 / 3.0).abs() < 1e-15);
        // A tie in the estimate where the reference is strict violates only for the policy
        // the reference ranks higher (strict `>` on both sides); a tie in the reference
        // violates with size |r_i - r_j| = 0.
        let tied_estimate = [0.5, 0.5];
        let strict_reference = [0.1, 0.7];
        assert!((mmrv(&tied_estimate, &strict_reference).unwrap() - 0.3).abs() < 1e-15);
        assert_eq!(mmrv(&strict_reference, &tied_estimate).unwrap(), 0.0);
    }

    #[test]
    fn mae_is_in_percentage_points() {
        assert!((mae_pp(&[0.5, 0.2], &[0.4, 0.4]).unwrap() - 15.0).abs() < 1e-12);
    }

    #[test]
    fn rates_outside_unit_interval_are_rejected() {
        let err = mmrv(&[0.5, 1.5], &[0.1, 0.2]).unwrap_err();
        assert!(
            err.to_string()
                .contains("`estimate[1]` = 1.5 is outside the allowed range [0, 1]"),
            "{err}"
        );
        let err = mae_pp(&[0.5, 0.5], &[0.1, -0.2]).unwrap_err();
        assert!(err.to_string().contains("`reference[1]`"), "{err}");
        let err = mmrv(&[0.5], &[0.1]).unwrap_err();
        assert_eq!(
            err,
            StatsError::TooFewValues {
                argument: "estimate",
                actual: 1,
                minimum: 2
            }
        );
        let err = mae_pp(&[0.5, 0.1], &[0.1]).unwrap_err();
        assert!(matches!(
            err,
            StatsError::LengthMismatch {
                argument: "reference",
                ..
            }
        ));
    }
}
