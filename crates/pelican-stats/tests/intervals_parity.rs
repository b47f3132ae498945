//! Wilson score intervals against statsmodels `proportion_confint(method="wilson")`.

mod common;

use common::{ErrorTracker, STATISTIC_TOLERANCE, load_cases};
use pelican_stats::wilson_interval;
use serde::Deserialize;

#[derive(Deserialize)]
struct Case {
    successes: u64,
    trials: u64,
    confidence: f64,
    lower: f64,
    upper: f64,
}

#[test]
fn wilson_matches_statsmodels() {
    let cases: Vec<Case> = load_cases("wilson.json");
    let mut lower = ErrorTracker::new("wilson lower", STATISTIC_TOLERANCE);
    let mut upper = ErrorTracker::new("wilson upper", STATISTIC_TOLERANCE);
    for case in &cases {
        let name = format!("{}/{} @ {}", case.successes, case.trials, case.confidence);
        let interval = wilson_interval(case.successes, case.trials, case.confidence).unwrap();
        lower.check(&name, interval.lower, case.lower);
        upper.check(&name, interval.upper, case.upper);
        assert!(interval.lower <= interval.upper);
    }
    println!("wilson fixture cases: {}", cases.len());
    lower.report();
    upper.report();
}
