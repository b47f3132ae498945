//! Selection metrics against an independent numpy computation over the same trials.

mod common;

use common::{ErrorTracker, STATISTIC_TOLERANCE, load_cases};
use pelican_stats::{SelectionTrial, selection_metrics};
use serde::Deserialize;

#[derive(Deserialize)]
struct Trial {
    candidate_success: Vec<bool>,
    chosen: usize,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    trials: Vec<Trial>,
    success_rate: f64,
    single_sample_success: f64,
    gain_over_single: f64,
    any_success: f64,
    oracle_gap: f64,
    selection_recall: Option<f64>,
}

#[test]
fn selection_metrics_match_numpy() {
    let cases: Vec<Case> = load_cases("selection.json");
    let mut tracker = ErrorTracker::new("selection metrics", STATISTIC_TOLERANCE);
    for case in &cases {
        let trials: Vec<SelectionTrial> = case
            .trials
            .iter()
            .map(|t| SelectionTrial {
                candidate_success: t.candidate_success.clone(),
                chosen: t.chosen,
            })
            .collect();
        let m = selection_metrics(&trials).unwrap();
        assert_eq!(m.trials, case.trials.len());
        tracker.check(&case.name, m.success_rate, case.success_rate);
        tracker.check(
            &case.name,
            m.single_sample_success,
            case.single_sample_success,
        );
        tracker.check(&case.name, m.gain_over_single, case.gain_over_single);
        tracker.check(&case.name, m.any_success, case.any_success);
        tracker.check(&case.name, m.oracle_gap, case.oracle_gap);
        tracker.check_option(&case.name, m.selection_recall, case.selection_recall);
    }
    println!("selection fixture cases: {}", cases.len());
    tracker.report();
}
