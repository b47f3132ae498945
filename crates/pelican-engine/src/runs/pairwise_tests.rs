//! The pairwise (Bradley-Terry) ranking of a finished run on hand-checkable data
//! (docs/ARCHITECTURE.md, "Reward, GRPO and Bradley-Terry").

use std::path::Path;

use pelican_stats::{Outcome, PairwiseModel, fit_pairwise, judgements_from_scores};

use crate::run_store::{RunState, StoredResult};
use crate::runs::pairwise::{PairwiseOutcome, PairwiseStats};
use crate::runs::report::{PAIRWISE_SECTION, run_report};
use crate::runs::summary::{RunStatistics, RunSummary, Tally};
use crate::suite::ValidSuite;

const NAMES: [&str; 3] = ["A", "B", "C"];

/// q per condition (rows: A, B, C). With the default margin 0.05:
/// - A vs B: A wins c0, c1, c2, c5; B wins c4; c3 ties (0.62 vs 0.60);
/// - A vs C: A wins c0..c4; C wins c5;
/// - B vs C: B wins c0..c4; C wins c5.
///
/// A: 9 wins, 2 losses; B: 6 wins, 5 losses; C: 2 wins, 10 losses: A > B > C. Everyone loses
/// at least once and A and B beat each other, so the Davidson estimate exists.
const CLEAR: [[f64; 6]; 3] = [
    [0.9, 0.9, 0.9, 0.62, 0.4, 0.5],
    [0.5, 0.5, 0.5, 0.60, 0.7, 0.2],
    [0.1, 0.1, 0.1, 0.20, 0.1, 0.6],
];

/// A beats B and C by more than the margin everywhere: A never loses.
const DEGENERATE: [[f64; 6]; 3] = [
    [0.9, 0.9, 0.9, 0.9, 0.9, 0.9],
    [0.5, 0.3, 0.5, 0.3, 0.5, 0.3],
    [0.3, 0.5, 0.3, 0.5, 0.3, 0.5],
];

fn make_suite(extra: &str, references: bool) -> ValidSuite {
    let mut text = format!(
        "name = \"bt\"\nrobot = \"franka_panda\"\nconditions = 6\ntau_succ = 0.5\n{extra}\n"
    );
    for (name, reference) in NAMES.iter().zip([0.9, 0.6, 0.3]) {
        text.push_str(&format!(
            "[[policies]]\nname = \"{name}\"\nepisodes = \"data/{name}\"\n"
        ));
        if references {
            text.push_str(&format!("reference_success_rate = {reference}\n"));
        }
    }
    ValidSuite::parse(&text, Path::new(".")).unwrap()
}

fn results(q: &[[f64; 6]; 3]) -> Vec<StoredResult> {
    let mut out = Vec::new();
    for (p, row) in q.iter().enumerate() {
        for (c, &q) in row.iter().enumerate() {
            out.push(StoredResult {
                policy: NAMES[p].to_string(),
                condition: c as u64,
                task: "pick".into(),
                seed: c as i64,
                q,
                p: q,
                a: 1.0,
                u: q,
                success: q >= 0.5,
                reference_success: q >= 0.5,
                lambda: 0.5,
                tau_succ: 0.5,
                elapsed_ms: 1.0,
            });
        }
    }
    out
}

fn statistics(suite: &ValidSuite, q: &[[f64; 6]; 3]) -> RunStatistics {
    Tally::of(suite, &results(q)).unwrap().statistics().unwrap()
}

fn matrix(q: &[[f64; 6]; 3]) -> Vec<Vec<f64>> {
    q.iter().map(|r| r.to_vec()).collect()
}

#[test]
fn a_finished_run_ranks_by_bradley_terry_beside_the_success_rates() {
    let suite = make_suite("", true);
    let stats = statistics(&suite, &CLEAR);
    let pw: &PairwiseStats = stats.pairwise.as_ref().expect("a finished run is ranked");
    assert_eq!(pw.tie_margin, pelican_stats::DEFAULT_TIE_MARGIN);
    assert_eq!((pw.judgements, pw.decisive, pw.ties), (18, 17, 1));
    let PairwiseOutcome::Ranked(r) = &pw.outcome else {
        panic!("not ranked: {:?}", pw.outcome);
    };
    assert_eq!(r.model, PairwiseModel::Davidson);
    let order: Vec<&str> = r.policies.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(order, ["A", "B", "C"]);
    assert_eq!(
        r.policies.iter().map(|p| p.rank).collect::<Vec<_>>(),
        [1, 2, 3]
    );

    // The same judgements fitted directly.
    let judgements = judgements_from_scores(&matrix(&CLEAR), 0.05).unwrap();
    assert_eq!(
        judgements
            .iter()
            .filter(|j| j.outcome == Outcome::Tie)
            .count(),
        1
    );
    let direct = fit_pairwise(3, &judgements).unwrap();
    let ranking = direct.ranking(stats.confidence).unwrap();
    for (ours, theirs) in r.policies.iter().zip(&ranking) {
        assert_eq!(ours.name, NAMES[theirs.item]);
        assert_eq!(ours.log_strength, direct.log_strengths[theirs.item]);
        assert_eq!(ours.standard_error, direct.standard_errors[theirs.item]);
        assert_eq!(ours.interval, theirs.interval);
        assert_eq!(
            (ours.best_rank, ours.worst_rank),
            (theirs.best_rank, theirs.worst_rank)
        );
        assert!(ours.interval.lower < ours.log_strength && ours.log_strength < ours.interval.upper);
    }
    assert_eq!(r.tie_parameter, direct.tie_parameter());
    let sum: f64 = r.policies.iter().map(|p| p.log_strength).sum();
    assert!(sum.abs() < 1e-9, "{sum}");

    // Estimated rates: A 5/6 (q >= 0.5 except c4), B 5/6 (except c5), C 1/6. Kendall tau-b of
    // (A > B > C) against (A = B > C): 2 concordant, 0 discordant, one pair tied in the rates
    // only: 2 / sqrt(3 * 2).
    let rates: Vec<f64> = stats
        .policies
        .iter()
        .map(|p| p.estimated_success_rate.unwrap())
        .collect();
    assert_eq!(rates, [5.0 / 6.0, 5.0 / 6.0, 1.0 / 6.0]);
    let tau = r.kendall_estimated.unwrap().value;
    assert!((tau - 2.0 / 6.0_f64.sqrt()).abs() < 1e-12, "{tau}");
    // The suite's references 0.9 > 0.6 > 0.3 agree with the BT order exactly.
    assert!((r.kendall_reference.unwrap().value - 1.0).abs() < 1e-12);
}

#[test]
fn the_tie_margin_comes_from_the_suite_and_is_checked() {
    // With margin 0.01, c3 (0.62 vs 0.60) is a win for A: no ties, plain Bradley-Terry.
    let suite = make_suite("[pairwise]\ntie_margin = 0.01\n", true);
    assert_eq!(suite.tie_margin(), 0.01);
    let pw = statistics(&suite, &CLEAR).pairwise.unwrap();
    assert_eq!((pw.tie_margin, pw.ties), (0.01, 0));
    let PairwiseOutcome::Ranked(r) = &pw.outcome else {
        panic!("not ranked: {:?}", pw.outcome);
    };
    assert_eq!(r.model, PairwiseModel::BradleyTerry);
    assert_eq!(r.tie_parameter, None);

    let parse = |extra: &str| {
        let text = format!(
            "name = \"bt\"\nrobot = \"franka_panda\"\nconditions = 6\n{extra}\n\
             [[policies]]\nname = \"A\"\nepisodes = \"data/A\"\n"
        );
        ValidSuite::parse(&text, Path::new("."))
            .map(|_| ())
            .unwrap_err()
            .to_string()
    };
    for bad in ["-0.1", "1.5", "nan"] {
        let err = parse(&format!("[pairwise]\ntie_margin = {bad}"));
        assert!(err.contains("pairwise.tie_margin"), "{err}");
    }
    let err = parse("[pairwise]\nmargin = 0.1");
    assert!(err.contains("margin"), "{err}");
    // No `[pairwise]`: the default, and the suite's identity is unchanged by the new key.
    let plain = make_suite("", false);
    assert_eq!(plain.tie_margin(), pelican_stats::DEFAULT_TIE_MARGIN);
    assert!(!plain.canonical_text().contains("pairwise"));
}

#[test]
fn a_policy_that_never_loses_is_not_rankable_and_the_run_still_has_its_numbers() {
    let suite = make_suite("", false);
    let stats = statistics(&suite, &DEGENERATE);
    assert!(stats.complete);
    assert!(stats.ranking.is_some());
    let pw = stats.pairwise.as_ref().unwrap();
    let reason = pw.not_rankable().expect("A never loses");
    assert!(
        reason.starts_with("A never loses to B, C at tie margin 0.05"),
        "{reason}"
    );
    // The engine's error says the same about item 0.
    let judgements = judgements_from_scores(&matrix(&DEGENERATE), 0.05).unwrap();
    assert!(matches!(
        fit_pairwise(3, &judgements),
        Err(pelican_stats::StatsError::NoMaximumLikelihood { .. })
    ));
    // The JSON report says so in words, with no numbers that could be infinite.
    let json = serde_json::to_value(pw).unwrap();
    assert_eq!(json["outcome"]["status"], "not_rankable");
    assert_eq!(json["outcome"]["reason"], reason);

    let (report, _) = run_report(&summary(stats.clone()), Some(&suite));
    let markdown = pelican_report::markdown::render(&report, &[]);
    assert!(markdown.contains(PAIRWISE_SECTION), "{markdown}");
    assert!(
        markdown.contains(&format!("Not rankable: {reason}")),
        "{markdown}"
    );
}

#[test]
fn an_unfinished_run_has_no_pairwise_ranking() {
    let suite = make_suite("", false);
    let mut rows = results(&CLEAR);
    rows.pop();
    let stats = Tally::of(&suite, &rows).unwrap().statistics().unwrap();
    assert!(!stats.complete);
    assert!(stats.pairwise.is_none());
}

fn summary(statistics: RunStatistics) -> RunSummary {
    RunSummary {
        run_id: "r1".into(),
        suite_name: "bt".into(),
        suite_sha256: "0".repeat(64),
        inputs_sha256: String::new(),
        state: RunState::Succeeded,
        error: None,
        interrupted: false,
        models: Vec::new(),
        created: 0,
        finished: Some(1),
        statistics,
    }
}

#[test]
fn the_reports_carry_the_pairwise_table() {
    let suite = make_suite("", true);
    let stats = statistics(&suite, &CLEAR);
    let (report, _) = run_report(&summary(stats), Some(&suite));
    let json = &report.data["statistics"]["pairwise"];
    assert_eq!(json["outcome"]["status"], "ranked");
    assert_eq!(json["outcome"]["policies"][0]["name"], "A");
    assert_eq!(json["outcome"]["model"], "davidson");

    let markdown = pelican_report::markdown::render(&report, &[]);
    let html = pelican_report::html::render(&report, &|_| None);
    for page in [&markdown, &html] {
        assert!(page.contains(PAIRWISE_SECTION), "{page}");
        assert!(page.contains("log-strength"), "{page}");
        assert!(page.contains("Kendall tau-b between the"), "{page}");
    }
    // The table's rows in BT order, in Markdown.
    let rows: Vec<&str> = markdown
        .lines()
        .filter(|l| {
            l.starts_with("| 1 | A |") || l.starts_with("| 2 | B |") || l.starts_with("| 3 | C |")
        })
        .collect();
    assert_eq!(rows.len(), 3, "{markdown}");
    assert!(markdown.contains("0.8165"), "{markdown}");
}
