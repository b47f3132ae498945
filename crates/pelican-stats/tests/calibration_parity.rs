//! Accuracy, balanced accuracy, F1, AUROC, ECE and best threshold against scikit-learn (and
//! the documented ECE binning written in numpy).

mod common;

use common::{ErrorTracker, STATISTIC_TOLERANCE, load_cases};
use pelican_stats::calibration;
use serde::Deserialize;

#[derive(Deserialize)]
struct Case {
    name: String,
    labels: Vec<bool>,
    scores: Vec<f64>,
    threshold: f64,
    accuracy: f64,
    /// Always defined: with one class, the recall of that class (scikit-learn).
    balanced_accuracy: f64,
    f1: Option<f64>,
    auroc: Option<f64>,
    ece: f64,
    best_threshold: Option<f64>,
}

#[test]
fn calibration_matches_scikit_learn() {
    let cases: Vec<Case> = load_cases("calibration.json");
    let mut accuracy = ErrorTracker::new("accuracy", STATISTIC_TOLERANCE);
    let mut balanced = ErrorTracker::new("balanced accuracy", STATISTIC_TOLERANCE);
    let mut f1 = ErrorTracker::new("f1", STATISTIC_TOLERANCE);
    let mut auroc = ErrorTracker::new("auroc", STATISTIC_TOLERANCE);
    let mut ece = ErrorTracker::new("ece", STATISTIC_TOLERANCE);
    let mut best = ErrorTracker::new("best threshold", 0.0);
    for case in &cases {
        let report = calibration(&case.labels, &case.scores, case.threshold).unwrap();
        accuracy.check(&case.name, report.accuracy, case.accuracy);
        balanced.check(&case.name, report.balanced_accuracy, case.balanced_accuracy);
        f1.check_option(&case.name, report.f1, case.f1);
        auroc.check_option(&case.name, report.auroc, case.auroc);
        ece.check(&case.name, report.ece, case.ece);
        best.check_option(&case.name, report.best_threshold, case.best_threshold);
    }
    let one_class: Vec<&Case> = cases
        .iter()
        .filter(|c| c.labels.iter().all(|&l| l == c.labels[0]))
        .collect();
    assert!(
        one_class.len() >= 4,
        "the fixture holds one-class cases (scikit-learn's one-class balanced accuracy)"
    );
    assert!(
        one_class
            .iter()
            .any(|c| c.balanced_accuracy > 0.0 && c.balanced_accuracy < 1.0),
        "a one-class case with mixed predictions, where the recall is strictly between 0 and 1"
    );
    println!("calibration fixture cases: {}", cases.len());
    for tracker in [&accuracy, &balanced, &f1, &auroc, &ece, &best] {
        tracker.report();
    }
}
