//! Paired bootstrap: determinism, pairing, undefined-resample counting, coverage sanity and
//! every input error.

use pelican_stats::{
    BootstrapConfig, Interval, Position, ReferenceOutcomes, StatsError, paired_bootstrap,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn config(resamples: usize, seed: u64) -> BootstrapConfig {
    BootstrapConfig {
        resamples,
        confidence: 0.95,
        seed,
    }
}

/// `[policy][condition]` Bernoulli outcomes with the given success probabilities.
fn bernoulli_outcomes(rng: &mut ChaCha8Rng, rates: &[f64], conditions: usize) -> Vec<Vec<f64>> {
    rates
        .iter()
        .map(|&p| {
            (0..conditions)
                .map(|_| f64::from(u8::from(rng.random::<f64>() < p)))
                .collect()
        })
        .collect()
}

#[test]
fn same_seed_same_intervals_other_seed_other_intervals() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let estimate = bernoulli_outcomes(&mut rng, &[0.2, 0.4, 0.5, 0.7, 0.9], 30);
    let reference = [0.1, 0.5, 0.4, 0.8, 0.85];
    let run = |seed| {
        paired_bootstrap(
            &estimate,
            ReferenceOutcomes::Rates(&reference),
            &config(300, seed),
        )
        .unwrap()
    };
    assert_eq!(run(42), run(42));
    assert_ne!(run(42).mae_pp, run(43).mae_pp);
    let intervals = run(42);
    for metric in [
        intervals.pearson,
        intervals.spearman,
        intervals.kendall,
        intervals.mmrv,
        intervals.mae_pp,
    ] {
        let Interval { lower, upper } = metric.interval.expect("defined");
        assert!(lower <= upper, "{metric:?}");
    }
    assert_eq!(intervals.mae_pp.defined_resamples, 300);
}

#[test]
fn reference_outcomes_are_resampled_with_the_same_indices() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let outcomes = bernoulli_outcomes(&mut rng, &[0.1, 0.5, 0.9, 0.3], 25);
    // Estimate == reference per condition: only a paired resample keeps them equal.
    let intervals = paired_bootstrap(
        &outcomes,
        ReferenceOutcomes::PerCondition(&outcomes),
        &config(200, 9),
    )
    .unwrap();
    assert_eq!(
        intervals.mae_pp.interval,
        Some(Interval {
            lower: 0.0,
            upper: 0.0
        })
    );
    assert_eq!(
        intervals.mmrv.interval,
        Some(Interval {
            lower: 0.0,
            upper: 0.0
        })
    );
    let pearson = intervals.pearson.interval.expect("defined");
    assert!(
        (pearson.lower - 1.0).abs() < 1e-12 && (pearson.upper - 1.0).abs() < 1e-12,
        "{pearson:?}"
    );
    // Unpaired (fixed) reference rates would leave a non-zero MAE spread.
    let rates: Vec<f64> = outcomes
        .iter()
        .map(|row| row.iter().sum::<f64>() / row.len() as f64)
        .collect();
    let fixed =
        paired_bootstrap(&outcomes, ReferenceOutcomes::Rates(&rates), &config(200, 9)).unwrap();
    assert!(fixed.mae_pp.interval.expect("defined").upper > 1.0);
}

#[test]
fn undefined_resamples_are_skipped_and_counted() {
    // Two policies, two conditions: the draws (0,1) and (1,0) give equal rates, so the
    // correlations are undefined on about half of the resamples.
    let estimate = vec![vec![1.0, 0.0], vec![0.0, 1.0]];
    let reference = [0.2, 0.8];
    let resamples = 2000;
    let intervals = paired_bootstrap(
        &estimate,
        ReferenceOutcomes::Rates(&reference),
        &config(resamples, 5),
    )
    .unwrap();
    let defined = intervals.pearson.defined_resamples;
    assert!((900..1100).contains(&defined), "{defined}");
    assert_eq!(intervals.spearman.defined_resamples, defined);
    assert_eq!(intervals.kendall.defined_resamples, defined);
    assert_eq!(intervals.mmrv.defined_resamples, resamples);
    assert_eq!(
        intervals.pearson.interval,
        Some(Interval {
            lower: -1.0,
            upper: 1.0
        })
    );

    // Identical policies: the estimate is constant on every resample.
    let same = vec![vec![1.0, 0.0, 1.0], vec![1.0, 0.0, 1.0]];
    let intervals =
        paired_bootstrap(&same, ReferenceOutcomes::Rates(&reference), &config(100, 5)).unwrap();
    assert_eq!(intervals.pearson.defined_resamples, 0);
    assert_eq!(intervals.pearson.interval, None);
    assert_eq!(intervals.kendall.interval, None);
    assert!(intervals.mae_pp.interval.is_some());
}

#[test]
fn mae_interval_covers_the_truth_at_about_the_nominal_rate() {
    // Estimate-side rates q, reference rates r = q - 0.15: true MAE = 15 pp, and with 300
    // conditions |s - r| never approaches 0, so the MAE estimate is unbiased.
    let q = [0.25, 0.35, 0.5, 0.6, 0.75, 0.9];
    let r: Vec<f64> = q.iter().map(|v| v - 0.15).collect();
    let conditions = 300;
    let datasets = 150;
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let mut covered = 0;
    let mut width_sum = 0.0;
    for dataset in 0..datasets {
        let outcomes = bernoulli_outcomes(&mut rng, &q, conditions);
        let intervals = paired_bootstrap(
            &outcomes,
            ReferenceOutcomes::Rates(&r),
            &config(400, dataset),
        )
        .unwrap();
        let interval = intervals.mae_pp.interval.expect("defined");
        covered += usize::from(interval.lower <= 15.0 && 15.0 <= interval.upper);
        width_sum += interval.upper - interval.lower;
    }
    let coverage = covered as f64 / datasets as f64;
    assert!((0.88..=0.995).contains(&coverage), "coverage {coverage}");
    // Normal theory: sd(MAE) = 100 * sqrt(sum q(1-q)/C) / K, width = 2 * 1.96 * sd.
    let variance: f64 = q.iter().map(|p| p * (1.0 - p) / conditions as f64).sum();
    let expected_width = 2.0 * 1.959_964 * 100.0 * variance.sqrt() / q.len() as f64;
    let mean_width = width_sum / datasets as f64;
    assert!(
        (mean_width / expected_width - 1.0).abs() < 0.1,
        "width {mean_width} vs {expected_width}"
    );
    println!(
        "bootstrap coverage {coverage:.3}, mean width {mean_width:.3} pp (normal theory {expected_width:.3})"
    );
}

#[test]
fn invalid_inputs_name_the_argument_and_limit() {
    let good = vec![vec![1.0, 0.0], vec![0.0, 1.0]];
    let rates = [0.5, 0.5];
    let cfg = config(10, 0);
    let err =
        paired_bootstrap(&good[..1], ReferenceOutcomes::Rates(&rates[..1]), &cfg).unwrap_err();
    assert_eq!(
        err,
        StatsError::TooFewValues {
            argument: "estimate_outcomes",
            actual: 1,
            minimum: 2
        }
    );

    let empty = vec![vec![], vec![]];
    let err = paired_bootstrap(&empty, ReferenceOutcomes::Rates(&rates), &cfg).unwrap_err();
    assert_eq!(
        err.to_string(),
        "`estimate_outcomes[0]` is empty; at least 1 entry is required"
    );

    let ragged = vec![vec![1.0, 0.0], vec![0.0]];
    let err = paired_bootstrap(&ragged, ReferenceOutcomes::Rates(&rates), &cfg).unwrap_err();
    assert_eq!(
        err,
        StatsError::RaggedRow {
            argument: "estimate_outcomes",
            row: 1,
            actual: 1,
            expected: 2
        }
    );

    let out_of_range = vec![vec![1.0, 0.0], vec![0.0, 1.5]];
    let err = paired_bootstrap(&out_of_range, ReferenceOutcomes::Rates(&rates), &cfg).unwrap_err();
    assert_eq!(
        err,
        StatsError::OutOfRange {
            argument: "estimate_outcomes",
            position: Position::Cell { row: 1, column: 1 },
            value: 1.5,
            min: 0.0,
            max: 1.0
        }
    );
    assert!(
        err.to_string().contains("`estimate_outcomes[1][1]` = 1.5"),
        "{err}"
    );

    let nan = vec![vec![f64::NAN, 0.0], vec![0.0, 1.0]];
    let err = paired_bootstrap(&nan, ReferenceOutcomes::Rates(&rates), &cfg).unwrap_err();
    assert!(
        err.to_string()
            .contains("`estimate_outcomes[0][0]` = NaN is not a finite number"),
        "{err}"
    );

    let err =
        paired_bootstrap(&good, ReferenceOutcomes::Rates(&[0.5, 0.5, 0.5]), &cfg).unwrap_err();
    assert!(matches!(
        err,
        StatsError::LengthMismatch {
            argument: "reference",
            actual: 3,
            expected: 2,
            ..
        }
    ));
    let err = paired_bootstrap(&good, ReferenceOutcomes::Rates(&[0.5, -0.1]), &cfg).unwrap_err();
    assert!(
        err.to_string().contains("`reference[1]` = -0.1 is outside"),
        "{err}"
    );

    let three_rows = vec![vec![1.0, 0.0]; 3];
    let err =
        paired_bootstrap(&good, ReferenceOutcomes::PerCondition(&three_rows), &cfg).unwrap_err();
    assert!(matches!(
        err,
        StatsError::LengthMismatch {
            argument: "reference",
            ..
        }
    ));
    let three_columns = vec![vec![1.0, 0.0, 1.0]; 2];
    let err =
        paired_bootstrap(&good, ReferenceOutcomes::PerCondition(&three_columns), &cfg).unwrap_err();
    assert_eq!(
        err.to_string(),
        "`reference[0]` has 3 entries but `estimate_outcomes[0]` has 2; they must have the same length"
    );
    let bad_reference = vec![vec![1.0, 0.0], vec![0.0, 2.0]];
    let err =
        paired_bootstrap(&good, ReferenceOutcomes::PerCondition(&bad_reference), &cfg).unwrap_err();
    assert!(err.to_string().contains("`reference[1][1]` = 2"), "{err}");

    let err = paired_bootstrap(&good, ReferenceOutcomes::Rates(&rates), &config(0, 0)).unwrap_err();
    assert_eq!(err.to_string(), "`resamples` = 0 is below the minimum 1");
    for confidence in [0.0, 1.0, 1.5, f64::NAN] {
        let cfg = BootstrapConfig {
            resamples: 10,
            confidence,
            seed: 0,
        };
        let err = paired_bootstrap(&good, ReferenceOutcomes::Rates(&rates), &cfg).unwrap_err();
        assert!(err.to_string().starts_with("`confidence` ="), "{err}");
    }
}

#[test]
fn paired_difference_interval_is_seeded_paired_and_checked() {
    use pelican_stats::paired_difference_interval;
    let a: Vec<f64> = (0..40).map(|i| f64::from(u8::from(i % 3 != 0))).collect();
    let b: Vec<f64> = (0..40).map(|i| f64::from(u8::from(i % 2 == 0))).collect();
    let cfg = config(2000, 5);
    let one = paired_difference_interval(&a, &b, &cfg).unwrap();
    assert_eq!(one, paired_difference_interval(&a, &b, &cfg).unwrap());
    let mean = a.iter().zip(&b).map(|(x, y)| x - y).sum::<f64>() / 40.0;
    assert!(
        one.lower < mean && mean < one.upper,
        "{one:?} around {mean}"
    );
    // Pairing: a constant difference has no spread at all, however noisy each side is.
    let shifted: Vec<f64> = b.iter().map(|y| y + 0.25).collect();
    let exact = paired_difference_interval(&shifted, &b, &cfg).unwrap();
    assert!((exact.lower - 0.25).abs() < 1e-12 && (exact.upper - 0.25).abs() < 1e-12);
    assert!(paired_difference_interval(&a, &b[..3], &cfg).is_err());
    assert!(paired_difference_interval(&[], &[], &cfg).is_err());
    assert!(paired_difference_interval(&[f64::NAN], &[0.0], &cfg).is_err());
    assert!(paired_difference_interval(&a, &b, &config(0, 1)).is_err());
}
