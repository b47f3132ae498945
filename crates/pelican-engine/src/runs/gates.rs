//! CI gates of a suite, evaluated on a finished run.
//!
//! Comparison rule: every gate is inclusive (`min_*` passes at value >= min, `max_*` at
//! value <= max), against the threshold as the suite's TOML wrote it (parsed to the nearest
//! f64). A success rate is computed from its counts by one correctly rounded division
//! `successes / conditions`; rounding to nearest is monotone, so a rate whose exact value
//! equals or exceeds the written threshold (5/10 against 0.5, 3/10 against 0.3) always passes.
//! Rank correlations are computed exactly from integer ranks or pair counts
//! (`pelican_stats`), so a Spearman rho of exactly 1/2 is 0.5 and passes a gate at 0.5.
//! MMRV is compared as computed from the rates (differences of rates carry their rounding).
//!
//! `no_regression` uses a one-sided exact McNemar test (the exact binomial test on discordant
//! pairs), not an unpaired two-proportion test and not a bootstrap, because:
//! - the candidate and the baseline are evaluated on the *same* conditions, so their outcomes
//!   are paired; conditions both solve or both fail say nothing about which is better, and an
//!   unpaired test would throw the pairing away and lose power;
//! - CI suites are small (tens of conditions): the exact test keeps its level at any size,
//!   where normal approximations and percentile bootstraps of a difference of binary means are
//!   anti-conservative, and it needs no resampling seed.
//!
//! With b = conditions only the baseline solved and c = conditions only the candidate solved,
//! under "no difference" each of the n = b + c discordant conditions is equally likely to go
//! either way, so B ~ Binomial(n, 1/2) and p = P(B >= b). The gate fails (a regression) when
//! p < 1 - confidence. With no discordant condition, p = 1.

use serde::{Deserialize, Serialize};
use statrs::function::factorial::ln_binomial;

use crate::suite::{Gate, RankMetric, SuiteGate};

/// One gate's verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateOutcome {
    pub name: String,
    /// `no_regression`, `min_rank_agreement`, `max_mmrv` or `min_success`.
    pub kind: String,
    pub passed: bool,
    /// What was compared, with the numbers.
    pub detail: String,
}

/// What the gates look at, for every policy in suite order.
pub(crate) struct GateInputs<'a> {
    pub names: &'a [String],
    /// Estimated success decisions z per condition (every condition finished).
    pub outcomes: &'a [Vec<bool>],
    pub estimated: &'a [f64],
    pub metrics: Option<&'a pelican_stats::RankingMetrics>,
}

/// One-sided exact McNemar p-value P(B >= b), B ~ Binomial(b + c, 1/2).
pub fn mcnemar_one_sided(b: u64, c: u64) -> f64 {
    let n = b + c;
    if b == 0 {
        return 1.0;
    }
    let ln_half_n = n as f64 * std::f64::consts::LN_2;
    let p: f64 = (b..=n).map(|k| (ln_binomial(n, k) - ln_half_n).exp()).sum();
    p.min(1.0)
}

pub(crate) fn evaluate(gate: &SuiteGate, inputs: &GateInputs<'_>) -> GateOutcome {
    let (passed, detail) = match &gate.gate {
        Gate::NoRegression {
            candidate,
            baseline,
            confidence,
        } => no_regression(inputs, *candidate, *baseline, *confidence),
        Gate::MinRankAgreement { metric, min } => {
            let correlation = inputs.metrics.and_then(|m| match metric {
                RankMetric::Pearson => m.pearson,
                RankMetric::Spearman => m.spearman,
                RankMetric::Kendall => m.kendall,
            });
            match correlation {
                Some(c) => (
                    c.value >= *min,
                    format!(
                        "{} = {:.4} (p = {:.4}) {} the minimum {min}",
                        metric.name(),
                        c.value,
                        c.p_value,
                        if c.value >= *min { ">=" } else { "<" }
                    ),
                ),
                None => (
                    false,
                    format!(
                        "{} is undefined (the estimated or the reference success rates are \
                         all equal), so agreement >= {min} is not shown",
                        metric.name()
                    ),
                ),
            }
        }
        Gate::MaxMmrv { max } => match inputs.metrics {
            Some(m) => (
                m.mmrv <= *max,
                format!(
                    "MMRV = {:.4} {} the maximum {max}",
                    m.mmrv,
                    if m.mmrv <= *max { "<=" } else { ">" }
                ),
            ),
            None => (false, "no ranking metrics were computed".to_string()),
        },
        Gate::MinSuccess { policy, min } => {
            // From the counts, one rounding (see the module docs).
            let successes = inputs.outcomes[*policy].iter().filter(|&&z| z).count();
            let conditions = inputs.outcomes[*policy].len();
            let rate = if conditions == 0 {
                0.0
            } else {
                successes as f64 / conditions as f64
            };
            (
                rate >= *min,
                format!(
                    "`{}` estimated success {rate:.3} ({successes}/{}) {} the minimum {min}",
                    inputs.names[*policy],
                    inputs.outcomes[*policy].len(),
                    if rate >= *min { ">=" } else { "<" }
                ),
            )
        }
    };
    GateOutcome {
        name: gate.name.clone(),
        kind: gate.gate.kind().to_string(),
        passed,
        detail,
    }
}

fn no_regression(
    inputs: &GateInputs<'_>,
    candidate: usize,
    baseline: usize,
    confidence: f64,
) -> (bool, String) {
    let cand = &inputs.outcomes[candidate];
    let base = &inputs.outcomes[baseline];
    let only_baseline = cand.iter().zip(base).filter(|&(&c, &b)| b && !c).count() as u64;
    let only_candidate = cand.iter().zip(base).filter(|&(&c, &b)| c && !b).count() as u64;
    let p = mcnemar_one_sided(only_baseline, only_candidate);
    let alpha = 1.0 - confidence;
    let regression = p < alpha;
    let count = |v: &[bool]| v.iter().filter(|&&z| z).count();
    let detail = format!(
        "candidate `{}` {:.3} ({}/{}) vs baseline `{}` {:.3} ({}/{}): {only_candidate} \
         condition(s) solved only by the candidate, {only_baseline} only by the baseline; \
         one-sided exact McNemar p = {p:.4} {} {alpha:.3}: {}",
        inputs.names[candidate],
        inputs.estimated[candidate],
        count(cand),
        cand.len(),
        inputs.names[baseline],
        inputs.estimated[baseline],
        count(base),
        base.len(),
        if regression { "<" } else { ">=" },
        if regression {
            format!(
                "the candidate is worse at {:.0}% confidence",
                confidence * 100.0
            )
        } else {
            format!(
                "no regression shown at {:.0}% confidence",
                confidence * 100.0
            )
        }
    );
    (!regression, detail)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mcnemar_matches_binomial_tails() {
        // P(B >= 8), B ~ Bin(10, 1/2) = (45 + 10 + 1) / 1024.
        assert!((mcnemar_one_sided(8, 2) - 56.0 / 1024.0).abs() < 1e-12);
        // P(B >= 5), B ~ Bin(5, 1/2) = 1/32.
        assert!((mcnemar_one_sided(5, 0) - 1.0 / 32.0).abs() < 1e-12);
        assert_eq!(mcnemar_one_sided(0, 7), 1.0);
        assert_eq!(mcnemar_one_sided(0, 0), 1.0);
        // P(B >= 1), B ~ Bin(1, 1/2) = 1/2; large n stays a probability.
        assert!((mcnemar_one_sided(1, 0) - 0.5).abs() < 1e-12);
        let p = mcnemar_one_sided(5200, 4800);
        assert!(p > 0.0 && p < 1e-4, "{p}");
    }

    fn inputs<'a>(
        names: &'a [String],
        outcomes: &'a [Vec<bool>],
        estimated: &'a [f64],
    ) -> GateInputs<'a> {
        GateInputs {
            names,
            outcomes,
            estimated,
            metrics: None,
        }
    }

    #[test]
    fn no_regression_fails_only_on_a_significant_drop() {
        let names = vec!["base".to_string(), "cand".to_string()];
        let gate = SuiteGate {
            name: "nr".into(),
            gate: Gate::NoRegression {
                candidate: 1,
                baseline: 0,
                confidence: 0.95,
            },
        };
        // Baseline solves all 10, the candidate 2 of them: 8 discordant pairs for the baseline,
        // p = 1/256 < 0.05: a regression.
        let outcomes = vec![vec![true; 10], (0..10).map(|i| i < 2).collect()];
        let estimated = [1.0, 0.2];
        let verdict = evaluate(&gate, &inputs(&names, &outcomes, &estimated));
        assert!(!verdict.passed, "{}", verdict.detail);
        assert!(verdict.detail.contains("p = 0.0039"), "{}", verdict.detail);
        // One condition of difference is no evidence.
        let outcomes = vec![vec![true; 10], (0..10).map(|i| i < 9).collect()];
        let estimated = [1.0, 0.9];
        let verdict = evaluate(&gate, &inputs(&names, &outcomes, &estimated));
        assert!(verdict.passed, "{}", verdict.detail);
        assert!(verdict.detail.contains("p = 0.5000"), "{}", verdict.detail);
        // A better candidate passes.
        let outcomes = vec![(0..10).map(|i| i < 3).collect(), vec![true; 10]];
        let estimated = [0.3, 1.0];
        assert!(evaluate(&gate, &inputs(&names, &outcomes, &estimated)).passed);
    }

    #[test]
    fn gates_are_inclusive_at_the_exact_boundary() {
        // Success rates k/n against the decimal threshold k/n (the 0.5 case, and
        // thresholds whose f64 lies below or above the decimal: 0.3, 0.7, 0.1, 0.29).
        for (k, n, min) in [
            (5, 10, 0.5),
            (3, 10, 0.3),
            (7, 10, 0.7),
            (1, 10, 0.1),
            (29, 100, 0.29),
        ] {
            let names = vec!["p".to_string()];
            let outcomes = vec![(0..n).map(|i| i < k).collect::<Vec<bool>>()];
            let estimated = [f64::from(k) / f64::from(n)];
            let gate = SuiteGate {
                name: "min".into(),
                gate: Gate::MinSuccess { policy: 0, min },
            };
            let verdict = evaluate(&gate, &inputs(&names, &outcomes, &estimated));
            assert!(verdict.passed, "{k}/{n} vs {min}: {}", verdict.detail);
            let below = vec![(0..n).map(|i| i < k - 1).collect::<Vec<bool>>()];
            assert!(!evaluate(&gate, &inputs(&names, &below, &estimated)).passed);
        }
        // A Spearman rho of exactly 1/2 (average ranks [2, 3.5, 3.5, 1] and [3.5, 3.5, 2, 1];
        // the floating-point Pearson of the ranks was 0.4999999999999999) against a gate at
        // 0.5, and MMRV at its maximum.
        let names = vec!["a".to_string(); 4];
        let outcomes = vec![vec![true]; 4];
        let estimated = [0.0; 4];
        let metrics =
            pelican_stats::ranking_metrics(&[0.25, 0.5, 0.5, 0.0], &[1.0, 1.0, 0.5, 0.25]).unwrap();
        assert_eq!(metrics.spearman.unwrap().value, 0.5);
        let mut with = inputs(&names, &outcomes, &estimated);
        with.metrics = Some(&metrics);
        let rho = SuiteGate {
            name: "rho".into(),
            gate: Gate::MinRankAgreement {
                metric: RankMetric::Spearman,
                min: 0.5,
            },
        };
        let verdict = evaluate(&rho, &with);
        assert!(verdict.passed, "{}", verdict.detail);
        let mmrv = SuiteGate {
            name: "mmrv".into(),
            gate: Gate::MaxMmrv { max: metrics.mmrv },
        };
        assert!(evaluate(&mmrv, &with).passed);
    }

    #[test]
    fn metric_gates_fail_on_undefined_metrics() {
        let names = vec!["a".to_string(), "b".to_string()];
        let outcomes = vec![vec![true], vec![false]];
        let estimated = [1.0, 0.0];
        let gate = SuiteGate {
            name: "rho".into(),
            gate: Gate::MinRankAgreement {
                metric: RankMetric::Spearman,
                min: 0.5,
            },
        };
        let mut metrics = pelican_stats::ranking_metrics(&[0.5, 0.5], &[0.2, 0.8]).unwrap();
        let mut with = inputs(&names, &outcomes, &estimated);
        with.metrics = Some(&metrics);
        let verdict = evaluate(&gate, &with);
        assert!(!verdict.passed);
        assert!(verdict.detail.contains("undefined"), "{}", verdict.detail);
        metrics.mmrv = 0.05;
        let mut with = inputs(&names, &outcomes, &estimated);
        with.metrics = Some(&metrics);
        let mmrv = SuiteGate {
            name: "mmrv".into(),
            gate: Gate::MaxMmrv { max: 0.1 },
        };
        assert!(evaluate(&mmrv, &with).passed);
        let min = SuiteGate {
            name: "min".into(),
            gate: Gate::MinSuccess {
                policy: 1,
                min: 0.5,
            },
        };
        let verdict = evaluate(&min, &with);
        assert!(!verdict.passed);
        assert!(verdict.detail.contains("(0/1)"), "{}", verdict.detail);
    }
}
