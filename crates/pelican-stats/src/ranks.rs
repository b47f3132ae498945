//! Average ranks and tie groups, the shared basis of Spearman's rho, Kendall's tie
//! corrections and AUROC.
//!
//! Values are compared with `==` after sorting with `total_cmp`, so `-0.0` and `0.0` tie
//! (as in `scipy.stats.rankdata`); callers have already rejected NaN.

/// Indices of `values` in ascending order (stable).
fn ascending_order(values: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    order
}

/// 1-based ranks with ties given the mean of the ranks they span
/// (`scipy.stats.rankdata(method="average")`).
pub(crate) fn average_ranks(values: &[f64]) -> Vec<f64> {
    let order = ascending_order(values);
    let mut ranks = vec![0.0; values.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && values[order[end]] == values[order[start]] {
            end += 1;
        }
        // Positions start..end (0-based) share ranks start+1 ..= end; their mean:
        let rank = (start + 1 + end) as f64 / 2.0;
        for &index in &order[start..end] {
            ranks[index] = rank;
        }
        start = end;
    }
    ranks
}

/// Twice the average ranks: integers (`start + 1 + end`), so rank statistics can be computed
/// in exact integer arithmetic.
pub(crate) fn doubled_average_ranks(values: &[f64]) -> Vec<i64> {
    average_ranks(values)
        .into_iter()
        .map(|r| (2.0 * r) as i64)
        .collect()
}

/// `numerator / sqrt(a * b)` for integers `a, b > 0`, rounded once when `a * b` is a perfect
/// square (then a result that is a ratio of integers, e.g. exactly 0.5, comes out exactly),
/// otherwise from the correctly rounded square roots. Clamped to [-1, 1].
pub(crate) fn ratio_over_root(numerator: i128, a: i128, b: i128) -> f64 {
    let root = a.checked_mul(b).and_then(|p| {
        let r = integer_sqrt(p);
        (r * r == p).then_some(r)
    });
    let value = match root {
        Some(r) => exact_ratio(numerator, r),
        None => numerator as f64 / (a as f64).sqrt() / (b as f64).sqrt(),
    };
    value.clamp(-1.0, 1.0)
}

/// `n / d` for integers, one rounding when both fit f64's 53-bit integers exactly; reduced by
/// their gcd first so they usually do.
fn exact_ratio(n: i128, d: i128) -> f64 {
    let g = gcd(n.unsigned_abs(), d.unsigned_abs()).max(1) as i128;
    (n / g) as f64 / (d / g) as f64
}

fn gcd(mut a: u128, mut b: u128) -> u128 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// Floor of the square root of `p >= 0`.
fn integer_sqrt(p: i128) -> i128 {
    if p < 2 {
        return p.max(0);
    }
    let mut x = (p as f64).sqrt() as i128;
    while x * x > p {
        x -= 1;
    }
    while (x + 1) * (x + 1) <= p {
        x += 1;
    }
    x
}

/// Pearson's r of integer samples in exact arithmetic: `(n Sxy - Sx Sy) / sqrt((n Sxx - Sx^2)
/// (n Syy - Sy^2))` with [`ratio_over_root`]; `None` when a side is constant.
pub(crate) fn integer_pearson(x: &[i64], y: &[i64]) -> Option<f64> {
    let n = x.len() as i128;
    let sum = |v: &[i64]| v.iter().map(|&a| i128::from(a)).sum::<i128>();
    let dot = |u: &[i64], v: &[i64]| {
        u.iter()
            .zip(v)
            .map(|(&a, &b)| i128::from(a) * i128::from(b))
            .sum::<i128>()
    };
    let (sx, sy) = (sum(x), sum(y));
    let a = n * dot(x, x) - sx * sx;
    let b = n * dot(y, y) - sy * sy;
    if a <= 0 || b <= 0 {
        return None;
    }
    Some(ratio_over_root(n * dot(x, y) - sx * sy, a, b))
}

/// Sizes of the groups of equal values (groups of size 1 included).
pub(crate) fn tie_group_sizes(values: &[f64]) -> Vec<usize> {
    let order = ascending_order(values);
    let mut sizes = Vec::new();
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && values[order[end]] == values[order[start]] {
            end += 1;
        }
        sizes.push(end - start);
        start = end;
    }
    sizes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn average_ranks_share_the_mean_rank_of_a_tie() {
        assert_eq!(
            average_ranks(&[3.0, 1.0, 3.0, 2.0]),
            vec![3.5, 1.0, 3.5, 2.0]
        );
        assert_eq!(average_ranks(&[-0.0, 0.0]), vec![1.5, 1.5]);
    }

    #[test]
    fn tie_groups_count_every_distinct_value() {
        let mut sizes = tie_group_sizes(&[2.0, 1.0, 2.0, 2.0, 5.0]);
        sizes.sort_unstable();
        assert_eq!(sizes, vec![1, 1, 3]);
    }
}
