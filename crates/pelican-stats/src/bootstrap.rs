//! Paired bootstrap confidence intervals for the ranking metrics (report Sec. 4.6: metric
//! uncertainty over the evaluation conditions).
//!
//! Each of K policies is evaluated on the same C conditions (scene, seed, instruction). A
//! resample draws C condition indices with replacement and applies the SAME indices to every
//! policy's estimate outcomes and, when given per condition, to the reference outcomes, so
//! the correlation between policies that share a condition is preserved (paired). Per-policy
//! rates are the means over the drawn conditions; the metrics are recomputed on them.
//!
//! Algorithm, fixed so that a seed reproduces intervals across platforms and dependency
//! updates:
//! 1. `rng = ChaCha20Rng::seed_from_u64(seed)` (rand_core's PCG32 seed expansion).
//! 2. For each resample, C indices in condition order, each from Lemire's (2019)
//!    multiply-and-reject method on `rng.next_u64()`, which is exactly uniform on [0, C).
//! 3. A metric that is undefined on a resample (a constant rate vector makes a correlation
//!    undefined) is skipped for that resample and not counted in `defined_resamples`.
//! 4. Percentile interval at `confidence`: the `(1 - confidence)/2` and
//!    `(1 + confidence)/2` quantiles of the defined values, linearly interpolated
//!    (numpy's default percentile). No defined value leaves the interval `None`.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha20Rng;
use serde::{Deserialize, Serialize};

use crate::correlation::{pearson_value, spearman_value};
use crate::error::{Position, StatsError};
use crate::intervals::{Interval, percentile_sorted};
use crate::kendall::tau_b_value;
use crate::mmrv::{mae_pp_unchecked, mmrv_unchecked};
use crate::validation::{at_least, open_unit, same_length, unit_interval, unit_interval_at};

/// The reference side of a bootstrap: fixed per-policy rates, or outcomes on the same
/// conditions as the estimate (then resampled with the same indices).
#[derive(Debug, Clone, Copy)]
pub enum ReferenceOutcomes<'a> {
    /// One reference success rate per policy, held fixed across resamples.
    Rates(&'a [f64]),
    /// `[policy][condition]` reference outcomes in [0, 1], same shape as the estimate.
    PerCondition(&'a [Vec<f64>]),
}

/// Bootstrap settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BootstrapConfig {
    /// Number of resamples (at least 1; 1000-10000 is typical).
    pub resamples: usize,
    /// Two-sided confidence level in (0, 1).
    pub confidence: f64,
    /// Seed of the ChaCha20 stream.
    pub seed: u64,
}

impl Default for BootstrapConfig {
    fn default() -> Self {
        Self {
            resamples: 2000,
            confidence: 0.95,
            seed: 0,
        }
    }
}

/// The percentile interval of one metric and how many resamples it was defined on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MetricInterval {
    /// `None` when the metric was undefined on every resample.
    pub interval: Option<Interval>,
    /// Resamples on which the metric was defined (and so entered the percentiles).
    pub defined_resamples: usize,
}

/// Bootstrap intervals of every ranking metric. Correlation intervals are for the
/// coefficient value (not its p-value).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RankingIntervals {
    /// Pearson's r.
    pub pearson: MetricInterval,
    /// Spearman's rho.
    pub spearman: MetricInterval,
    /// Kendall's tau-b.
    pub kendall: MetricInterval,
    /// MMRV.
    pub mmrv: MetricInterval,
    /// MAE in percentage points.
    pub mae_pp: MetricInterval,
}

/// Paired bootstrap over conditions; see the module docs for the exact algorithm.
///
/// Errors: fewer than 2 policies, no conditions, ragged rows, a reference of the wrong shape,
/// an outcome that is not a finite number in [0, 1], zero resamples, or a confidence level
/// outside (0, 1).
pub fn paired_bootstrap(
    estimate_outcomes: &[Vec<f64>],
    reference: ReferenceOutcomes<'_>,
    config: &BootstrapConfig,
) -> Result<RankingIntervals, StatsError> {
    let conditions = validate_outcomes("estimate_outcomes", estimate_outcomes)?;
    match reference {
        ReferenceOutcomes::Rates(rates) => {
            same_length(
                "reference",
                rates.len(),
                "estimate_outcomes",
                estimate_outcomes.len(),
            )?;
            unit_interval("reference", rates)?;
        }
        ReferenceOutcomes::PerCondition(outcomes) => {
            same_length(
                "reference",
                outcomes.len(),
                "estimate_outcomes",
                estimate_outcomes.len(),
            )?;
            let reference_conditions = validate_outcomes("reference", outcomes)?;
            same_length(
                "reference[0]",
                reference_conditions,
                "estimate_outcomes[0]",
                conditions,
            )?;
        }
    }
    if config.resamples == 0 {
        return Err(StatsError::CountBelowMinimum {
            argument: "resamples",
            value: 0,
            minimum: 1,
        });
    }
    open_unit("confidence", config.confidence)?;

    let policies = estimate_outcomes.len();
    let mut rng = ChaCha20Rng::seed_from_u64(config.seed);
    let mut indices = vec![0_usize; conditions];
    let mut estimate = vec![0.0; policies];
    let mut reference_rates = match reference {
        ReferenceOutcomes::Rates(rates) => rates.to_vec(),
        ReferenceOutcomes::PerCondition(_) => vec![0.0; policies],
    };
    let mut samples = MetricSamples::with_capacity(config.resamples);
    for _ in 0..config.resamples {
        for index in indices.iter_mut() {
            *index = uniform_below(&mut rng, conditions);
        }
        resampled_rates(estimate_outcomes, &indices, &mut estimate);
        if let ReferenceOutcomes::PerCondition(outcomes) = reference {
            resampled_rates(outcomes, &indices, &mut reference_rates);
        }
        samples.push(&estimate, &reference_rates);
    }
    Ok(samples.intervals(config.confidence))
}

/// Paired bootstrap interval of `mean(a - b)` over paired observations (e.g. a method's
/// success against the single-sample success on the same states): each resample draws n pair
/// indices with replacement and applies them to both sides. Same generator, index rule and
/// percentile rule as [`paired_bootstrap`] (module docs, steps 1, 2 and 4).
///
/// Errors: lengths differ, no pairs, a value that is not finite, zero resamples, or a
/// confidence level outside (0, 1).
pub fn paired_difference_interval(
    a: &[f64],
    b: &[f64],
    config: &BootstrapConfig,
) -> Result<Interval, StatsError> {
    same_length("b", b.len(), "a", a.len())?;
    at_least("a", a.len(), 1)?;
    crate::validation::finite("a", a)?;
    crate::validation::finite("b", b)?;
    if config.resamples == 0 {
        return Err(StatsError::CountBelowMinimum {
            argument: "resamples",
            value: 0,
            minimum: 1,
        });
    }
    open_unit("confidence", config.confidence)?;
    let n = a.len();
    let mut rng = ChaCha20Rng::seed_from_u64(config.seed);
    let mut means: Vec<f64> = (0..config.resamples)
        .map(|_| {
            (0..n)
                .map(|_| {
                    let i = uniform_below(&mut rng, n);
                    a[i] - b[i]
                })
                .sum::<f64>()
                / n as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    let tail = (1.0 - config.confidence) / 2.0;
    Ok(Interval {
        lower: percentile_sorted(&means, tail),
        upper: percentile_sorted(&means, 1.0 - tail),
    })
}

/// Checks a `[policy][condition]` matrix (>= 2 rows, >= 1 column, rectangular, values in
/// [0, 1]) and returns its number of conditions.
fn validate_outcomes(argument: &'static str, outcomes: &[Vec<f64>]) -> Result<usize, StatsError> {
    at_least(argument, outcomes.len(), 2)?;
    let conditions = outcomes[0].len();
    if conditions == 0 {
        return Err(StatsError::EmptyEntry {
            argument,
            index: 0,
            field: "",
        });
    }
    for (row, values) in outcomes.iter().enumerate() {
        if values.len() != conditions {
            return Err(StatsError::RaggedRow {
                argument,
                row,
                actual: values.len(),
                expected: conditions,
            });
        }
        for (column, &value) in values.iter().enumerate() {
            unit_interval_at(argument, Position::Cell { row, column }, value)?;
        }
    }
    Ok(conditions)
}

/// Per-policy mean outcome over the drawn condition indices.
fn resampled_rates(outcomes: &[Vec<f64>], indices: &[usize], rates: &mut [f64]) {
    for (rate, row) in rates.iter_mut().zip(outcomes) {
        *rate = indices.iter().map(|&c| row[c]).sum::<f64>() / indices.len() as f64;
    }
}

/// Exactly uniform integer in [0, bound) by Lemire's multiply-and-reject method
/// ("Fast random integer generation in an interval", ACM TOMACS 2019). `bound` >= 1.
fn uniform_below(rng: &mut ChaCha20Rng, bound: usize) -> usize {
    let bound = bound as u64;
    let mut product = u128::from(rng.next_u64()) * u128::from(bound);
    let mut low = product as u64;
    if low < bound {
        let threshold = bound.wrapping_neg() % bound;
        while low < threshold {
            product = u128::from(rng.next_u64()) * u128::from(bound);
            low = product as u64;
        }
    }
    (product >> 64) as usize
}

/// The defined metric values collected over resamples.
struct MetricSamples {
    pearson: Vec<f64>,
    spearman: Vec<f64>,
    kendall: Vec<f64>,
    mmrv: Vec<f64>,
    mae_pp: Vec<f64>,
}

impl MetricSamples {
    fn with_capacity(resamples: usize) -> Self {
        Self {
            pearson: Vec::with_capacity(resamples),
            spearman: Vec::with_capacity(resamples),
            kendall: Vec::with_capacity(resamples),
            mmrv: Vec::with_capacity(resamples),
            mae_pp: Vec::with_capacity(resamples),
        }
    }

    fn push(&mut self, estimate: &[f64], reference: &[f64]) {
        self.pearson.extend(pearson_value(estimate, reference));
        self.spearman.extend(spearman_value(estimate, reference));
        self.kendall.extend(tau_b_value(estimate, reference));
        self.mmrv.push(mmrv_unchecked(estimate, reference));
        self.mae_pp.push(mae_pp_unchecked(estimate, reference));
    }

    fn intervals(self, confidence: f64) -> RankingIntervals {
        RankingIntervals {
            pearson: percentile_interval(self.pearson, confidence),
            spearman: percentile_interval(self.spearman, confidence),
            kendall: percentile_interval(self.kendall, confidence),
            mmrv: percentile_interval(self.mmrv, confidence),
            mae_pp: percentile_interval(self.mae_pp, confidence),
        }
    }
}

/// Percentile interval of the collected values (see module docs, step 4).
fn percentile_interval(mut values: Vec<f64>, confidence: f64) -> MetricInterval {
    let defined_resamples = values.len();
    if values.is_empty() {
        return MetricInterval {
            interval: None,
            defined_resamples,
        };
    }
    values.sort_by(f64::total_cmp);
    let tail = (1.0 - confidence) / 2.0;
    MetricInterval {
        interval: Some(Interval {
            lower: percentile_sorted(&values, tail),
            upper: percentile_sorted(&values, 1.0 - tail),
        }),
        defined_resamples,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_below_stays_in_range_and_hits_every_value() {
        let mut rng = ChaCha20Rng::seed_from_u64(7);
        let mut seen = [0_usize; 5];
        for _ in 0..5000 {
            seen[uniform_below(&mut rng, 5)] += 1;
        }
        for count in seen {
            assert!((900..1100).contains(&count), "{seen:?}");
        }
        assert_eq!(uniform_below(&mut rng, 1), 0);
    }
}
