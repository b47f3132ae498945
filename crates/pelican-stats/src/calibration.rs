//! How well the evaluator's success scores separate and calibrate against ground-truth
//! outcomes (report Sec. 4.5: evaluator accuracy, AUROC and calibration).
//!
//! Conventions:
//! * A score `s` predicts success when `s >= threshold`.
//! * Balanced accuracy is the mean recall over the classes present in the labels (scikit-learn's
//!   `balanced_accuracy_score`): the mean of the true-positive and true-negative rates with
//!   both classes, and the recall of the one class present when the labels hold one class
//!   (where scikit-learn also warns that the predictions hold a class absent from the labels).
//!   F1 is `2 TP / (2 TP + FP + FN)`. AUROC is the Mann-Whitney statistic with average ranks,
//!   which equals scikit-learn's `roc_auc_score` with tied scores (ties count one half). AUROC
//!   and the best threshold need both classes and are `None` otherwise; F1 is `None` when
//!   there is no positive label and no positive prediction (scikit-learn's zero-division
//!   case).
//! * ECE uses 10 equal-width bins with edges i/10: bin i holds `i/10 <= s < (i+1)/10`, the
//!   last bin also holds s = 1. ECE = sum over non-empty bins of
//!   `(n_bin / n) * |mean score - mean label|`.
//! * Best threshold: the candidates are the distinct observed scores (predict success when
//!   `s >= candidate`); the one with the highest balanced accuracy wins, the smallest
//!   candidate on a tie. Balanced accuracies are compared exactly as the integers
//!   `TP * N + TN * P`, so a tie is a true tie.

use serde::Serialize;

use crate::error::{Position, StatsError};
use crate::ranks::average_ranks;
use crate::validation::{at_least, same_length, unit_interval, unit_interval_at};

/// Number of equal-width bins of the expected calibration error.
pub const ECE_BINS: usize = 10;

/// Discrimination and calibration of scores against binary labels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CalibrationReport {
    /// Fraction of predictions (`score >= threshold`) equal to the label.
    pub accuracy: f64,
    /// Mean recall over the classes present: mean of TPR and TNR with both classes, the
    /// recall of the class present with one (scikit-learn's `balanced_accuracy_score`).
    pub balanced_accuracy: f64,
    /// F1 of the positive class; `None` without positive labels or predictions.
    pub f1: Option<f64>,
    /// Area under the ROC curve; `None` with one class only.
    pub auroc: Option<f64>,
    /// Expected calibration error over 10 equal-width bins.
    pub ece: f64,
    /// Observed score maximising balanced accuracy; `None` with one class only.
    pub best_threshold: Option<f64>,
}

/// Confusion counts at one threshold.
#[derive(Debug, Default, Clone, Copy)]
struct Confusion {
    true_positive: u64,
    false_positive: u64,
    true_negative: u64,
    false_negative: u64,
}

impl Confusion {
    fn at_threshold(labels: &[bool], scores: &[f64], threshold: f64) -> Self {
        let mut counts = Self::default();
        for (&label, &score) in labels.iter().zip(scores) {
            match (label, score >= threshold) {
                (true, true) => counts.true_positive += 1,
                (false, true) => counts.false_positive += 1,
                (false, false) => counts.true_negative += 1,
                (true, false) => counts.false_negative += 1,
            }
        }
        counts
    }
}

/// Computes the calibration report of `scores` (in [0, 1]) against `labels` at `threshold`.
///
/// Errors: lengths differ, no samples, a score not a finite number in [0, 1], or a threshold
/// outside [0, 1].
pub fn calibration(
    labels: &[bool],
    scores: &[f64],
    threshold: f64,
) -> Result<CalibrationReport, StatsError> {
    same_length("scores", scores.len(), "labels", labels.len())?;
    at_least("labels", labels.len(), 1)?;
    unit_interval("scores", scores)?;
    unit_interval_at("threshold", Position::Scalar, threshold)?;

    let n = labels.len() as f64;
    let confusion = Confusion::at_threshold(labels, scores, threshold);
    let positives = confusion.true_positive + confusion.false_negative;
    let negatives = confusion.true_negative + confusion.false_positive;
    let both_classes = positives > 0 && negatives > 0;

    let accuracy = (confusion.true_positive + confusion.true_negative) as f64 / n;
    let balanced_accuracy = balanced_accuracy(&confusion, positives, negatives);
    let f1_denominator =
        2 * confusion.true_positive + confusion.false_positive + confusion.false_negative;
    let f1 =
        (f1_denominator > 0).then(|| 2.0 * confusion.true_positive as f64 / f1_denominator as f64);
    Ok(CalibrationReport {
        accuracy,
        balanced_accuracy,
        f1,
        auroc: both_classes.then(|| auroc(labels, scores, positives, negatives)),
        ece: expected_calibration_error(labels, scores),
        best_threshold: both_classes.then(|| best_threshold(labels, scores, positives, negatives)),
    })
}

/// Mean recall over the classes present in the labels (at least one class is present).
fn balanced_accuracy(confusion: &Confusion, positives: u64, negatives: u64) -> f64 {
    let recalls: Vec<f64> = [
        (confusion.true_positive, positives),
        (confusion.true_negative, negatives),
    ]
    .into_iter()
    .filter(|&(_, total)| total > 0)
    .map(|(hits, total)| hits as f64 / total as f64)
    .collect();
    recalls.iter().sum::<f64>() / recalls.len() as f64
}

/// Mann-Whitney AUROC: `(rank sum of positives - P(P+1)/2) / (P N)` with average ranks.
fn auroc(labels: &[bool], scores: &[f64], positives: u64, negatives: u64) -> f64 {
    let ranks = average_ranks(scores);
    let positive_rank_sum: f64 = ranks
        .iter()
        .zip(labels)
        .filter(|(_, l)| **l)
        .map(|(r, _)| r)
        .sum();
    let p = positives as f64;
    (positive_rank_sum - p * (p + 1.0) / 2.0) / (p * negatives as f64)
}

/// Bin of a score in [0, 1]: the largest i in 0..10 with `i/10 <= s`.
fn ece_bin(score: f64) -> usize {
    (1..ECE_BINS)
        .rev()
        .find(|&i| score >= i as f64 / ECE_BINS as f64)
        .unwrap_or(0)
}

/// One bin of the reliability diagram behind the ECE.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReliabilityBin {
    /// Inclusive lower edge `i / 10`.
    pub lower: f64,
    /// Upper edge `(i + 1) / 10` (exclusive, except for the last bin).
    pub upper: f64,
    /// Samples in the bin.
    pub count: usize,
    /// Mean score of the bin (its confidence); `None` when empty.
    pub mean_score: Option<f64>,
    /// Fraction of positive labels in the bin (its accuracy); `None` when empty.
    pub positive_rate: Option<f64>,
}

/// The 10 equal-width bins of the ECE, for reliability plots (same binning as
/// [`CalibrationReport::ece`]).
///
/// Errors: lengths differ, no samples, or a score not a finite number in [0, 1].
pub fn reliability_bins(
    labels: &[bool],
    scores: &[f64],
) -> Result<Vec<ReliabilityBin>, StatsError> {
    same_length("scores", scores.len(), "labels", labels.len())?;
    at_least("labels", labels.len(), 1)?;
    unit_interval("scores", scores)?;
    Ok(bins_unchecked(labels, scores))
}

fn bins_unchecked(labels: &[bool], scores: &[f64]) -> Vec<ReliabilityBin> {
    let mut count = [0_usize; ECE_BINS];
    let mut score_sum = [0.0_f64; ECE_BINS];
    let mut label_sum = [0.0_f64; ECE_BINS];
    for (&label, &score) in labels.iter().zip(scores) {
        let bin = ece_bin(score);
        count[bin] += 1;
        score_sum[bin] += score;
        label_sum[bin] += f64::from(u8::from(label));
    }
    (0..ECE_BINS)
        .map(|b| {
            let size = count[b] as f64;
            let filled = count[b] > 0;
            ReliabilityBin {
                lower: b as f64 / ECE_BINS as f64,
                upper: (b + 1) as f64 / ECE_BINS as f64,
                count: count[b],
                mean_score: filled.then(|| score_sum[b] / size),
                positive_rate: filled.then(|| label_sum[b] / size),
            }
        })
        .collect()
}

/// Expected calibration error over [`ECE_BINS`] equal-width bins (see module docs).
fn expected_calibration_error(labels: &[bool], scores: &[f64]) -> f64 {
    let n = labels.len() as f64;
    bins_unchecked(labels, scores)
        .iter()
        .filter_map(|bin| {
            let gap = (bin.mean_score? - bin.positive_rate?).abs();
            Some(bin.count as f64 / n * gap)
        })
        .sum()
}

/// The observed score that maximises balanced accuracy (see module docs for the tie rule).
fn best_threshold(labels: &[bool], scores: &[f64], positives: u64, negatives: u64) -> f64 {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    // Sweep the candidates upwards; items below the candidate are predicted negative.
    let (mut below_positive, mut below_negative) = (0_u64, 0_u64);
    let mut best: Option<(u128, f64)> = None;
    let mut start = 0;
    while start < order.len() {
        let candidate = scores[order[start]];
        let true_positive = positives - below_positive;
        let objective = u128::from(true_positive) * u128::from(negatives)
            + u128::from(below_negative) * u128::from(positives);
        if best.is_none_or(|(value, _)| objective > value) {
            best = Some((objective, candidate));
        }
        while start < order.len() && scores[order[start]] == candidate {
            if labels[order[start]] {
                below_positive += 1;
            } else {
                below_negative += 1;
            }
            start += 1;
        }
    }
    best.map_or(scores[order[0]], |(_, threshold)| threshold)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ece_bins_use_left_closed_edges_and_a_closed_last_bin() {
        assert_eq!(ece_bin(0.0), 0);
        assert_eq!(ece_bin(0.0999), 0);
        assert_eq!(ece_bin(0.1), 1);
        assert_eq!(ece_bin(0.3), 3);
        assert_eq!(ece_bin(0.95), 9);
        assert_eq!(ece_bin(1.0), 9);
    }

    #[test]
    fn perfect_separation() {
        let labels = [false, false, true, true];
        let scores = [0.1, 0.2, 0.8, 0.9];
        let report = calibration(&labels, &scores, 0.5).unwrap();
        assert_eq!(report.accuracy, 1.0);
        assert_eq!(report.balanced_accuracy, 1.0);
        assert_eq!(report.f1, Some(1.0));
        assert_eq!(report.auroc, Some(1.0));
        assert_eq!(report.best_threshold, Some(0.8));
        assert!((report.ece - 0.15).abs() < 1e-12, "{}", report.ece);
    }

    #[test]
    fn reliability_bins_partition_the_samples() {
        let labels = [false, true, true, false, true];
        let scores = [0.05, 0.1, 0.15, 0.95, 1.0];
        let bins = reliability_bins(&labels, &scores).unwrap();
        assert_eq!(bins.len(), ECE_BINS);
        assert_eq!(bins.iter().map(|b| b.count).sum::<usize>(), 5);
        assert_eq!(
            (bins[0].count, bins[0].mean_score, bins[0].positive_rate),
            (1, Some(0.05), Some(0.0))
        );
        assert_eq!(bins[1].count, 2);
        assert_eq!(bins[1].positive_rate, Some(1.0));
        assert_eq!(bins[5].mean_score, None);
        assert_eq!((bins[9].count, bins[9].positive_rate), (2, Some(0.5)));
        assert_eq!(bins[9].upper, 1.0);
        let err = reliability_bins(&labels, &scores[..4]).unwrap_err();
        assert!(matches!(
            err,
            StatsError::LengthMismatch {
                argument: "scores",
                ..
            }
        ));
    }

    #[test]
    fn one_class_leaves_discrimination_undefined() {
        let report = calibration(&[true, true], &[0.2, 0.9], 0.5).unwrap();
        assert_eq!(report.accuracy, 0.5);
        // scikit-learn: the recall of the one class present.
        assert_eq!(report.balanced_accuracy, 0.5);
        assert_eq!(report.auroc, None);
        assert_eq!(report.best_threshold, None);
        assert_eq!(report.f1, Some(2.0 / 3.0));
        let report = calibration(&[false, false], &[0.2, 0.1], 0.5).unwrap();
        assert_eq!(report.f1, None);
        assert_eq!(report.balanced_accuracy, 1.0);
        assert_eq!(report.accuracy, 1.0);
        let report = calibration(&[false, false, false], &[0.7, 0.1, 0.3], 0.5).unwrap();
        assert_eq!(report.balanced_accuracy, 2.0 / 3.0);
    }

    #[test]
    fn bad_input_names_the_argument() {
        let err = calibration(&[true], &[0.5, 0.2], 0.5).unwrap_err();
        assert!(
            err.to_string()
                .contains("`scores` has 2 entries but `labels` has 1"),
            "{err}"
        );
        let err = calibration(&[], &[], 0.5).unwrap_err();
        assert_eq!(
            err,
            StatsError::TooFewValues {
                argument: "labels",
                actual: 0,
                minimum: 1
            }
        );
        let err = calibration(&[true, false], &[0.5, 1.2], 0.5).unwrap_err();
        assert!(
            err.to_string().contains("`scores[1]` = 1.2 is outside"),
            "{err}"
        );
        let err = calibration(&[true, false], &[0.5, f64::NAN], 0.5).unwrap_err();
        assert!(err.to_string().contains("`scores[1]` = NaN"), "{err}");
        let err = calibration(&[true], &[0.5], 1.5).unwrap_err();
        assert_eq!(
            err.to_string(),
            "`threshold` = 1.5 is outside the allowed range [0, 1]"
        );
        let err = calibration(&[true], &[0.5], f64::NAN).unwrap_err();
        assert!(err.to_string().starts_with("`threshold` = NaN"), "{err}");
    }
}
