//! Confidence intervals for success rates (report Sec. 4.6: every success rate is reported
//! with its uncertainty) and the percentile rule the bootstrap uses.

use statrs::distribution::{ContinuousCDF, Normal};

use crate::error::StatsError;
use crate::validation::open_unit;

/// A closed interval `[lower, upper]` (shared with the reports and the API).
pub use pelican_data::Interval;

/// Two-sided standard-normal critical value `z` with `P(|Z| <= z) = confidence`.
pub(crate) fn normal_critical_value(confidence: f64) -> f64 {
    // `Normal::standard()` cannot fail; inverse_cdf of a probability in (0.5, 1) is finite.
    Normal::standard().inverse_cdf(0.5 + confidence / 2.0)
}

/// Wilson score interval for `successes` out of `trials` at two-sided `confidence`
/// (statsmodels `proportion_confint(method="wilson")`):
/// centre `(p + z^2/2n) / (1 + z^2/n)`, half-width
/// `z / (1 + z^2/n) * sqrt(p(1-p)/n + z^2/4n^2)`.
///
/// Errors: `trials` = 0, `successes` > `trials`, or `confidence` not in (0, 1).
pub fn wilson_interval(
    successes: u64,
    trials: u64,
    confidence: f64,
) -> Result<Interval, StatsError> {
    if trials == 0 {
        return Err(StatsError::CountBelowMinimum {
            argument: "trials",
            value: 0,
            minimum: 1,
        });
    }
    if successes > trials {
        return Err(StatsError::CountExceedsTotal {
            argument: "successes",
            value: successes,
            limit_name: "trials",
            limit: trials,
        });
    }
    open_unit("confidence", confidence)?;
    let n = trials as f64;
    let p = successes as f64 / n;
    let z = normal_critical_value(confidence);
    let z2 = z * z;
    let denominator = 1.0 + z2 / n;
    let centre = (p + z2 / (2.0 * n)) / denominator;
    let half_width = z * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt() / denominator;
    // The interval lies in [0, 1] mathematically; clamp only the last-ulp round-off.
    Ok(Interval {
        lower: (centre - half_width).max(0.0),
        upper: (centre + half_width).min(1.0),
    })
}

/// Percentile of sorted data with linear interpolation between order statistics
/// (Hyndman-Fan type 7, numpy's default `np.percentile(..., method="linear")`).
/// `sorted` must be non-empty and ascending; `q` in [0, 1].
pub(crate) fn percentile_sorted(sorted: &[f64], q: f64) -> f64 {
    let position = q * (sorted.len() - 1) as f64;
    let below = position.floor() as usize;
    let above = (below + 1).min(sorted.len() - 1);
    let fraction = position - below as f64;
    sorted[below] + fraction * (sorted[above] - sorted[below])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_a_hand_computed_case() {
        // 8 / 10 at 95 %: the textbook interval [0.4902, 0.9433].
        let interval = wilson_interval(8, 10, 0.95).unwrap();
        assert!((interval.lower - 0.490_162).abs() < 1e-6, "{interval:?}");
        assert!((interval.upper - 0.943_317).abs() < 1e-6, "{interval:?}");
    }

    #[test]
    fn wilson_rejects_bad_counts_and_levels() {
        assert_eq!(
            wilson_interval(1, 0, 0.95).unwrap_err(),
            StatsError::CountBelowMinimum {
                argument: "trials",
                value: 0,
                minimum: 1
            }
        );
        let err = wilson_interval(5, 4, 0.95).unwrap_err();
        assert_eq!(err.to_string(), "`successes` = 5 exceeds `trials` = 4");
        for bad in [0.0, 1.0, -0.5, f64::NAN] {
            let err = wilson_interval(1, 4, bad).unwrap_err();
            assert!(err.to_string().starts_with("`confidence` ="), "{err}");
        }
    }

    #[test]
    fn percentile_interpolates_linearly() {
        let data = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile_sorted(&data, 0.0), 1.0);
        assert_eq!(percentile_sorted(&data, 1.0), 4.0);
        assert!((percentile_sorted(&data, 0.5) - 2.5).abs() < 1e-15);
        assert!((percentile_sorted(&data, 0.25) - 1.75).abs() < 1e-15);
        assert_eq!(percentile_sorted(&[7.0], 0.3), 7.0);
    }
}
