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
