//! Bradley-Terry against choix (`ilsr_pairwise`, alpha = 0) and Davidson's tie model against
//! a scipy maximum-likelihood fit, both written by `tools/fixtures/stats/gen_bt_fixtures.py`;
//! the degenerate cases (no MLE) and the score-to-judgement helper.

mod common;

use common::{ErrorTracker, load_cases};
use pelican_stats::{
    Judgement, Outcome, PairwiseDegeneracy, PairwiseFit, PairwiseModel, StatsError, bradley_terry,
    davidson, fit_pairwise, judge, judge_policies, judgements_from_scores, kendall_tau_b,
};
use serde::Deserialize;

/// Tolerance on log-strengths, the tie parameter and their standard errors.
const STRENGTH_TOLERANCE: f64 = 1e-6;
/// Tolerance on the log-likelihood.
const LOG_LIKELIHOOD_TOLERANCE: f64 = 1e-8;
/// Tolerance on Kendall's tau.
const TAU_TOLERANCE: f64 = 1e-12;

#[derive(Deserialize)]
struct Expected {
    log_strengths: Vec<f64>,
    standard_errors: Vec<f64>,
    log_likelihood: f64,
    log_tie_parameter: Option<f64>,
    log_tie_parameter_standard_error: Option<f64>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    n_items: usize,
    wins: Vec<[usize; 2]>,
    ties: Vec<[usize; 2]>,
    bradley_terry: Option<Expected>,
    davidson: Option<Expected>,
    success_rates: Option<Vec<f64>>,
    kendall_tau: Option<f64>,
    q: Option<Vec<Vec<f64>>>,
    margin: Option<f64>,
}

fn wins(case: &Case) -> Vec<Judgement> {
    case.wins
        .iter()
        .map(|&[w, l]| Judgement::win(w, l))
        .collect()
}

fn all_judgements(case: &Case) -> Vec<Judgement> {
    let mut out = wins(case);
    out.extend(case.ties.iter().map(|&[a, b]| Judgement::tie(a, b)));
    out
}

struct Trackers {
    theta: ErrorTracker,
    se: ErrorTracker,
    lambda: ErrorTracker,
    ll: ErrorTracker,
}

fn compare(t: &mut Trackers, name: &str, fit: &PairwiseFit, expected: &Expected) {
    assert_eq!(
        fit.log_strengths.len(),
        expected.log_strengths.len(),
        "{name}"
    );
    let sum: f64 = fit.log_strengths.iter().sum();
    assert!(sum.abs() < 1e-10, "{name}: log-strengths sum to {sum}");
    for (i, (&a, &e)) in fit
        .log_strengths
        .iter()
        .zip(&expected.log_strengths)
        .enumerate()
    {
        t.theta.check(&format!("{name} theta[{i}]"), a, e);
    }
    for (i, (&a, &e)) in fit
        .standard_errors
        .iter()
        .zip(&expected.standard_errors)
        .enumerate()
    {
        t.se.check(&format!("{name} se[{i}]"), a, e);
    }
    t.lambda.check_option(
        &format!("{name} lambda"),
        fit.log_tie_parameter,
        expected.log_tie_parameter,
    );
    t.lambda.check_option(
        &format!("{name} se(lambda)"),
        fit.log_tie_parameter_standard_error,
        expected.log_tie_parameter_standard_error,
    );
    t.ll.check(name, fit.log_likelihood, expected.log_likelihood);
}

#[test]
fn strengths_match_choix_and_the_scipy_davidson_mle() {
    let cases: Vec<Case> = load_cases("bradley_terry.json");
    let mut t = Trackers {
        theta: ErrorTracker::new("log-strength", STRENGTH_TOLERANCE),
        se: ErrorTracker::new("standard error", STRENGTH_TOLERANCE),
        lambda: ErrorTracker::new("log nu and its SE", STRENGTH_TOLERANCE),
        ll: ErrorTracker::new("log-likelihood", LOG_LIKELIHOOD_TOLERANCE),
    };
    let mut tau = ErrorTracker::new("kendall tau", TAU_TOLERANCE);
    let (mut plain, mut ties) = (0, 0);
    for case in &cases {
        if let Some(expected) = &case.bradley_terry {
            let fit = bradley_terry(case.n_items, &wins(case)).unwrap();
            assert_eq!(fit.model, PairwiseModel::BradleyTerry);
            compare(&mut t, &format!("{} (BT)", case.name), &fit, expected);
            plain += 1;
        }
        if let Some(expected) = &case.davidson {
            let fit = davidson(case.n_items, &all_judgements(case)).unwrap();
            assert_eq!(fit.model, PairwiseModel::Davidson);
            compare(&mut t, &format!("{} (Davidson)", case.name), &fit, expected);
            ties += 1;
        }
        if let (Some(rates), Some(expected)) = (&case.success_rates, case.kendall_tau) {
            // The BT ranking (Davidson when there are ties) against a success-rate ranking.
            let fit = fit_pairwise(case.n_items, &all_judgements(case)).unwrap();
            let value = kendall_tau_b(&fit.log_strengths, rates)
                .unwrap()
                .expect("defined")
                .value;
            tau.check(&case.name, value, expected);
        }
    }
    assert!(plain >= 8 && ties >= 6, "plain {plain}, Davidson {ties}");
    t.theta.report();
    t.se.report();
    t.lambda.report();
    t.ll.report();
    tau.report();
}

#[test]
fn judgements_from_q_match_the_fixture_rule() {
    let cases: Vec<Case> = load_cases("bradley_terry.json");
    let mut seen = 0;
    for case in cases.iter().filter(|c| c.q.is_some()) {
        let q = case.q.as_ref().unwrap();
        let judgements = judgements_from_scores(q, case.margin.unwrap()).unwrap();
        let mut w = Vec::new();
        let mut t = Vec::new();
        for j in &judgements {
            match j.outcome {
                Outcome::FirstWins => w.push([j.first, j.second]),
                Outcome::SecondWins => w.push([j.second, j.first]),
                Outcome::Tie => t.push([j.first, j.second]),
            }
        }
        assert_eq!(w, case.wins, "{}", case.name);
        assert_eq!(t, case.ties, "{}", case.name);
        // And the pairwise helper gives the same judgements for one pair of policies.
        let pair = judge_policies(0, &q[0], 1, &q[1], case.margin.unwrap()).unwrap();
        let from_all: Vec<Judgement> = judgements
            .iter()
            .filter(|j| j.first == 0 && j.second == 1)
            .copied()
            .collect();
        assert_eq!(pair, from_all, "{}", case.name);
        seen += 1;
    }
    assert_eq!(seen, 2);
}

#[test]
fn ranking_orders_by_strength_with_interval_rank_ranges() {
    let cases: Vec<Case> = load_cases("bradley_terry.json");
    let case = cases.iter().find(|c| c.name == "scores_p6_c40").unwrap();
    let fit = davidson(case.n_items, &all_judgements(case)).unwrap();
    let ranking = fit.ranking(0.95).unwrap();
    assert_eq!(ranking.len(), 6);
    for (position, item) in ranking.iter().enumerate() {
        assert_eq!(item.rank, position + 1);
        assert!(item.best_rank <= item.rank && item.rank <= item.worst_rank);
        let half = 1.959963984540054 * item.standard_error;
        assert!((item.interval.upper - item.log_strength - half).abs() < 1e-12);
        if position > 0 {
            assert!(ranking[position - 1].log_strength >= item.log_strength);
        }
    }
    // The fixture's policies have skills rising with their index.
    assert_eq!(ranking[0].item, 5);
    assert_eq!(ranking[5].item, 0);
    assert!(fit.ranking(1.0).is_err());
}

fn degeneracy(result: Result<PairwiseFit, StatsError>) -> PairwiseDegeneracy {
    match result {
        Err(StatsError::NoMaximumLikelihood { argument, reason }) => {
            assert_eq!(argument, "judgements");
            reason
        }
        other => panic!("expected NoMaximumLikelihood, got {other:?}"),
    }
}

#[test]
fn an_unbeaten_item_has_no_mle() {
    // Item 2 beats 0 and 1 and never loses: its strength would be infinite.
    let j = [
        Judgement::win(0, 1),
        Judgement::win(1, 0),
        Judgement::win(2, 0),
        Judgement::win(2, 1),
    ];
    assert_eq!(
        degeneracy(bradley_terry(3, &j)),
        PairwiseDegeneracy::Unbeaten { items: vec![2] }
    );
    // An item that never wins: the set of the others never loses to it.
    let j = [
        Judgement::win(0, 1),
        Judgement::win(1, 0),
        Judgement::win(0, 2),
        Judgement::win(1, 2),
    ];
    assert_eq!(
        degeneracy(bradley_terry(3, &j)),
        PairwiseDegeneracy::Unbeaten { items: vec![0, 1] }
    );
    // Davidson: ties with the rest do not rescue an item that never loses to it (its ties are
    // absorbed by a growing tie parameter while it pulls away).
    let j = [
        Judgement::win(0, 1),
        Judgement::tie(0, 1),
        Judgement::win(0, 1),
    ];
    assert_eq!(
        degeneracy(davidson(2, &j)),
        PairwiseDegeneracy::Unbeaten { items: vec![0] }
    );
    let err = davidson(2, &j).unwrap_err().to_string();
    assert!(err.contains("judgements") && err.contains("[0]"), "{err}");
}

#[test]
fn disconnected_and_tie_degenerate_cases_are_named() {
    // {0, 1} and {2, 3} are never compared with each other.
    let j = [
        Judgement::win(0, 1),
        Judgement::win(1, 0),
        Judgement::win(2, 3),
        Judgement::win(3, 2),
    ];
    assert_eq!(
        degeneracy(bradley_terry(4, &j)),
        PairwiseDegeneracy::Disconnected { items: vec![2, 3] }
    );
    // An item never compared at all.
    let j = [Judgement::win(0, 1), Judgement::win(1, 0)];
    assert_eq!(
        degeneracy(bradley_terry(3, &j)),
        PairwiseDegeneracy::Disconnected { items: vec![2] }
    );
    assert_eq!(degeneracy(davidson(2, &j)), PairwiseDegeneracy::NoTies);
    let j = [Judgement::tie(0, 1), Judgement::tie(1, 0)];
    assert_eq!(
        degeneracy(davidson(2, &j)),
        PairwiseDegeneracy::NoDecisiveOutcome
    );
}

#[test]
fn malformed_judgements_are_typed_errors() {
    assert_eq!(
        bradley_terry(1, &[]),
        Err(StatsError::CountBelowMinimum {
            argument: "n_items",
            value: 1,
            minimum: 2
        })
    );
    assert_eq!(
        bradley_terry(2, &[]),
        Err(StatsError::TooFewValues {
            argument: "judgements",
            actual: 0,
            minimum: 1
        })
    );
    assert_eq!(
        davidson(2, &[Judgement::win(0, 1), Judgement::win(1, 2)]),
        Err(StatsError::IndexOutOfRange {
            argument: "judgements",
            index: 1,
            field: "second",
            value: 2,
            limit: 2
        })
    );
    assert_eq!(
        bradley_terry(2, &[Judgement::win(1, 1)]),
        Err(StatsError::SelfComparison {
            argument: "judgements",
            index: 0,
            item: 1
        })
    );
    assert_eq!(
        bradley_terry(
            2,
            &[
                Judgement::win(0, 1),
                Judgement::tie(0, 1),
                Judgement::win(1, 0)
            ]
        ),
        Err(StatsError::UnexpectedTie {
            argument: "judgements",
            index: 1
        })
    );
}

#[test]
fn judging_by_margin() {
    assert_eq!(judge(0.9, 0.5, 0.05), Ok(Outcome::FirstWins));
    assert_eq!(judge(0.5, 0.9, 0.05), Ok(Outcome::SecondWins));
    assert_eq!(judge(0.5, 0.53, 0.05), Ok(Outcome::Tie));
    // Exactly the margin apart is a tie (0.75 - 0.5 = 0.25 exactly in binary).
    assert_eq!(judge(0.75, 0.5, 0.25), Ok(Outcome::Tie));
    assert!(matches!(
        judge(f64::NAN, 0.5, 0.05),
        Err(StatsError::NonFinite {
            argument: "first_q",
            ..
        })
    ));
    assert!(matches!(
        judge(0.5, 0.5, -0.1),
        Err(StatsError::OutOfRange {
            argument: "margin",
            ..
        })
    ));
    assert!(matches!(
        judge_policies(0, &[0.1, 0.2], 1, &[0.3], 0.05),
        Err(StatsError::LengthMismatch {
            argument: "second_q",
            ..
        })
    ));
    assert!(matches!(
        judge_policies(0, &[0.1, f64::INFINITY], 1, &[0.3, 0.4], 0.05),
        Err(StatsError::NonFinite {
            argument: "first_q",
            position: pelican_stats::Position::Element(1),
            ..
        })
    ));
    assert!(matches!(
        judge_policies(2, &[0.1], 2, &[0.3], 0.05),
        Err(StatsError::SelfComparison { .. })
    ));
    assert!(matches!(
        judgements_from_scores(&[vec![0.1, 0.2], vec![0.3]], 0.05),
        Err(StatsError::RaggedRow {
            argument: "scores",
            row: 1,
            ..
        })
    ));
    assert!(matches!(
        judgements_from_scores(&[vec![0.1]], 0.05),
        Err(StatsError::TooFewValues {
            argument: "scores",
            ..
        })
    ));
    assert!(matches!(
        judgements_from_scores(&[vec![0.1], vec![f64::NAN]], 0.05),
        Err(StatsError::NonFinite {
            argument: "scores",
            position: pelican_stats::Position::Cell { row: 1, column: 0 },
            ..
        })
    ));
}
