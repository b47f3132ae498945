//! Pearson's r and Spearman's rho with two-sided p-values that match `scipy.stats` defaults
//! (report Sec. 4.6: the estimate-vs-reference ranking of policy checkpoints).
//!
//! * Pearson: `scipy.stats.pearsonr` — under the null, r follows a Beta(n/2 - 1, n/2 - 1)
//!   distribution on (-1, 1); the two-sided p-value is `2 * I_{(1-|r|)/2}(a, a)`.
//!   For n = 2, r is exactly ±1 and p = 1, as scipy returns.
//! * Spearman: `scipy.stats.spearmanr` — Pearson's r of the average ranks, p-value from the
//!   Student t approximation with n - 2 degrees of freedom, evaluated as the regularised
//!   incomplete beta `I_h(dof/2, 1/2)` with `h = dof / (dof + t^2)` written in a form that
//!   stays accurate near |rho| = 1. For n = 2 scipy reports p = NaN (t with 0 degrees of
//!   freedom); this crate reports p = 1, the exact permutation p-value for two points (every
//!   pairing gives |rho| = 1), matching what `pearsonr` and `kendalltau` return for n = 2.
//!
//! A constant input makes every coefficient undefined: the result is `None`.

use serde::Serialize;
use statrs::function::beta::beta_reg;

use crate::error::StatsError;
use crate::ranks::{doubled_average_ranks, integer_pearson};
use crate::validation::paired_sample;

/// A correlation coefficient with its two-sided p-value against "no association".
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Correlation {
    /// The coefficient, in [-1, 1].
    pub value: f64,
    /// Two-sided p-value, in [0, 1].
    pub p_value: f64,
}

/// True when every value equals the first (scipy's exact-equality constant check).
fn is_constant(values: &[f64]) -> bool {
    values.iter().all(|&v| v == values[0])
}

/// Pearson's coefficient of two non-constant samples, computed as scipy does: centre, scale
/// by the largest absolute deviation before taking norms, dot the unit vectors, clip to
/// [-1, 1]. Returns `None` if the centred data vanish numerically.
fn pearson_coefficient(x: &[f64], y: &[f64]) -> Option<f64> {
    let unit_x = unit_centred(x)?;
    let unit_y = unit_centred(y)?;
    let r: f64 = unit_x.iter().zip(&unit_y).map(|(a, b)| a * b).sum();
    Some(r.clamp(-1.0, 1.0))
}

/// `(v - mean) / ||v - mean||`, with the norm taken of the max-scaled deviations.
fn unit_centred(values: &[f64]) -> Option<Vec<f64>> {
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    let centred: Vec<f64> = values.iter().map(|v| v - mean).collect();
    let max_abs = centred.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if max_abs == 0.0 {
        return None;
    }
    let norm = max_abs
        * centred
            .iter()
            .map(|v| (v / max_abs).powi(2))
            .sum::<f64>()
            .sqrt();
    if norm == 0.0 || !norm.is_finite() {
        return None;
    }
    Some(centred.iter().map(|v| v / norm).collect())
}

/// Pearson's r alone, without validation or p-value; `None` when a side is constant.
pub(crate) fn pearson_value(x: &[f64], y: &[f64]) -> Option<f64> {
    if is_constant(x) || is_constant(y) {
        return None;
    }
    // With two points r is exactly ±1; scipy rounds away the last-ulp error.
    let r = pearson_coefficient(x, y)?;
    Some(if x.len() == 2 { r.round() } else { r })
}

/// Spearman's rho alone, without validation or p-value; `None` when a side is constant.
pub(crate) fn spearman_value(x: &[f64], y: &[f64]) -> Option<f64> {
    if is_constant(x) || is_constant(y) {
        return None;
    }
    // Exact on the (doubled, so integer) average ranks: a rho of exactly 0.5 is 0.5, not
    // 0.49999999999999994 (a gate at 0.5 must pass it).
    integer_pearson(&doubled_average_ranks(x), &doubled_average_ranks(y))
}

/// Pearson's r with scipy's exact Beta p-value. `None` when either input is constant.
///
/// Errors: lengths differ, fewer than 2 pairs, or a non-finite value.
pub fn pearson(x: &[f64], y: &[f64]) -> Result<Option<Correlation>, StatsError> {
    paired_sample("x", x, "y", y)?;
    let Some(r) = pearson_value(x, y) else {
        return Ok(None);
    };
    let n = x.len();
    if n == 2 {
        return Ok(Some(Correlation {
            value: r,
            p_value: 1.0,
        }));
    }
    let shape = n as f64 / 2.0 - 1.0;
    let p_value = (2.0 * beta_reg(shape, shape, (1.0 - r.abs()) / 2.0)).min(1.0);
    Ok(Some(Correlation { value: r, p_value }))
}

/// Spearman's rho (Pearson's r of average ranks) with the t-approximation p-value of
/// `scipy.stats.spearmanr`. `None` when either input is constant.
///
/// Errors: lengths differ, fewer than 2 pairs, or a non-finite value.
pub fn spearman(x: &[f64], y: &[f64]) -> Result<Option<Correlation>, StatsError> {
    paired_sample("x", x, "y", y)?;
    let Some(rho) = spearman_value(x, y) else {
        return Ok(None);
    };
    let dof = x.len() as f64 - 2.0;
    if dof == 0.0 {
        return Ok(Some(Correlation {
            value: rho,
            p_value: 1.0,
        }));
    }
    Ok(Some(Correlation {
        value: rho,
        p_value: t_two_sided_p(rho, dof),
    }))
}

/// Two-sided p of `t = rho * sqrt(dof / ((1 + rho)(1 - rho)))` under Student t(dof):
/// `I_h(dof/2, 1/2)` with `h = dof/(dof + t^2) = (1+rho)(1-rho) / ((1+rho)(1-rho) + rho^2)`.
fn t_two_sided_p(rho: f64, dof: f64) -> f64 {
    let one_minus_sq = ((1.0 + rho) * (1.0 - rho)).max(0.0);
    let h = one_minus_sq / (one_minus_sq + rho * rho);
    beta_reg(dof / 2.0, 0.5, h.clamp(0.0, 1.0)).min(1.0)
}

#[cfg(test)]
mod tests {

    #[test]
    fn spearman_of_exactly_one_half_is_one_half() {
        // Average ranks [2, 3.5, 3.5, 1] and [3.5, 3.5, 2, 1]: rho = 9 / 18 exactly; the
        // floating-point Pearson of the ranks gave 0.4999999999999999, which a gate at
        // 0.5 failed.
        let rho = spearman(&[1.0, 2.0, 2.0, 0.0], &[4.0, 4.0, 2.0, 1.0])
            .unwrap()
            .unwrap();
        assert_eq!(rho.value, 0.5);
        assert_eq!(
            spearman_value(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]),
            Some(-1.0)
        );
        assert_eq!(spearman_value(&[1.0, 1.0, 1.0], &[3.0, 2.0, 1.0]), None);
    }

    use super::*;

    #[test]
    fn constant_input_is_undefined_not_zero() {
        assert_eq!(pearson(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).unwrap(), None);
        assert_eq!(spearman(&[1.0, 2.0, 3.0], &[4.0, 4.0, 4.0]).unwrap(), None);
    }

    #[test]
    fn two_points_are_perfectly_correlated_with_p_one() {
        let r = pearson(&[0.1, 0.7], &[0.9, 0.2]).unwrap().unwrap();
        assert_eq!(
            r,
            Correlation {
                value: -1.0,
                p_value: 1.0
            }
        );
        let rho = spearman(&[0.1, 0.7], &[0.2, 0.9]).unwrap().unwrap();
        assert!((rho.value - 1.0).abs() < 1e-12);
        assert_eq!(rho.p_value, 1.0);
    }

    #[test]
    fn perfect_spearman_has_zero_p() {
        let rho = spearman(&[1.0, 2.0, 3.0, 4.0], &[1.0, 4.0, 9.0, 16.0])
            .unwrap()
            .unwrap();
        assert!((rho.value - 1.0).abs() < 1e-12);
        assert!(rho.p_value < 1e-6);
    }

    #[test]
    fn bad_input_names_the_argument() {
        let err = pearson(&[1.0, 2.0], &[1.0]).unwrap_err();
        assert_eq!(
            err,
            StatsError::LengthMismatch {
                argument: "y",
                actual: 1,
                other: "x",
                expected: 2
            }
        );
        let err = spearman(&[1.0], &[1.0]).unwrap_err();
        assert_eq!(
            err,
            StatsError::TooFewValues {
                argument: "x",
                actual: 1,
                minimum: 2
            }
        );
        let err = pearson(&[1.0, f64::NAN], &[1.0, 2.0]).unwrap_err();
        assert!(err.to_string().contains("`x[1]`"), "{err}");
        let err = spearman(&[1.0, 2.0], &[f64::INFINITY, 2.0]).unwrap_err();
        assert!(err.to_string().contains("`y[0]`"), "{err}");
    }
}
