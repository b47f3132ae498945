//! Kendall's tau-b with the two-sided p-value of `scipy.stats.kendalltau(method="auto")`
//! (report Sec. 4.6).
//!
//! * tau-b = (concordant - discordant) / sqrt(pairs - x_ties) / sqrt(pairs - y_ties), where
//!   a pair tied in x counts in x_ties (tied in both counts in both).
//! * p-value, as scipy chooses it: when neither sample has ties and either n <= 33 or
//!   min(discordant, concordant) <= 1, the exact null distribution of the concordant count
//!   (Kendall 1970; Mahonian numbers by scipy's cumulative-sum recurrence); otherwise the
//!   normal approximation of (concordant - discordant) with the tie-corrected variance.
//! * n = 2 without ties: tau = ±1 and p = 1, as scipy returns.
//!
//! Pairs are counted directly in O(n^2): the inputs are policy lists (tens to hundreds), and
//! the bootstrap calls this once per resample.

use std::cmp::Ordering;

use statrs::function::erf::erfc;
use statrs::function::factorial::factorial;

use crate::correlation::Correlation;
use crate::error::StatsError;
use crate::ranks::tie_group_sizes;
use crate::validation::paired_sample;

/// scipy's exact-method size limit in `method="auto"`.
const EXACT_MAX_N: usize = 33;

/// Pair counts of two samples.
#[derive(Debug, Default, Clone, Copy)]
struct PairCounts {
    concordant: u64,
    discordant: u64,
    x_ties: u64,
    y_ties: u64,
}

fn count_pairs(x: &[f64], y: &[f64]) -> PairCounts {
    let mut counts = PairCounts::default();
    for i in 0..x.len() {
        for j in (i + 1)..x.len() {
            // Inputs are finite, so partial_cmp is total here; -0.0 == 0.0 is a tie.
            let dx = x[i].partial_cmp(&x[j]).unwrap_or(Ordering::Equal);
            let dy = y[i].partial_cmp(&y[j]).unwrap_or(Ordering::Equal);
            match (dx, dy) {
                (Ordering::Equal, Ordering::Equal) => {
                    counts.x_ties += 1;
                    counts.y_ties += 1;
                }
                (Ordering::Equal, _) => counts.x_ties += 1,
                (_, Ordering::Equal) => counts.y_ties += 1,
                (a, b) if a == b => counts.concordant += 1,
                _ => counts.discordant += 1,
            }
        }
    }
    counts
}

/// Kendall's tau-b with scipy's `method="auto"` two-sided p-value. `None` when either input
/// is constant.
///
/// Errors: lengths differ, fewer than 2 pairs, or a non-finite value.
pub fn kendall_tau_b(x: &[f64], y: &[f64]) -> Result<Option<Correlation>, StatsError> {
    paired_sample("x", x, "y", y)?;
    let n = x.len();
    let counts = count_pairs(x, y);
    let Some(tau) = tau_from_counts(n, counts) else {
        return Ok(None);
    };
    let difference = counts.concordant as f64 - counts.discordant as f64;
    let untied = counts.x_ties == 0 && counts.y_ties == 0;
    let p_value = if untied && (n <= EXACT_MAX_N || counts.discordant.min(counts.concordant) <= 1) {
        exact_p(n, counts.concordant)
    } else {
        let Some(p) = asymptotic_p(x, y, counts, difference) else {
            return Ok(None);
        };
        p
    };
    Ok(Some(Correlation {
        value: tau,
        p_value,
    }))
}

/// tau-b from pair counts, scipy's order of operations; `None` when a side is constant.
fn tau_from_counts(n: usize, counts: PairCounts) -> Option<f64> {
    let total = (n * (n - 1) / 2) as u64;
    if counts.x_ties == total || counts.y_ties == total {
        return None;
    }
    // Exact from the pair counts: one rounding when the denominator is an integer.
    Some(crate::ranks::ratio_over_root(
        i128::from(counts.concordant) - i128::from(counts.discordant),
        i128::from(total - counts.x_ties),
        i128::from(total - counts.y_ties),
    ))
}

/// tau-b alone, without validation or p-value (the bootstrap's per-resample statistic).
pub(crate) fn tau_b_value(x: &[f64], y: &[f64]) -> Option<f64> {
    tau_from_counts(x.len(), count_pairs(x, y))
}

/// Tie statistics of one sample: (sum t(t-1)(t-2), sum t(t-1)(2t+5)) over tie groups t.
fn tie_moments(values: &[f64]) -> (f64, f64) {
    tie_group_sizes(values)
        .into_iter()
        .filter(|&t| t > 1)
        .map(|t| t as f64)
        .fold((0.0, 0.0), |(v0, v1), t| {
            (
                v0 + t * (t - 1.0) * (t - 2.0),
                v1 + t * (t - 1.0) * (2.0 * t + 5.0),
            )
        })
}

/// Normal approximation with scipy's tie-corrected variance of (concordant - discordant).
fn asymptotic_p(x: &[f64], y: &[f64], counts: PairCounts, difference: f64) -> Option<f64> {
    let n = x.len() as f64;
    let (x0, x1) = tie_moments(x);
    let (y0, y1) = tie_moments(y);
    let m = n * (n - 1.0);
    let mut variance = (m * (2.0 * n + 5.0) - x1 - y1) / 18.0
        + (2.0 * counts.x_ties as f64 * counts.y_ties as f64) / m;
    if x0 * y0 != 0.0 {
        variance += x0 * y0 / (9.0 * m * (n - 2.0));
    }
    if variance.is_nan() || variance <= 0.0 {
        return None;
    }
    let z = difference / variance.sqrt();
    Some(erfc(z.abs() / std::f64::consts::SQRT_2).min(1.0))
}

/// Exact two-sided p-value of `concordant` among n untied pairs (scipy's `_kendall_p_exact`).
pub(crate) fn exact_p(n: usize, concordant: u64) -> f64 {
    let total = (n * (n.saturating_sub(1)) / 2) as u64;
    let c = concordant.min(total - concordant) as usize;
    let prob = if n <= 2 {
        1.0
    } else if c == 0 {
        if n < 171 {
            2.0 / factorial(n as u64)
        } else {
            0.0
        }
    } else if c == 1 {
        if n < 172 {
            2.0 / factorial(n as u64 - 1)
        } else {
            0.0
        }
    } else if 4 * c == n * (n - 1) {
        1.0
    } else {
        mahonian_tail(n, c)
    };
    prob.clamp(0.0, 1.0)
}

/// Twice the probability that a random permutation of n has at most c inversions, from the
/// cumulative-sum recurrence of the Mahonian numbers, as scipy computes it. Only reached for
/// n <= 33 (larger n goes exact only with c <= 1), so n! stays far from overflow.
fn mahonian_tail(n: usize, c: usize) -> f64 {
    let mut counts = vec![0.0_f64; c + 1];
    counts[0] = 1.0;
    counts[1] = 1.0;
    for j in 3..=n {
        let mut running = 0.0;
        for value in counts.iter_mut() {
            running += *value;
            *value = running;
        }
        if j <= c {
            // Descending, so counts[k - j] still holds this step's cumulative value.
            for k in (j..=c).rev() {
                counts[k] -= counts[k - j];
            }
        }
    }
    2.0 * counts.iter().sum::<f64>() / factorial(n as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_p_small_cases_match_closed_forms() {
        // n = 3: c = 0 -> 2/3! ; c = 1 -> 2/2! = 1.
        assert!((exact_p(3, 0) - 1.0 / 3.0).abs() < 1e-15);
        assert!((exact_p(3, 3) - 1.0 / 3.0).abs() < 1e-15);
        assert_eq!(exact_p(3, 1), 1.0);
        assert_eq!(exact_p(2, 1), 1.0);
        // n = 4, c = 2: P(inv <= 2) = (1 + 3 + 5) / 24, two-sided 18/24.
        assert!((exact_p(4, 2) - 0.75).abs() < 1e-15);
    }

    #[test]
    fn constant_and_two_point_inputs() {
        assert_eq!(
            kendall_tau_b(&[2.0, 2.0, 2.0], &[1.0, 2.0, 3.0]).unwrap(),
            None
        );
        let tau = kendall_tau_b(&[0.0, 1.0], &[1.0, 0.0]).unwrap().unwrap();
        assert_eq!(
            tau,
            Correlation {
                value: -1.0,
                p_value: 1.0
            }
        );
    }

    #[test]
    fn bad_input_names_the_argument() {
        let err = kendall_tau_b(&[1.0, 2.0, 3.0], &[1.0, 2.0]).unwrap_err();
        assert!(
            err.to_string().contains("`y` has 2 entries but `x` has 3"),
            "{err}"
        );
        let err = kendall_tau_b(&[1.0, f64::NAN], &[1.0, 2.0]).unwrap_err();
        assert!(err.to_string().contains("`x[1]` = NaN"), "{err}");
    }
}
