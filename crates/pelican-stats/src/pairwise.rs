//! Bradley-Terry rankings from pairwise judgements, with Davidson's tie model (issue 18, item 4;
//! docs/ARCHITECTURE.md, "Reward, GRPO and Bradley-Terry").
//!
//! The report ranks policies by success rate (report Sec. 4.6); pairwise rankings are the other
//! common form (RoboArena fits Bradley-Terry to human judgements). Here the judgements come from
//! the evaluator: two policies' rollouts from the same condition are compared on their terminal
//! success estimate q ([`judge`], [`judgements_from_scores`]).
//!
//! **Models.** Item `i` has log-strength `theta_i` (`pi_i = exp(theta_i)`).
//! * Bradley-Terry: `P(i beats j) = pi_i / (pi_i + pi_j)`.
//! * Davidson (1970), with tie parameter `nu = exp(lambda) > 0`:
//!   `P(i beats j) = pi_i / D`, `P(tie) = nu sqrt(pi_i pi_j) / D`,
//!   `D = pi_i + pi_j + nu sqrt(pi_i pi_j)`.
//!
//! **Identifiability.** The likelihood depends on differences of log-strengths only, so the
//! fit fixes `sum_i theta_i = 0` (choix's centring). The observed information `I` (the negative
//! Hessian of the log-likelihood in `(theta, lambda)`) is then singular exactly along
//! `u = (1, ..., 1, 0)`, and the covariance of the constrained estimate is
//! `Z (Z^T I Z)^-1 Z^T` for any basis `Z` of `{sum theta = 0}`, which equals the Moore-Penrose
//! pseudo-inverse `I^+` because that subspace is `I`'s range. It is computed as
//! `(I + u u^T)^-1 - u u^T / n^2` (`u` is an eigenvector of `I + u u^T` with eigenvalue `n`).
//! Standard errors are the square roots of its diagonal; intervals are Wald intervals
//! `theta_i +- z SE_i`.
//!
//! **Existence.** The maximum-likelihood estimate exists (and is unique) only when no direction
//! of the parameters leaves the log-likelihood non-decreasing. For Bradley-Terry that is Ford's
//! condition: the comparison graph is connected and no set of items never loses to the rest. For
//! Davidson it is: at least one tie and one decisive outcome, no set of items that never loses
//! to (nor ties with) the rest, and no ordering of the items in which every win goes strictly
//! down by at least one step while every tie spans at most one step (which would let `nu` and
//! the spread grow together); the last is a system of difference constraints, checked with
//! Bellman-Ford. A failed condition is [`StatsError::NoMaximumLikelihood`], never an infinite
//! strength.
//!
//! Fixtures: `tools/fixtures/stats/gen_bt_fixtures.py` (choix for Bradley-Terry; a scipy MLE
//! written in the script for Davidson).

use std::collections::BTreeMap;

use crate::error::{PairwiseDegeneracy, Position, StatsError};
use crate::intervals::{Interval, normal_critical_value};
use crate::validation::{finite_at, open_unit};

/// Default margin on the evaluator's success estimate q below which two rollouts are a tie.
///
/// The report (Sec. 4.6, 4.8) defines no pairwise judgement, so this is the project's choice:
/// 0.05 on q in [0, 1], the width of one reliability bin of the calibration report (20 bins).
pub const DEFAULT_TIE_MARGIN: f64 = 0.05;

/// Newton iterations before a fit gives up ([`StatsError::NotConverged`]).
const MAX_ITERATIONS: usize = 200;

/// A Newton step shorter than this (in every coordinate) ends the fit.
const STEP_TOLERANCE: f64 = 1e-13;

/// The result of one comparison, from the first item's side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The first item won.
    FirstWins,
    /// The second item won.
    SecondWins,
    /// Neither won.
    Tie,
}

/// One pairwise judgement between items (policies) `first` and `second`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Judgement {
    /// Index of the first item.
    pub first: usize,
    /// Index of the second item.
    pub second: usize,
    /// What happened.
    pub outcome: Outcome,
}

impl Judgement {
    /// `winner` beat `loser`.
    pub fn win(winner: usize, loser: usize) -> Self {
        Self {
            first: winner,
            second: loser,
            outcome: Outcome::FirstWins,
        }
    }

    /// `first` and `second` tied.
    pub fn tie(first: usize, second: usize) -> Self {
        Self {
            first,
            second,
            outcome: Outcome::Tie,
        }
    }
}

/// Judges two rollouts from one condition by their success estimates: the first wins when
/// `first_q - second_q > margin`, loses when `second_q - first_q > margin`, and ties otherwise
/// (a difference of exactly `margin` is a tie).
///
/// Errors: a non-finite score, or a `margin` that is negative or not finite.
pub fn judge(first_q: f64, second_q: f64, margin: f64) -> Result<Outcome, StatsError> {
    check_margin(margin)?;
    finite_at("first_q", Position::Scalar, first_q)?;
    finite_at("second_q", Position::Scalar, second_q)?;
    Ok(outcome_by_margin(first_q - second_q, margin))
}

fn outcome_by_margin(difference: f64, margin: f64) -> Outcome {
    if difference > margin {
        Outcome::FirstWins
    } else if difference < -margin {
        Outcome::SecondWins
    } else {
        Outcome::Tie
    }
}

fn check_margin(margin: f64) -> Result<(), StatsError> {
    finite_at("margin", Position::Scalar, margin)?;
    if margin < 0.0 {
        return Err(StatsError::OutOfRange {
            argument: "margin",
            position: Position::Scalar,
            value: margin,
            min: 0.0,
            max: f64::INFINITY,
        });
    }
    Ok(())
}

/// Turns two policies' per-condition success estimates into judgements, one per condition:
/// `first_q[c]` against `second_q[c]` by [`judge`]'s margin rule, labelled with the item
/// indices `first` and `second`.
///
/// Errors: different lengths, a non-finite score (named with its condition), a bad `margin`,
/// or `first == second`.
pub fn judge_policies(
    first: usize,
    first_q: &[f64],
    second: usize,
    second_q: &[f64],
    margin: f64,
) -> Result<Vec<Judgement>, StatsError> {
    check_margin(margin)?;
    crate::validation::same_length("second_q", second_q.len(), "first_q", first_q.len())?;
    if first == second {
        return Err(StatsError::SelfComparison {
            argument: "first",
            index: 0,
            item: first,
        });
    }
    first_q
        .iter()
        .zip(second_q)
        .enumerate()
        .map(|(condition, (&a, &b))| {
            finite_at("first_q", Position::Element(condition), a)?;
            finite_at("second_q", Position::Element(condition), b)?;
            Ok(Judgement {
                first,
                second,
                outcome: outcome_by_margin(a - b, margin),
            })
        })
        .collect()
}

/// All pairwise judgements of a policies x conditions matrix of success estimates
/// (`scores[policy][condition]`): for each condition and each pair `i < j`, one judgement of
/// `i` against `j` by [`judge`]'s margin rule. Ordered by condition, then `i`, then `j`.
///
/// Errors: fewer than 2 policies, an empty or ragged row, a non-finite score (named by cell),
/// or a bad `margin`.
pub fn judgements_from_scores(
    scores: &[Vec<f64>],
    margin: f64,
) -> Result<Vec<Judgement>, StatsError> {
    check_margin(margin)?;
    crate::validation::at_least("scores", scores.len(), 2)?;
    let conditions = scores[0].len();
    if conditions == 0 {
        return Err(StatsError::EmptyEntry {
            argument: "scores",
            index: 0,
            field: "",
        });
    }
    for (row, values) in scores.iter().enumerate() {
        if values.len() != conditions {
            return Err(StatsError::RaggedRow {
                argument: "scores",
                row,
                actual: values.len(),
                expected: conditions,
            });
        }
        for (column, &value) in values.iter().enumerate() {
            finite_at("scores", Position::Cell { row, column }, value)?;
        }
    }
    let mut judgements = Vec::with_capacity(conditions * scores.len() * (scores.len() - 1) / 2);
    for condition in 0..conditions {
        for i in 0..scores.len() {
            for j in i + 1..scores.len() {
                judgements.push(Judgement {
                    first: i,
                    second: j,
                    outcome: outcome_by_margin(scores[i][condition] - scores[j][condition], margin),
                });
            }
        }
    }
    Ok(judgements)
}

/// Which pairwise model a fit used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PairwiseModel {
    /// Bradley-Terry (wins and losses only).
    BradleyTerry,
    /// Bradley-Terry with Davidson's tie parameter.
    Davidson,
}

/// A maximum-likelihood fit of a pairwise model.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PairwiseFit {
    /// The model fitted.
    pub model: PairwiseModel,
    /// Log-strengths `theta_i`, centred so that they sum to 0.
    pub log_strengths: Vec<f64>,
    /// Standard errors of the log-strengths under the sum-to-zero constraint (module docs).
    pub standard_errors: Vec<f64>,
    /// Covariance of the log-strengths under the constraint (`n x n`, rows sum to 0).
    pub covariance: Vec<Vec<f64>>,
    /// Davidson only: `lambda = log(nu)`.
    pub log_tie_parameter: Option<f64>,
    /// Davidson only: the standard error of `lambda`.
    pub log_tie_parameter_standard_error: Option<f64>,
    /// The maximised log-likelihood (no combinatorial constants).
    pub log_likelihood: f64,
    /// Newton iterations used.
    pub iterations: usize,
}

/// One item of a [`PairwiseFit::ranking`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RankedItem {
    /// The item (policy) index.
    pub item: usize,
    /// 1-based rank by log-strength (equal strengths share the better rank).
    pub rank: usize,
    /// Its log-strength.
    pub log_strength: f64,
    /// Its standard error.
    pub standard_error: f64,
    /// Wald interval `theta +- z SE` of the log-strength.
    pub interval: Interval,
    /// Best rank compatible with the intervals: 1 + the number of items whose interval lies
    /// wholly above this one's.
    pub best_rank: usize,
    /// Worst rank compatible with the intervals: n - the number of items whose interval lies
    /// wholly below this one's.
    pub worst_rank: usize,
}

impl PairwiseFit {
    /// Davidson's tie parameter `nu`, if the model has one.
    pub fn tie_parameter(&self) -> Option<f64> {
        self.log_tie_parameter.map(f64::exp)
    }

    /// Model probabilities `(P(i beats j), P(j beats i), P(tie))` for items `i` and `j`
    /// (`P(tie) = 0` under plain Bradley-Terry). `None` if an index is out of range.
    pub fn probabilities(&self, i: usize, j: usize) -> Option<(f64, f64, f64)> {
        let (&s, &r) = (self.log_strengths.get(i)?, self.log_strengths.get(j)?);
        let m = self.log_tie_parameter.map(|lambda| lambda + 0.5 * (s + r));
        let top = s.max(r).max(m.unwrap_or(f64::NEG_INFINITY));
        let (es, er) = ((s - top).exp(), (r - top).exp());
        let em = m.map_or(0.0, |m| (m - top).exp());
        let z = es + er + em;
        Some((es / z, er / z, em / z))
    }

    /// The items ranked by log-strength (strongest first), each with its Wald interval at
    /// two-sided `confidence` and the range of ranks those intervals allow.
    ///
    /// Errors: `confidence` not in (0, 1).
    pub fn ranking(&self, confidence: f64) -> Result<Vec<RankedItem>, StatsError> {
        open_unit("confidence", confidence)?;
        let z = normal_critical_value(confidence);
        let n = self.log_strengths.len();
        let intervals: Vec<Interval> = (0..n)
            .map(|i| Interval {
                lower: self.log_strengths[i] - z * self.standard_errors[i],
                upper: self.log_strengths[i] + z * self.standard_errors[i],
            })
            .collect();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| {
            self.log_strengths[b]
                .total_cmp(&self.log_strengths[a])
                .then(a.cmp(&b))
        });
        Ok(order
            .iter()
            .map(|&item| {
                let theta = self.log_strengths[item];
                let rank = 1 + self.log_strengths.iter().filter(|&&t| t > theta).count();
                let own = intervals[item];
                let above = intervals.iter().filter(|o| o.lower > own.upper).count();
                let below = intervals.iter().filter(|o| o.upper < own.lower).count();
                RankedItem {
                    item,
                    rank,
                    log_strength: theta,
                    standard_error: self.standard_errors[item],
                    interval: own,
                    best_rank: 1 + above,
                    worst_rank: n - below,
                }
            })
            .collect())
    }
}

/// Fits plain Bradley-Terry by maximum likelihood (the estimate choix's `ilsr_pairwise` and
/// `opt_pairwise` compute with `alpha = 0`).
///
/// Errors: fewer than 2 items, no judgements, an item index out of range, a self-comparison, a
/// tie ([`StatsError::UnexpectedTie`]: use [`davidson`]), or data for which the estimate does
/// not exist ([`StatsError::NoMaximumLikelihood`]).
pub fn bradley_terry(n_items: usize, judgements: &[Judgement]) -> Result<PairwiseFit, StatsError> {
    if let Some(index) = judgements.iter().position(|j| j.outcome == Outcome::Tie) {
        // Index errors come first so that a malformed list is reported as such.
        tally(n_items, judgements)?;
        return Err(StatsError::UnexpectedTie {
            argument: "judgements",
            index,
        });
    }
    let pairs = tally(n_items, judgements)?;
    check_connected(n_items, &pairs)?;
    check_unbeaten(n_items, &pairs, false)?;
    fit(n_items, &pairs, PairwiseModel::BradleyTerry)
}

/// Fits Bradley-Terry with Davidson's tie model by maximum likelihood.
///
/// Errors: as [`bradley_terry`] (ties allowed), plus [`PairwiseDegeneracy::NoTies`] and
/// [`PairwiseDegeneracy::NoDecisiveOutcome`] when the tie parameter has no finite positive
/// estimate.
pub fn davidson(n_items: usize, judgements: &[Judgement]) -> Result<PairwiseFit, StatsError> {
    let pairs = tally(n_items, judgements)?;
    let ties: u64 = pairs.values().map(|c| c.ties).sum();
    let decisive: u64 = pairs.values().map(|c| c.first + c.second).sum();
    let degenerate = |reason| StatsError::NoMaximumLikelihood {
        argument: "judgements",
        reason,
    };
    if ties == 0 {
        return Err(degenerate(PairwiseDegeneracy::NoTies));
    }
    if decisive == 0 {
        return Err(degenerate(PairwiseDegeneracy::NoDecisiveOutcome));
    }
    check_connected(n_items, &pairs)?;
    check_unbeaten(n_items, &pairs, true)?;
    check_davidson_separation(n_items, &pairs)?;
    fit(n_items, &pairs, PairwiseModel::Davidson)
}

/// [`davidson`] when the judgements hold at least one tie, [`bradley_terry`] otherwise.
pub fn fit_pairwise(n_items: usize, judgements: &[Judgement]) -> Result<PairwiseFit, StatsError> {
    if judgements.iter().any(|j| j.outcome == Outcome::Tie) {
        davidson(n_items, judgements)
    } else {
        bradley_terry(n_items, judgements)
    }
}

/// Outcome counts of one unordered pair `(low, high)`, `low < high`.
#[derive(Debug, Clone, Copy, Default)]
struct PairCounts {
    /// Wins of `low` over `high`.
    first: u64,
    /// Wins of `high` over `low`.
    second: u64,
    /// Ties.
    ties: u64,
}

fn tally(
    n_items: usize,
    judgements: &[Judgement],
) -> Result<BTreeMap<(usize, usize), PairCounts>, StatsError> {
    if n_items < 2 {
        return Err(StatsError::CountBelowMinimum {
            argument: "n_items",
            value: n_items,
            minimum: 2,
        });
    }
    crate::validation::at_least("judgements", judgements.len(), 1)?;
    let mut pairs: BTreeMap<(usize, usize), PairCounts> = BTreeMap::new();
    for (index, j) in judgements.iter().enumerate() {
        for (field, value) in [("first", j.first), ("second", j.second)] {
            if value >= n_items {
                return Err(StatsError::IndexOutOfRange {
                    argument: "judgements",
                    index,
                    field,
                    value,
                    limit: n_items,
                });
            }
        }
        if j.first == j.second {
            return Err(StatsError::SelfComparison {
                argument: "judgements",
                index,
                item: j.first,
            });
        }
        let (low, high, low_first) = if j.first < j.second {
            (j.first, j.second, true)
        } else {
            (j.second, j.first, false)
        };
        let counts = pairs.entry((low, high)).or_default();
        match (j.outcome, low_first) {
            (Outcome::Tie, _) => counts.ties += 1,
            (Outcome::FirstWins, true) | (Outcome::SecondWins, false) => counts.first += 1,
            (Outcome::FirstWins, false) | (Outcome::SecondWins, true) => counts.second += 1,
        }
    }
    Ok(pairs)
}

/// Items reachable from `start` along `arcs` (adjacency lists).
fn reachable(arcs: &[Vec<usize>], start: usize) -> Vec<bool> {
    let mut seen = vec![false; arcs.len()];
    seen[start] = true;
    let mut stack = vec![start];
    while let Some(node) = stack.pop() {
        for &next in &arcs[node] {
            if !seen[next] {
                seen[next] = true;
                stack.push(next);
            }
        }
    }
    seen
}

fn check_connected(
    n_items: usize,
    pairs: &BTreeMap<(usize, usize), PairCounts>,
) -> Result<(), StatsError> {
    let mut arcs = vec![Vec::new(); n_items];
    for &(i, j) in pairs.keys() {
        arcs[i].push(j);
        arcs[j].push(i);
    }
    let seen = reachable(&arcs, 0);
    let items: Vec<usize> = (0..n_items).filter(|&i| !seen[i]).collect();
    if items.is_empty() {
        Ok(())
    } else {
        Err(StatsError::NoMaximumLikelihood {
            argument: "judgements",
            reason: PairwiseDegeneracy::Disconnected { items },
        })
    }
}

/// Fails when a proper subset of items never loses to (and, with `ties_bind`, never ties with)
/// an item outside it: a sink component of the loser -> winner graph (tie arcs both ways).
fn check_unbeaten(
    n_items: usize,
    pairs: &BTreeMap<(usize, usize), PairCounts>,
    ties_bind: bool,
) -> Result<(), StatsError> {
    let mut arcs = vec![Vec::new(); n_items];
    for (&(low, high), c) in pairs {
        if c.first > 0 || (ties_bind && c.ties > 0) {
            arcs[high].push(low);
        }
        if c.second > 0 || (ties_bind && c.ties > 0) {
            arcs[low].push(high);
        }
    }
    let reach: Vec<Vec<bool>> = (0..n_items).map(|i| reachable(&arcs, i)).collect();
    for (i, from_i) in reach.iter().enumerate() {
        if from_i.iter().all(|&r| r) {
            continue;
        }
        // i's component is a sink when everything i reaches reaches i back.
        if (0..n_items).all(|j| !from_i[j] || reach[j][i]) {
            let items = (0..n_items).filter(|&j| from_i[j]).collect();
            return Err(StatsError::NoMaximumLikelihood {
                argument: "judgements",
                reason: PairwiseDegeneracy::Unbeaten { items },
            });
        }
    }
    Ok(())
}

/// Davidson's remaining recession direction: potentials `d` with `d_w - d_l >= 1` for every
/// win and `|d_i - d_j| <= 1` for every tie (then `theta = t d`, `lambda = t / 2` never lowers
/// the likelihood as `t` grows). Feasible exactly when the constraint graph has no negative
/// cycle (Bellman-Ford from a virtual source at distance 0 to every item).
fn check_davidson_separation(
    n_items: usize,
    pairs: &BTreeMap<(usize, usize), PairCounts>,
) -> Result<(), StatsError> {
    // Constraint d_v - d_u <= c is the arc u -> v of weight c.
    let mut arcs: Vec<(usize, usize, i64)> = Vec::new();
    for (&(low, high), c) in pairs {
        if c.first > 0 {
            arcs.push((low, high, -1)); // low beat high: d_high - d_low <= -1
        }
        if c.second > 0 {
            arcs.push((high, low, -1));
        }
        if c.ties > 0 {
            arcs.push((low, high, 1));
            arcs.push((high, low, 1));
        }
    }
    let mut distance = vec![0_i64; n_items];
    for _ in 0..n_items {
        let mut changed = false;
        for &(u, v, w) in &arcs {
            if distance[u] + w < distance[v] {
                distance[v] = distance[u] + w;
                changed = true;
            }
        }
        if !changed {
            // Feasible: the items at the top potential never lose to anyone.
            let top = distance.iter().copied().max().unwrap_or(0);
            let items = (0..n_items).filter(|&i| distance[i] == top).collect();
            return Err(StatsError::NoMaximumLikelihood {
                argument: "judgements",
                reason: PairwiseDegeneracy::Unbeaten { items },
            });
        }
    }
    // Still relaxing after n rounds over n + 1 nodes: a negative cycle, so no such ordering.
    Ok(())
}

/// Log-likelihood, gradient and observed information at `x = (theta, [lambda])`.
struct Evaluation {
    log_likelihood: f64,
    gradient: Vec<f64>,
    information: Vec<Vec<f64>>,
}

fn log_likelihood(x: &[f64], pairs: &BTreeMap<(usize, usize), PairCounts>, n: usize) -> f64 {
    evaluate(x, pairs, n, false).log_likelihood
}

fn evaluate(
    x: &[f64],
    pairs: &BTreeMap<(usize, usize), PairCounts>,
    n: usize,
    derivatives: bool,
) -> Evaluation {
    let p = x.len();
    let davidson = p == n + 1;
    let mut out = Evaluation {
        log_likelihood: 0.0,
        gradient: vec![0.0; if derivatives { p } else { 0 }],
        information: vec![
            vec![0.0; if derivatives { p } else { 0 }];
            if derivatives { p } else { 0 }
        ],
    };
    for (&(i, j), c) in pairs {
        // Outcome logits: i wins (theta_i), j wins (theta_j), tie (lambda + (theta_i+theta_j)/2).
        let logits = [
            x[i],
            x[j],
            if davidson {
                x[n] + 0.5 * (x[i] + x[j])
            } else {
                f64::NEG_INFINITY
            },
        ];
        let counts = [c.first as f64, c.second as f64, c.ties as f64];
        let total = counts.iter().sum::<f64>();
        let top = logits[0].max(logits[1]).max(logits[2]);
        let weights = logits.map(|l| (l - top).exp());
        let z: f64 = weights.iter().sum();
        let log_z = top + z.ln();
        let probability = weights.map(|w| w / z);
        for k in 0..3 {
            if counts[k] > 0.0 {
                out.log_likelihood += counts[k] * (logits[k] - log_z);
            }
        }
        if !derivatives {
            continue;
        }
        // Parameter indices and the Jacobian d logit_k / d param (rows k, columns i, j, lambda).
        let index = [i, j, n];
        let jacobian = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 1.0]];
        let outcomes = if davidson { 3 } else { 2 };
        let params = if davidson { 3 } else { 2 };
        let g_logit: Vec<f64> = (0..outcomes)
            .map(|k| counts[k] - total * probability[k])
            .collect();
        // Information in logits: total (diag P - P P^T).
        let w_logit = |a: usize, b: usize| {
            let diagonal = if a == b { probability[a] } else { 0.0 };
            total * (diagonal - probability[a] * probability[b])
        };
        for a in 0..params {
            let g: f64 = (0..outcomes).map(|k| jacobian[k][a] * g_logit[k]).sum();
            out.gradient[index[a]] += g;
            for b in 0..params {
                let mut h = 0.0;
                for k in 0..outcomes {
                    for l in 0..outcomes {
                        h += jacobian[k][a] * w_logit(k, l) * jacobian[l][b];
                    }
                }
                out.information[index[a]][index[b]] += h;
            }
        }
    }
    out
}

/// `(I + u u^T)` with `u` = 1 on the log-strengths and 0 on lambda.
fn regularised(information: &[Vec<f64>], n: usize) -> Vec<Vec<f64>> {
    let mut m = information.to_vec();
    for row in m.iter_mut().take(n) {
        for value in row.iter_mut().take(n) {
            *value += 1.0;
        }
    }
    m
}

fn fit(
    n: usize,
    pairs: &BTreeMap<(usize, usize), PairCounts>,
    model: PairwiseModel,
) -> Result<PairwiseFit, StatsError> {
    let p = if model == PairwiseModel::Davidson {
        n + 1
    } else {
        n
    };
    let mut x = vec![0.0; p];
    let not_converged = StatsError::NotConverged {
        argument: "judgements",
        iterations: MAX_ITERATIONS,
    };
    let mut iterations = 0;
    loop {
        if iterations == MAX_ITERATIONS {
            return Err(not_converged);
        }
        iterations += 1;
        let eval = evaluate(&x, pairs, n, true);
        let factor =
            Cholesky::new(regularised(&eval.information, n)).ok_or(not_converged.clone())?;
        // The gradient is orthogonal to u, so this is I^+ g: the Newton step inside sum theta = 0.
        let step = factor.solve(&eval.gradient);
        let decrement: f64 = step.iter().zip(&eval.gradient).map(|(s, g)| s * g).sum();
        let mut t = 1.0;
        let mut candidate;
        loop {
            candidate = x
                .iter()
                .zip(&step)
                .map(|(a, s)| a + t * s)
                .collect::<Vec<_>>();
            let value = log_likelihood(&candidate, pairs, n);
            let slack = 1e-12 * (1.0 + eval.log_likelihood.abs());
            if value >= eval.log_likelihood + 1e-4 * t * decrement - slack || t < 1e-10 {
                break;
            }
            t *= 0.5;
        }
        let mean = candidate[..n].iter().sum::<f64>() / n as f64;
        for value in &mut candidate[..n] {
            *value -= mean;
        }
        let largest = step.iter().fold(0.0_f64, |m, s| m.max((t * s).abs()));
        x = candidate;
        if !x.iter().all(|v| v.is_finite()) {
            return Err(not_converged);
        }
        if largest < STEP_TOLERANCE || decrement.abs() < 1e-24 {
            break;
        }
    }
    let eval = evaluate(&x, pairs, n, true);
    let factor = Cholesky::new(regularised(&eval.information, n)).ok_or(not_converged)?;
    let mut covariance = factor.inverse();
    let correction = 1.0 / (n as f64 * n as f64);
    for row in covariance.iter_mut().take(n) {
        for value in row.iter_mut().take(n) {
            *value -= correction;
        }
    }
    let standard_errors = (0..n).map(|i| covariance[i][i].max(0.0).sqrt()).collect();
    let (log_tie_parameter, log_tie_parameter_standard_error) = if p == n + 1 {
        (Some(x[n]), Some(covariance[n][n].max(0.0).sqrt()))
    } else {
        (None, None)
    };
    Ok(PairwiseFit {
        model,
        log_strengths: x[..n].to_vec(),
        standard_errors,
        covariance: covariance
            .iter()
            .take(n)
            .map(|row| row[..n].to_vec())
            .collect(),
        log_tie_parameter,
        log_tie_parameter_standard_error,
        log_likelihood: eval.log_likelihood,
        iterations,
    })
}

/// Cholesky factor `L` of a symmetric positive-definite matrix (`A = L L^T`).
struct Cholesky {
    lower: Vec<Vec<f64>>,
}

impl Cholesky {
    /// `None` when `a` is not (numerically) positive definite.
    fn new(a: Vec<Vec<f64>>) -> Option<Self> {
        let n = a.len();
        let mut lower = vec![vec![0.0; n]; n];
        for i in 0..n {
            for j in 0..=i {
                let sum: f64 = (0..j).map(|k| lower[i][k] * lower[j][k]).sum();
                if i == j {
                    let d = a[i][i] - sum;
                    if d.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                        return None;
                    }
                    lower[i][i] = d.sqrt();
                } else {
                    lower[i][j] = (a[i][j] - sum) / lower[j][j];
                }
            }
        }
        Some(Self { lower })
    }

    fn solve(&self, b: &[f64]) -> Vec<f64> {
        let n = b.len();
        let l = &self.lower;
        let mut y = vec![0.0; n];
        for i in 0..n {
            let sum: f64 = (0..i).map(|k| l[i][k] * y[k]).sum();
            y[i] = (b[i] - sum) / l[i][i];
        }
        let mut x = vec![0.0; n];
        for i in (0..n).rev() {
            let sum: f64 = (i + 1..n).map(|k| l[k][i] * x[k]).sum();
            x[i] = (y[i] - sum) / l[i][i];
        }
        x
    }

    fn inverse(&self) -> Vec<Vec<f64>> {
        let n = self.lower.len();
        let columns: Vec<Vec<f64>> = (0..n)
            .map(|c| {
                let mut unit = vec![0.0; n];
                unit[c] = 1.0;
                self.solve(&unit)
            })
            .collect();
        // Symmetric: row r of the inverse is column r.
        (0..n)
            .map(|r| {
                (0..n)
                    .map(|c| 0.5 * (columns[c][r] + columns[r][c]))
                    .collect()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_items_closed_form() {
        // 0 beats 1 three times, 1 beats 0 once: theta_0 - theta_1 = ln 3, centred +-ln(3)/2.
        // Information: 4 p (1 - p) with p = 3/4, i.e. 0.75 per Laplacian entry; under
        // sum theta = 0, Var(theta_0) = 1 / (4 * 0.75) = 1/3, SE = 0.57735.
        let j = [
            Judgement::win(0, 1),
            Judgement::win(0, 1),
            Judgement::win(0, 1),
            Judgement::win(1, 0),
        ];
        let fit = bradley_terry(2, &j).unwrap();
        let half = 3.0_f64.ln() / 2.0;
        assert!((fit.log_strengths[0] - half).abs() < 1e-12);
        assert!((fit.log_strengths[1] + half).abs() < 1e-12);
        assert!((fit.standard_errors[0] - (1.0_f64 / 3.0).sqrt()).abs() < 1e-12);
        // log L = 3 ln(3/4) + ln(1/4).
        let ll = 3.0 * 0.75_f64.ln() + 0.25_f64.ln();
        assert!((fit.log_likelihood - ll).abs() < 1e-12);
        let (win, loss, tie) = fit.probabilities(0, 1).unwrap();
        assert!((win - 0.75).abs() < 1e-12 && (loss - 0.25).abs() < 1e-12 && tie == 0.0);
    }

    #[test]
    fn davidson_two_items_closed_form() {
        // Symmetric data (1 win each way, 2 ties): theta = 0 and the tie share is
        // nu / (2 + nu) = 2/4, so nu = 2.
        let j = [
            Judgement::win(0, 1),
            Judgement::win(1, 0),
            Judgement::tie(0, 1),
            Judgement::tie(1, 0),
        ];
        let fit = davidson(2, &j).unwrap();
        assert!(fit.log_strengths.iter().all(|t| t.abs() < 1e-12));
        assert!((fit.tie_parameter().unwrap() - 2.0).abs() < 1e-10);
    }

    #[test]
    fn cholesky_inverse_is_exact_on_a_small_matrix() {
        let chol = Cholesky::new(vec![vec![4.0, 2.0], vec![2.0, 3.0]]).unwrap();
        // inverse = 1/8 [[3, -2], [-2, 4]]
        let inv = chol.inverse();
        assert!((inv[0][0] - 0.375).abs() < 1e-15);
        assert!((inv[0][1] + 0.25).abs() < 1e-15);
        assert!((inv[1][1] - 0.5).abs() < 1e-15);
        assert!(Cholesky::new(vec![vec![0.0]]).is_none());
    }
}
