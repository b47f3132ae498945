//! Conversions between proto messages and engine types. Each proto message is destructured
//! exhaustively (`let v1::X { a, b } = x;`), so adding a field to the API fails to compile here
//! until the conversion decides what to do with it.

use pelican_engine::ValidationError;
use pelican_engine::ranking::{
    BootstrapInput, PolicyInput, PolicyRank, RankingReport, ValidRankPolicies,
};
use pelican_proto::v1;
use pelican_stats::{Correlation, Interval, MetricInterval, RankingIntervals, RankingMetrics};

/// `RankPoliciesRequest` -> the engine's validated request.
pub fn rank_request(
    request: v1::RankPoliciesRequest,
) -> Result<ValidRankPolicies, ValidationError> {
    let v1::RankPoliciesRequest {
        policies,
        bootstrap,
    } = request;
    let policies = policies
        .into_iter()
        .map(|p| {
            let v1::PolicyOutcomes {
                name,
                estimated_success_rate,
                reference_success_rate,
                estimated_outcomes,
                reference_outcomes,
            } = p;
            PolicyInput {
                name,
                estimated_success_rate,
                reference_success_rate,
                estimated_outcomes,
                reference_outcomes,
            }
        })
        .collect();
    let bootstrap = bootstrap.map(|b| {
        let v1::BootstrapOptions {
            resamples,
            confidence,
            seed,
        } = b;
        BootstrapInput {
            resamples,
            confidence,
            seed,
        }
    });
    ValidRankPolicies::new(policies, bootstrap)
}

/// The engine's ranking report -> `RankPoliciesResponse`.
pub fn rank_response(report: RankingReport) -> v1::RankPoliciesResponse {
    let RankingReport {
        metrics,
        intervals,
        bootstrap,
        policies,
    } = report;
    let mut metrics = ranking_metrics(metrics);
    metrics.intervals =
        intervals.map(|i| ranking_intervals(i, bootstrap.resamples, bootstrap.confidence));
    v1::RankPoliciesResponse {
        metrics: Some(metrics),
        policies: policies.into_iter().map(policy_ranking).collect(),
    }
}

pub fn ranking_metrics(metrics: RankingMetrics) -> v1::RankingMetrics {
    let RankingMetrics {
        pearson,
        spearman,
        kendall,
        mmrv,
        mae_pp,
    } = metrics;
    v1::RankingMetrics {
        pearson: pearson.map(correlation),
        spearman: spearman.map(correlation),
        kendall: kendall.map(correlation),
        mmrv,
        mae_pp,
        intervals: None,
    }
}

fn correlation(c: Correlation) -> v1::Correlation {
    let Correlation { value, p_value } = c;
    v1::Correlation { value, p_value }
}

pub fn interval(i: Interval) -> v1::Interval {
    let Interval { lower, upper } = i;
    v1::Interval { lower, upper }
}

fn metric_interval(m: MetricInterval) -> v1::MetricInterval {
    let MetricInterval {
        interval: value,
        defined_resamples,
    } = m;
    v1::MetricInterval {
        interval: value.map(interval),
        defined_resamples: defined_resamples as u32,
    }
}

fn ranking_intervals(
    i: RankingIntervals,
    resamples: usize,
    confidence: f64,
) -> v1::RankingIntervals {
    let RankingIntervals {
        pearson,
        spearman,
        kendall,
        mmrv,
        mae_pp,
    } = i;
    v1::RankingIntervals {
        pearson: Some(metric_interval(pearson)),
        spearman: Some(metric_interval(spearman)),
        kendall: Some(metric_interval(kendall)),
        mmrv: Some(metric_interval(mmrv)),
        mae_pp: Some(metric_interval(mae_pp)),
        resamples: resamples as u32,
        confidence,
    }
}

fn policy_ranking(p: PolicyRank) -> v1::PolicyRanking {
    let PolicyRank {
        name,
        estimated_success_rate,
        reference_success_rate,
        estimated_rank,
        reference_rank,
        estimated_wilson,
    } = p;
    v1::PolicyRanking {
        name,
        estimated_success_rate,
        reference_success_rate,
        estimated_rank,
        reference_rank,
        estimated_wilson: estimated_wilson.map(interval),
    }
}
