"""RankPolicies through the client against the real server, checked against scipy and against
the SimplerEnv MMRV definition written out here independently of the server's code."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from pelican_client import Bootstrap, Correlation, InvalidArgument

REL = 1e-9


def mmrv(estimated, reference) -> float:
    """SimplerEnv: (1/K) sum_i max_j |r_i - r_j| * 1[(s_i > s_j) != (r_i > r_j)]."""
    s, r = np.asarray(estimated), np.asarray(reference)
    worst = []
    for i in range(len(s)):
        worst.append(
            max(abs(r[i] - r[j]) * float((s[i] > s[j]) != (r[i] > r[j])) for j in range(len(s)))
        )
    return float(np.mean(worst))


def wilson(successes: int, n: int, confidence: float) -> tuple[float, float]:
    z = stats.norm.ppf(1 - (1 - confidence) / 2)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return centre - half, centre + half


def assert_correlation(got: Correlation | None, value: float, p_value: float) -> None:
    assert got is not None
    assert got.value == pytest.approx(value, rel=REL, abs=1e-12)
    assert got.p_value == pytest.approx(p_value, rel=1e-7, abs=1e-12)


@pytest.mark.parametrize(
    "estimated, reference",
    [
        # Ties in both vectors: average ranks, tau-b, asymptotic Kendall p-value.
        ([0.1, 0.35, 0.35, 0.8, 0.62, 0.5], [0.05, 0.3, 0.45, 0.7, 0.72, 0.3]),
        # No ties, small K: exact Kendall p-value.
        (
            [0.91, 0.12, 0.55, 0.33, 0.78, 0.04, 0.66, 0.25],
            [0.8, 0.2, 0.4, 0.45, 0.9, 0.1, 0.5, 0.15],
        ),
    ],
)
def test_rates_match_scipy(client, estimated, reference):
    names = [f"ckpt-{i}" for i in range(len(estimated))]
    result = client.rank_policies(np.array(estimated), np.array(reference), names=names)

    pearson = stats.pearsonr(estimated, reference)
    spearman = stats.spearmanr(estimated, reference)
    kendall = stats.kendalltau(estimated, reference)
    assert_correlation(result.pearson, pearson.statistic, pearson.pvalue)
    assert_correlation(result.spearman, spearman.statistic, spearman.pvalue)
    assert_correlation(result.kendall, kendall.statistic, kendall.pvalue)
    assert result.mmrv == pytest.approx(mmrv(estimated, reference), rel=REL, abs=1e-15)
    mae_pp = 100 * np.mean(np.abs(np.array(estimated) - np.array(reference)))
    assert result.mae_pp == pytest.approx(mae_pp, rel=REL)
    assert result.intervals is None

    est_ranks = stats.rankdata(-np.array(estimated), method="average")
    ref_ranks = stats.rankdata(-np.array(reference), method="average")
    assert [p.name for p in result.policies] == names
    for i, row in enumerate(result.policies):
        assert row.estimated_success_rate == estimated[i]
        assert row.reference_success_rate == reference[i]
        assert row.estimated_rank == est_ranks[i]
        assert row.reference_rank == ref_ranks[i]
        assert row.estimated_wilson is None


def test_constant_estimate_gives_undefined_correlations(client):
    estimated = [0.5, 0.5, 0.5, 0.5]
    reference = [0.2, 0.4, 0.8, 0.6]
    result = client.rank_policies(estimated, reference)
    assert result.pearson is None
    assert result.spearman is None
    assert result.kendall is None
    # MMRV and MAE stay defined: every pair with r_i > r_j is a violation.
    assert result.mmrv == pytest.approx(mmrv(estimated, reference), rel=REL)
    assert result.mmrv == pytest.approx((0 + 0.2 + 0.6 + 0.4) / 4, rel=REL)
    assert result.mae_pp == pytest.approx(100 * (0.3 + 0.1 + 0.3 + 0.1) / 4, rel=REL)
    assert all(p.estimated_rank == 2.5 for p in result.policies)


def outcome_matrix(seed: int, rates: list[float], conditions: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.random((len(rates), conditions)) < np.array(rates)[:, None]).astype(np.float64)


def test_per_condition_outcomes_bootstrap_and_wilson(client):
    est = outcome_matrix(1, [0.2, 0.45, 0.6, 0.85], 40)
    ref = outcome_matrix(2, [0.25, 0.4, 0.7, 0.9], 40)
    options = Bootstrap(resamples=400, confidence=0.9, seed=11)
    result = client.rank_policies(
        None, None, estimated_outcomes=est, reference_outcomes=ref, bootstrap=options
    )

    est_rates, ref_rates = est.mean(axis=1), ref.mean(axis=1)
    spearman = stats.spearmanr(est_rates, ref_rates)
    assert_correlation(result.spearman, spearman.statistic, spearman.pvalue)
    assert result.mmrv == pytest.approx(mmrv(est_rates, ref_rates), rel=REL, abs=1e-15)
    for i, row in enumerate(result.policies):
        assert row.estimated_success_rate == pytest.approx(est_rates[i], rel=REL)
        assert row.reference_success_rate == pytest.approx(ref_rates[i], rel=REL)
        lower, upper = wilson(int(est[i].sum()), est.shape[1], 0.9)
        assert row.estimated_wilson is not None
        assert row.estimated_wilson.lower == pytest.approx(lower, rel=1e-9)
        assert row.estimated_wilson.upper == pytest.approx(upper, rel=1e-9)

    intervals = result.intervals
    assert intervals is not None
    assert intervals.resamples == 400
    assert intervals.confidence == 0.9
    for name in ("mmrv", "mae_pp"):
        metric = getattr(intervals, name)
        assert metric is not None and metric.defined_resamples == 400
        assert metric.interval.lower <= metric.interval.upper
    assert 0.0 <= intervals.mmrv.interval.lower
    assert intervals.mae_pp.interval.lower <= result.mae_pp <= intervals.mae_pp.interval.upper
    spearman_interval = intervals.spearman
    assert spearman_interval is not None and 0 < spearman_interval.defined_resamples <= 400
    assert -1.0 <= spearman_interval.interval.lower <= spearman_interval.interval.upper <= 1.0

    again = client.rank_policies(
        None, None, estimated_outcomes=est, reference_outcomes=ref, bootstrap=options
    )
    assert again.intervals == intervals
    reseeded = client.rank_policies(
        None,
        None,
        estimated_outcomes=est,
        reference_outcomes=ref,
        bootstrap=Bootstrap(resamples=400, confidence=0.9, seed=12),
    )
    assert reseeded.intervals != intervals


def test_graded_outcomes_have_no_wilson_interval(client):
    est = np.array([[0.0, 0.5, 1.0], [1.0, 1.0, 0.5], [0.0, 0.0, 0.5]])
    result = client.rank_policies(None, [0.3, 0.9, 0.1], estimated_outcomes=est)
    assert [p.estimated_wilson for p in result.policies] == [None, None, None]
    assert [p.estimated_success_rate for p in result.policies] == pytest.approx(est.mean(axis=1))
    assert result.intervals is not None and result.intervals.resamples == 2000  # server default


@pytest.mark.parametrize(
    "kwargs, field, detail",
    [
        (
            dict(estimated=[0.1, 1.5, 0.3], reference=[0.2, 0.3, 0.4]),
            "policies[1].estimated_success_rate",
            "[0, 1]",
        ),
        (
            dict(estimated=[0.1, 0.2], reference=[0.2, -0.1]),
            "policies[1].reference_success_rate",
            "[0, 1]",
        ),
        (dict(estimated=[0.1], reference=[0.2]), "policies", "2"),
        (
            dict(estimated=[0.1, 0.2], reference=[0.2, 0.3], names=["a", "a"]),
            "policies[1].name",
            "unique",
        ),
        (
            dict(estimated=[0.1, 0.2], reference=[0.2, 0.3], bootstrap=Bootstrap(confidence=1.5)),
            "bootstrap.confidence",
            "(0, 1)",
        ),
        (
            dict(estimated=None, reference=[0.2, 0.3], estimated_outcomes=[[1.0, 0.0], [1.0, 2.0]]),
            "policies[1].estimated_outcomes[1]",
            "[0, 1]",
        ),
        (
            dict(
                estimated=None,
                reference=[0.2, 0.3],
                estimated_outcomes=[[1.0, 0.0], [1.0, 1.0]],
                bootstrap=Bootstrap(resamples=200_000),
            ),
            "bootstrap.resamples",
            "100000",
        ),
    ],
)
def test_invalid_argument_names_the_field(client, kwargs, field, detail):
    with pytest.raises(InvalidArgument) as caught:
        client.rank_policies(**kwargs)
    error = caught.value
    assert error.code.name == "INVALID_ARGUMENT"
    assert f"`{field}`" in error.message, error.message
    assert detail in error.message, error.message
    assert error.method == "pelican.v1.Evaluation/RankPolicies"
