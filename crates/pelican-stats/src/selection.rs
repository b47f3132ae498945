//! Best-of-N selection metrics over trials (report Sec. 4.7): how often the candidate the
//! evaluator picked actually succeeds, compared with picking one candidate at random and with
//! an oracle that always picks a successful candidate when the pool has one.

use serde::{Deserialize, Serialize};

use crate::error::StatsError;
use crate::validation::at_least;

/// One Best-of-N trial: the ground-truth outcome of each candidate and the chosen index.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SelectionTrial {
    /// Ground-truth success of every candidate in the pool (at least one candidate).
    pub candidate_success: Vec<bool>,
    /// Index into `candidate_success` of the candidate that was selected.
    pub chosen: usize,
}

/// Selection quality aggregated over trials. Rates are fractions in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SelectionMetrics {
    /// Fraction of trials whose chosen candidate succeeded.
    pub success_rate: f64,
    /// Mean over trials of the pool's success fraction: the expected success of executing
    /// one uniformly random candidate.
    pub single_sample_success: f64,
    /// `success_rate - single_sample_success`.
    pub gain_over_single: f64,
    /// Fraction of trials whose pool holds at least one success (oracle success, any@M).
    pub any_success: f64,
    /// `any_success - success_rate`: what a perfect selector would still add.
    pub oracle_gap: f64,
    /// Success rate of the chosen candidate among trials whose pool holds a success;
    /// `None` when no pool holds one.
    pub selection_recall: Option<f64>,
    /// Number of trials.
    pub trials: usize,
}

/// Aggregates selection metrics over `trials`.
///
/// Errors: no trials, a trial without candidates, or a chosen index outside its pool.
pub fn selection_metrics(trials: &[SelectionTrial]) -> Result<SelectionMetrics, StatsError> {
    at_least("trials", trials.len(), 1)?;
    for (index, trial) in trials.iter().enumerate() {
        let pool = trial.candidate_success.len();
        if pool == 0 {
            return Err(StatsError::EmptyEntry {
                argument: "trials",
                index,
                field: ".candidate_success",
            });
        }
        if trial.chosen >= pool {
            return Err(StatsError::IndexOutOfRange {
                argument: "trials",
                index,
                field: "chosen",
                value: trial.chosen,
                limit: pool,
            });
        }
    }
    let n = trials.len() as f64;
    let mut chosen_successes = 0_usize;
    let mut pool_fraction_sum = 0.0;
    let mut solvable = 0_usize;
    let mut solved_when_solvable = 0_usize;
    for trial in trials {
        let chosen_succeeded = trial.candidate_success[trial.chosen];
        let successes = trial.candidate_success.iter().filter(|&&s| s).count();
        chosen_successes += usize::from(chosen_succeeded);
        pool_fraction_sum += successes as f64 / trial.candidate_success.len() as f64;
        if successes > 0 {
            solvable += 1;
            solved_when_solvable += usize::from(chosen_succeeded);
        }
    }
    let success_rate = chosen_successes as f64 / n;
    let single_sample_success = pool_fraction_sum / n;
    let any_success = solvable as f64 / n;
    Ok(SelectionMetrics {
        success_rate,
        single_sample_success,
        gain_over_single: success_rate - single_sample_success,
        any_success,
        oracle_gap: any_success - success_rate,
        selection_recall: (solvable > 0).then(|| solved_when_solvable as f64 / solvable as f64),
        trials: trials.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(candidates: &[bool], chosen: usize) -> SelectionTrial {
        SelectionTrial {
            candidate_success: candidates.to_vec(),
            chosen,
        }
    }

    #[test]
    fn metrics_of_a_small_hand_checked_set() {
        let trials = [
            trial(&[false, true, false, false], 1), // picked the only success
            trial(&[true, true, false, false], 2),  // missed
            trial(&[false, false, false, false], 0), // unsolvable
        ];
        let m = selection_metrics(&trials).unwrap();
        assert_eq!(m.trials, 3);
        assert!((m.success_rate - 1.0 / 3.0).abs() < 1e-15);
        assert!((m.single_sample_success - (0.25 + 0.5) / 3.0).abs() < 1e-15);
        assert!((m.gain_over_single - (1.0 / 3.0 - 0.25)).abs() < 1e-15);
        assert!((m.any_success - 2.0 / 3.0).abs() < 1e-15);
        assert!((m.oracle_gap - 1.0 / 3.0).abs() < 1e-15);
        assert_eq!(m.selection_recall, Some(0.5));
    }

    #[test]
    fn recall_is_undefined_without_solvable_pools() {
        let m = selection_metrics(&[trial(&[false, false], 1)]).unwrap();
        assert_eq!(m.selection_recall, None);
        assert_eq!(m.any_success, 0.0);
    }

    #[test]
    fn bad_trials_are_rejected_by_index() {
        assert_eq!(
            selection_metrics(&[]).unwrap_err(),
            StatsError::TooFewValues {
                argument: "trials",
                actual: 0,
                minimum: 1
            }
        );
        let err = selection_metrics(&[trial(&[true], 0), trial(&[], 0)]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "`trials[1].candidate_success` is empty; at least 1 entry is required"
        );
        let err = selection_metrics(&[trial(&[true, false], 2)]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "`trials[0].chosen` = 2 is out of range; it must be below 2"
        );
    }
}
