//! Pearson, Spearman, Kendall tau-b (with p-values), MMRV and MAE against scipy and a port of
//! SimplerEnv's MMRV.

mod common;

use common::{ErrorTracker, P_VALUE_TOLERANCE, STATISTIC_TOLERANCE, load_cases};
use pelican_stats::{
    Correlation, RankingMetrics, StatsError, kendall_tau_b, mae_pp, mmrv, pearson, ranking_metrics,
    spearman,
};
use serde::Deserialize;

#[derive(Deserialize)]
struct ExpectedCorrelation {
    value: f64,
    p_value: f64,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    x: Vec<f64>,
    y: Vec<f64>,
    pearson: Option<ExpectedCorrelation>,
    spearman: Option<ExpectedCorrelation>,
    kendall: Option<ExpectedCorrelation>,
    rates: bool,
    mmrv: Option<f64>,
    mae_pp: Option<f64>,
}

struct CorrelationTrackers {
    value: ErrorTracker,
    p_value: ErrorTracker,
}

impl CorrelationTrackers {
    fn new(value: &'static str, p_value: &'static str) -> Self {
        Self {
            value: ErrorTracker::new(value, STATISTIC_TOLERANCE),
            p_value: ErrorTracker::new(p_value, P_VALUE_TOLERANCE),
        }
    }

    fn check(
        &mut self,
        case: &str,
        actual: Option<Correlation>,
        expected: &Option<ExpectedCorrelation>,
    ) {
        match (actual, expected) {
            (Some(a), Some(e)) => {
                self.value.check(case, a.value, e.value);
                self.p_value.check(case, a.p_value, e.p_value);
                assert!(
                    (0.0..=1.0).contains(&a.p_value),
                    "{case}: p = {}",
                    a.p_value
                );
            }
            (None, None) => {
                self.value.check_option(case, None, None);
                self.p_value.check_option(case, None, None);
            }
            (a, e) => panic!("{case}: got {a:?}, expected defined = {}", e.is_some()),
        }
    }

    fn report(&self) {
        self.value.report();
        self.p_value.report();
    }
}

#[test]
fn correlations_match_scipy() {
    let cases: Vec<Case> = load_cases("ranking.json");
    let mut pearson_tr = CorrelationTrackers::new("pearson r", "pearson p");
    let mut spearman_tr = CorrelationTrackers::new("spearman rho", "spearman p");
    let mut kendall_tr = CorrelationTrackers::new("kendall tau-b", "kendall p");
    for case in &cases {
        pearson_tr.check(
            &case.name,
            pearson(&case.x, &case.y).unwrap(),
            &case.pearson,
        );
        spearman_tr.check(
            &case.name,
            spearman(&case.x, &case.y).unwrap(),
            &case.spearman,
        );
        kendall_tr.check(
            &case.name,
            kendall_tau_b(&case.x, &case.y).unwrap(),
            &case.kendall,
        );
    }
    println!("ranking fixture cases: {}", cases.len());
    pearson_tr.report();
    spearman_tr.report();
    kendall_tr.report();
}

#[test]
fn mmrv_and_mae_match_the_reference_port() {
    let cases: Vec<Case> = load_cases("ranking.json");
    let mut mmrv_tr = ErrorTracker::new("mmrv", STATISTIC_TOLERANCE);
    let mut mae_tr = ErrorTracker::new("mae_pp", STATISTIC_TOLERANCE);
    for case in cases.iter().filter(|c| c.rates) {
        let (Some(expected_mmrv), Some(expected_mae)) = (case.mmrv, case.mae_pp) else {
            panic!("{}: rate case without mmrv/mae", case.name);
        };
        mmrv_tr.check(&case.name, mmrv(&case.x, &case.y).unwrap(), expected_mmrv);
        mae_tr.check(&case.name, mae_pp(&case.x, &case.y).unwrap(), expected_mae);
        let separately = RankingMetrics {
            pearson: pearson(&case.x, &case.y).unwrap(),
            spearman: spearman(&case.x, &case.y).unwrap(),
            kendall: kendall_tau_b(&case.x, &case.y).unwrap(),
            mmrv: mmrv(&case.x, &case.y).unwrap(),
            mae_pp: mae_pp(&case.x, &case.y).unwrap(),
        };
        assert_eq!(
            ranking_metrics(&case.x, &case.y).unwrap(),
            separately,
            "{}",
            case.name
        );
    }
    mmrv_tr.report();
    mae_tr.report();
}

#[test]
fn non_rate_inputs_are_rejected_by_rate_metrics_only() {
    let cases: Vec<Case> = load_cases("ranking.json");
    let case = cases.iter().find(|c| !c.rates).expect("a non-rate case");
    assert!(pearson(&case.x, &case.y).unwrap().is_some());
    assert!(matches!(
        mmrv(&case.x, &case.y),
        Err(StatsError::OutOfRange {
            argument: "estimate",
            ..
        })
    ));
    assert!(matches!(
        ranking_metrics(&case.x, &case.y),
        Err(StatsError::OutOfRange { .. })
    ));
}
