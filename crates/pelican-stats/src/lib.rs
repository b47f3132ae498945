//! Statistics behind Pelican-Sim's evaluation reports (report Sec. 4.5-4.7, docs/ARCHITECTURE.md
//! "Ranking metrics" and "Selection metrics") and the reward arithmetic of policy improvement
//! (report Sec. 4.8; docs/ARCHITECTURE.md "Reward, GRPO and Bradley-Terry").
//!
//! Every statistic is checked against an independent reference (scipy, scikit-learn,
//! statsmodels, scikit-image, a Python port of SimplerEnv's MMRV, choix) through committed
//! fixtures written by `tools/fixtures/stats/gen_stats_fixtures.py` and `gen_bt_fixtures.py`.
//!
//! Undefined results (constant input, one class only) are `None`, never 0 or NaN. Invalid
//! input (length mismatch, NaN/Inf, a rate outside [0, 1], fewer than 2 policies) is a
//! [`StatsError`] naming the argument, the position and the limit.
//!
//! Module map:
//! * [`error`] — [`StatsError`] and [`Position`].
//! * `validation` — shared input checks (lengths, finiteness, rates).
//! * `ranks` — average ranks and tie groups.
//! * [`correlation`] — Pearson's r and Spearman's rho with scipy's p-values.
//! * [`kendall`] — Kendall's tau-b with scipy's exact / asymptotic p-value.
//! * [`mod@mmrv`] — SimplerEnv's MMRV and MAE in percentage points.
//! * [`ranking`] — the [`RankingMetrics`] bundle.
//! * [`intervals`] — [`Interval`] and the Wilson score interval.
//! * [`bootstrap`] — paired (condition-resampling) bootstrap intervals of every ranking
//!   metric.
//! * [`mod@calibration`] — accuracy, balanced accuracy, F1, AUROC, ECE, best threshold.
//! * [`selection`] — Best-of-N selection metrics.
//! * [`image_quality`] — PSNR and SSIM as scikit-image computes them.
//! * [`reward`] — the dense reward, the group filter and advantages, and the clipped GRPO
//!   objective of policy improvement (report Sec. 4.8).
//! * [`pairwise`] — Bradley-Terry and Davidson-tie rankings from pairwise judgements
//!   (maximum likelihood, Hessian standard errors under sum(theta) = 0, existence checks),
//!   and judgements from two policies' evaluator scores q by a margin (issue 18).

pub mod bootstrap;
pub mod calibration;
pub mod correlation;
pub mod error;
pub mod image_quality;
pub mod intervals;
pub mod kendall;
pub mod mmrv;
pub mod pairwise;
pub mod ranking;
mod ranks;
pub mod reward;
pub mod selection;
mod validation;

pub use bootstrap::{
    BootstrapConfig, MetricInterval, RankingIntervals, ReferenceOutcomes, paired_bootstrap,
    paired_difference_interval,
};
pub use calibration::{CalibrationReport, ReliabilityBin, calibration, reliability_bins};
pub use correlation::{Correlation, pearson, spearman};
pub use error::{PairwiseDegeneracy, Position, StatsError};
pub use image_quality::{ImageRef, psnr, psnr_rgb8, ssim, ssim_rgb8};
pub use intervals::{Interval, wilson_interval};
pub use kendall::kendall_tau_b;
pub use mmrv::{mae_pp, mmrv};
pub use pairwise::{
    DEFAULT_TIE_MARGIN, Judgement, Outcome, PairwiseFit, PairwiseModel, RankedItem, bradley_terry,
    davidson, fit_pairwise, judge, judge_policies, judgements_from_scores,
};
pub use ranking::{RankingMetrics, ranking_metrics};
pub use reward::{
    ClipRange, ClippedObjective, GroupAssessment, GroupConfig, ResampleReason, RewardConfig,
    RolloutScores, advantages, assess_group, clipped_objective, dense_return,
};
pub use selection::{SelectionMetrics, SelectionTrial, selection_metrics};
