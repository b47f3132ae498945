//! The dense reward and the GRPO group arithmetic of policy improvement in imagination
//! (report Sec. 4.8, "VLM-based dense reward" and "GRPO policy optimization"; issue 18, item 2;
//! docs/ARCHITECTURE.md, "Reward, GRPO and Bradley-Terry").
//!
//! * [`dense_return`] — report Eq. (policy_improvement_reward):
//!   `R_k = sum_{j=1..J} gamma^(j-1) a_j (p_j - p_(j-1)) + beta a_J q`, `p_0 = 0`, from the
//!   evaluator's progress `p_j` and visual validity `a_j` of the `J` successive prefixes of a
//!   rollout and its terminal success confidence `q`.
//! * [`assess_group`] — the report's filtering: rollouts below a terminal-validity threshold
//!   (`a_J < validity_threshold`) are excluded, and a group with too few valid rollouts or a
//!   negligible return spread is flagged for resampling; otherwise each valid rollout gets its
//!   advantage.
//! * [`advantages`] — report Eq. (policy_improvement_advantage):
//!   `A_k = (R_k - mu_R) / (sigma_R + eps)`, `mu_R = (1/K) sum_k R_k`. The report calls
//!   `sigma_R` "the within-group standard deviation" without a divisor; this module uses the
//!   population form `sqrt((1/K) sum (R_k - mu_R)^2)`, matching the report's `1/K` mean.
//! * [`clipped_objective`] — report Eq. (policy_improvement_grpo):
//!   `J = 1/(K H) sum_k sum_h min(rho A_k, clip(rho, 1 - eps_low, 1 + eps_high) A_k)`, with
//!   `rho = pi_new / pi_old` of one action chunk (taken as `exp` of the log-ratio), every chunk
//!   of trajectory `k` sharing its advantage. The value and its gradient with respect to each
//!   log-ratio are returned; the candle version used for training lives in `pelican-train`.
//!
//! **Defaults.** The report gives no values for `gamma`, `beta`, the validity threshold, the
//! resampling limits, `eps` or the clip margins (its Sec. 4.8 lists them as still to report),
//! so every default below is the project's choice and says where it comes from.

use crate::error::{Position, StatsError};
use crate::validation::{finite_at, unit_interval, unit_interval_at};

/// Default progress discount `gamma`: 1, undiscounted, so with full validity the progress terms
/// telescope to the final progress `p_J` (project choice; report Sec. 4.8 gives no value).
pub const DEFAULT_GAMMA: f64 = 1.0;
/// Default terminal-bonus weight `beta`: 1, a sure success worth as much as full progress
/// (project choice; report Sec. 4.8 gives no value).
pub const DEFAULT_BETA: f64 = 1.0;
/// Default terminal-validity threshold on `a_J`: 0.5, the midpoint of the validity score
/// (project choice; report Sec. 4.8 gives no value).
pub const DEFAULT_VALIDITY_THRESHOLD: f64 = 0.5;
/// Default smallest number of valid rollouts in a usable group: 2, the fewest with a spread
/// (project choice; report Sec. 4.8 gives no value).
pub const DEFAULT_MIN_VALID: usize = 2;
/// Default return spread below which a group is "negligible variance" and resampled:
/// `sigma_R < 1e-6` (project choice; report Sec. 4.8 gives no value).
pub const DEFAULT_MIN_RETURN_STD: f64 = 1e-6;
/// Default `eps` of the advantage denominator: 1e-4, the constant of Hugging Face TRL's
/// GRPO trainer (project choice; report Sec. 4.8 only asks for `eps > 0`). TRL divides by the
/// sample standard deviation; this module uses the population one (module docs).
pub const DEFAULT_ADVANTAGE_EPS: f64 = 1e-4;
/// Default lower clip margin `eps_low`: 0.2, PPO's and DeepSeekMath GRPO's clip (the report
/// cites shao2024deepseekmath for GRPO; Sec. 4.8 gives no value).
pub const DEFAULT_EPS_LOW: f64 = 0.2;
/// Default upper clip margin `eps_high`: 0.28, DAPO's "clip-higher" value for an asymmetric
/// clip (project choice; report Sec. 4.8 names the two margins but gives no values).
pub const DEFAULT_EPS_HIGH: f64 = 0.28;

/// The reward's weights (report Sec. 4.8, Eq. policy_improvement_reward).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RewardConfig {
    /// Discount `gamma` of the progress increments, in [0, 1].
    pub gamma: f64,
    /// Weight `beta >= 0` of the terminal success bonus `a_J q`.
    pub beta: f64,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            gamma: DEFAULT_GAMMA,
            beta: DEFAULT_BETA,
        }
    }
}

/// The report's group filtering and advantage normalisation (Sec. 4.8).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GroupConfig {
    /// Rollouts whose terminal validity `a_J` is below this are excluded; in [0, 1].
    pub validity_threshold: f64,
    /// Fewer valid rollouts than this flags the group for resampling; at least 2.
    pub min_valid: usize,
    /// A return standard deviation below this flags the group for resampling; `>= 0`.
    pub min_return_std: f64,
    /// `eps > 0` of the advantage denominator `sigma_R + eps`.
    pub advantage_eps: f64,
}

impl Default for GroupConfig {
    fn default() -> Self {
        Self {
            validity_threshold: DEFAULT_VALIDITY_THRESHOLD,
            min_valid: DEFAULT_MIN_VALID,
            min_return_std: DEFAULT_MIN_RETURN_STD,
            advantage_eps: DEFAULT_ADVANTAGE_EPS,
        }
    }
}

/// The clip range `[1 - eps_low, 1 + eps_high]` of the probability ratio (Sec. 4.8).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ClipRange {
    /// Lower margin, in (0, 1).
    pub eps_low: f64,
    /// Upper margin, `> 0`.
    pub eps_high: f64,
}

impl Default for ClipRange {
    fn default() -> Self {
        Self {
            eps_low: DEFAULT_EPS_LOW,
            eps_high: DEFAULT_EPS_HIGH,
        }
    }
}

impl ClipRange {
    /// Fails unless `0 < eps_low < 1` and `0 < eps_high` (both finite).
    pub fn validate(&self) -> Result<(), StatsError> {
        open_interval("eps_low", self.eps_low, 0.0, 1.0)?;
        open_interval("eps_high", self.eps_high, 0.0, f64::INFINITY)
    }

    /// `clip(ratio, 1 - eps_low, 1 + eps_high)`.
    pub fn clip(&self, ratio: f64) -> f64 {
        ratio.clamp(1.0 - self.eps_low, 1.0 + self.eps_high)
    }
}

/// What the evaluator said about one rollout: per prefix `j = 1..J` the progress `p_j` and the
/// visual validity `a_j`, and the terminal success confidence `q` of the whole rollout.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RolloutScores {
    /// `p_1 .. p_J`, each in [0, 1].
    pub progress: Vec<f64>,
    /// `a_1 .. a_J`, each in [0, 1].
    pub validity: Vec<f64>,
    /// `q`, in [0, 1].
    pub success: f64,
}

/// The dense return `R = sum_j gamma^(j-1) a_j (p_j - p_(j-1)) + beta a_J q` with `p_0 = 0`
/// (report Sec. 4.8, Eq. policy_improvement_reward).
///
/// Errors: no prefix, `validity` not as long as `progress`, a score that is NaN, infinite or
/// outside [0, 1] (named with its prefix index), `gamma` outside [0, 1], `beta` negative or not
/// finite.
pub fn dense_return(
    progress: &[f64],
    validity: &[f64],
    success: f64,
    config: &RewardConfig,
) -> Result<f64, StatsError> {
    check_reward_config(config)?;
    crate::validation::at_least("progress", progress.len(), 1)?;
    crate::validation::same_length("validity", validity.len(), "progress", progress.len())?;
    unit_interval("progress", progress)?;
    unit_interval("validity", validity)?;
    unit_interval_at("success", Position::Scalar, success)?;
    let mut total = 0.0;
    let mut previous = 0.0;
    let mut discount = 1.0;
    for (&p, &a) in progress.iter().zip(validity) {
        total += discount * a * (p - previous);
        previous = p;
        discount *= config.gamma;
    }
    let terminal_validity = validity[validity.len() - 1];
    Ok(total + config.beta * terminal_validity * success)
}

fn check_reward_config(config: &RewardConfig) -> Result<(), StatsError> {
    unit_interval_at("gamma", Position::Scalar, config.gamma)?;
    non_negative("beta", config.beta)
}

/// GRPO advantages `(R_k - mu_R) / (sigma_R + eps)` of one group (report Sec. 4.8, Eq.
/// policy_improvement_advantage; `sigma_R` the population standard deviation, module docs).
///
/// Errors: an empty group, a non-finite return, `eps` not a finite number above 0.
pub fn advantages(returns: &[f64], eps: f64) -> Result<Vec<f64>, StatsError> {
    open_interval("eps", eps, 0.0, f64::INFINITY)?;
    crate::validation::at_least("returns", returns.len(), 1)?;
    crate::validation::finite("returns", returns)?;
    let (mean, std) = mean_and_std(returns);
    Ok(returns.iter().map(|r| (r - mean) / (std + eps)).collect())
}

/// Mean and population standard deviation (two-pass).
fn mean_and_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let variance = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    (mean, variance.sqrt())
}

/// Why a group must be resampled (report Sec. 4.8: "resample groups with insufficient valid
/// samples or negligible return variance").
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "reason")]
pub enum ResampleReason {
    /// Fewer rollouts passed the terminal-validity threshold than `minimum`.
    TooFewValid {
        /// Valid rollouts.
        valid: usize,
        /// The configured minimum.
        minimum: usize,
    },
    /// The valid rollouts' returns spread less than `minimum` (standard deviation).
    NegligibleVariance {
        /// Their standard deviation.
        std: f64,
        /// The configured minimum.
        minimum: f64,
    },
}

/// One group of `K` rollouts from one start, scored and filtered.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GroupAssessment {
    /// Every rollout's return `R_k`, excluded ones included.
    pub returns: Vec<f64>,
    /// Whether rollout `k` passed the terminal-validity threshold (`a_J >= threshold`).
    pub valid: Vec<bool>,
    /// Mean return of the valid rollouts (`None` when there is none).
    pub mean: Option<f64>,
    /// Population standard deviation of the valid rollouts' returns (`None` when there is none).
    pub std: Option<f64>,
    /// Advantage of each valid rollout when the group is usable; `None` for excluded rollouts
    /// and for every rollout of a group to resample.
    pub advantages: Vec<Option<f64>>,
    /// Set when the group must be resampled instead of used.
    pub resample: Option<ResampleReason>,
}

impl GroupAssessment {
    /// Number of valid rollouts.
    pub fn valid_count(&self) -> usize {
        self.valid.iter().filter(|&&v| v).count()
    }
}

/// Scores a group of rollouts from one start (report Sec. 4.8): each rollout's [`dense_return`],
/// the terminal-validity filter, the resampling checks and the [`advantages`] of the valid
/// rollouts (normalised among the valid ones only).
///
/// Errors: an empty group, an invalid configuration, or any rollout's scores invalid (as
/// [`dense_return`]; the rollout is not named in the error, so callers validating many groups
/// should check each rollout first).
pub fn assess_group(
    rollouts: &[RolloutScores],
    reward: &RewardConfig,
    group: &GroupConfig,
) -> Result<GroupAssessment, StatsError> {
    crate::validation::at_least("rollouts", rollouts.len(), 1)?;
    unit_interval_at(
        "validity_threshold",
        Position::Scalar,
        group.validity_threshold,
    )?;
    if group.min_valid < 2 {
        return Err(StatsError::CountBelowMinimum {
            argument: "min_valid",
            value: group.min_valid,
            minimum: 2,
        });
    }
    non_negative("min_return_std", group.min_return_std)?;
    open_interval("advantage_eps", group.advantage_eps, 0.0, f64::INFINITY)?;
    let returns = rollouts
        .iter()
        .map(|r| dense_return(&r.progress, &r.validity, r.success, reward))
        .collect::<Result<Vec<_>, _>>()?;
    // dense_return checked that every validity list is non-empty.
    let valid: Vec<bool> = rollouts
        .iter()
        .map(|r| r.validity[r.validity.len() - 1] >= group.validity_threshold)
        .collect();
    let kept: Vec<f64> = returns
        .iter()
        .zip(&valid)
        .filter(|(_, v)| **v)
        .map(|(r, _)| *r)
        .collect();
    let (mean, std) = if kept.is_empty() {
        (None, None)
    } else {
        let (m, s) = mean_and_std(&kept);
        (Some(m), Some(s))
    };
    let resample = if kept.len() < group.min_valid {
        Some(ResampleReason::TooFewValid {
            valid: kept.len(),
            minimum: group.min_valid,
        })
    } else if std.unwrap_or(0.0) < group.min_return_std {
        Some(ResampleReason::NegligibleVariance {
            std: std.unwrap_or(0.0),
            minimum: group.min_return_std,
        })
    } else {
        None
    };
    let advantages = match (resample, mean, std) {
        (None, Some(m), Some(s)) => returns
            .iter()
            .zip(&valid)
            .map(|(r, &v)| v.then(|| (r - m) / (s + group.advantage_eps)))
            .collect(),
        _ => vec![None; rollouts.len()],
    };
    Ok(GroupAssessment {
        returns,
        valid,
        mean,
        std,
        advantages,
        resample,
    })
}

/// The GRPO clipped objective and its gradient (report Sec. 4.8, Eq. policy_improvement_grpo).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ClippedObjective {
    /// `1/(K H) sum_k sum_h min(rho A_k, clip(rho) A_k)` (to be maximised).
    pub value: f64,
    /// `d value / d log rho_(h,k)`, shaped as the log-ratios: `rho A_k / (K H)` where the
    /// unclipped term is the minimum (ties included), 0 where the clipped term is.
    pub gradient: Vec<Vec<f64>>,
    /// Fraction of chunks whose clipped term is strictly the smaller (no gradient).
    pub clipped_fraction: f64,
}

/// Evaluates the clipped GRPO objective for `K` trajectories of `H` action chunks:
/// `log_ratios[k][h] = log pi_new(c_hk) - log pi_old(c_hk)` and one advantage per trajectory.
///
/// Errors: no trajectory, trajectories of no chunk or of different lengths, `advantages` not
/// one per trajectory, a non-finite value (named by cell or index), or an invalid clip range.
pub fn clipped_objective(
    log_ratios: &[Vec<f64>],
    advantages: &[f64],
    clip: &ClipRange,
) -> Result<ClippedObjective, StatsError> {
    clip.validate()?;
    crate::validation::at_least("log_ratios", log_ratios.len(), 1)?;
    crate::validation::same_length(
        "advantages",
        advantages.len(),
        "log_ratios",
        log_ratios.len(),
    )?;
    let chunks = log_ratios[0].len();
    if chunks == 0 {
        return Err(StatsError::EmptyEntry {
            argument: "log_ratios",
            index: 0,
            field: "",
        });
    }
    for (row, values) in log_ratios.iter().enumerate() {
        if values.len() != chunks {
            return Err(StatsError::RaggedRow {
                argument: "log_ratios",
                row,
                actual: values.len(),
                expected: chunks,
            });
        }
        for (column, &value) in values.iter().enumerate() {
            finite_at("log_ratios", Position::Cell { row, column }, value)?;
        }
    }
    crate::validation::finite("advantages", advantages)?;
    let count = (log_ratios.len() * chunks) as f64;
    let mut value = 0.0;
    let mut clipped = 0usize;
    let gradient = log_ratios
        .iter()
        .zip(advantages)
        .map(|(row, &advantage)| {
            row.iter()
                .map(|&log_ratio| {
                    let ratio = log_ratio.exp();
                    let unclipped = ratio * advantage;
                    let clipped_term = clip.clip(ratio) * advantage;
                    if unclipped <= clipped_term {
                        value += unclipped;
                        unclipped / count
                    } else {
                        value += clipped_term;
                        clipped += 1;
                        0.0
                    }
                })
                .collect()
        })
        .collect();
    Ok(ClippedObjective {
        value: value / count,
        gradient,
        clipped_fraction: clipped as f64 / count,
    })
}

fn non_negative(argument: &'static str, value: f64) -> Result<(), StatsError> {
    finite_at(argument, Position::Scalar, value)?;
    if value < 0.0 {
        return Err(StatsError::OutOfRange {
            argument,
            position: Position::Scalar,
            value,
            min: 0.0,
            max: f64::INFINITY,
        });
    }
    Ok(())
}

fn open_interval(
    argument: &'static str,
    value: f64,
    lower: f64,
    upper: f64,
) -> Result<(), StatsError> {
    if value > lower && value < upper {
        Ok(())
    } else {
        Err(StatsError::OutsideOpenInterval {
            argument,
            value,
            lower,
            upper,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn dense_return_by_hand() {
        // J = 3, p = (0.2, 0.5, 0.9), a = (1.0, 0.8, 0.5), q = 0.6, gamma = 0.9, beta = 0.5:
        //   j=1: 0.9^0 * 1.0 * (0.2 - 0)   = 0.2
        //   j=2: 0.9^1 * 0.8 * (0.5 - 0.2) = 0.216
        //   j=3: 0.9^2 * 0.5 * (0.9 - 0.5) = 0.81 * 0.2 = 0.162
        //   terminal: 0.5 * a_3 * q = 0.5 * 0.5 * 0.6 = 0.15
        //   R = 0.2 + 0.216 + 0.162 + 0.15 = 0.728
        let config = RewardConfig {
            gamma: 0.9,
            beta: 0.5,
        };
        let r = dense_return(&[0.2, 0.5, 0.9], &[1.0, 0.8, 0.5], 0.6, &config).unwrap();
        assert!(close(r, 0.728), "{r}");
    }

    #[test]
    fn undiscounted_full_validity_telescopes_to_final_progress_plus_bonus() {
        // gamma = 1, a = 1: (0.5 - 0) + (0.3 - 0.5) + (0.7 - 0.3) = 0.7 = p_J; plus 1 * 1 * 0.25.
        // Progress may fall (the second increment is -0.2).
        let r = dense_return(
            &[0.5, 0.3, 0.7],
            &[1.0, 1.0, 1.0],
            0.25,
            &RewardConfig::default(),
        )
        .unwrap();
        assert!(close(r, 0.95), "{r}");
        // gamma = 0 keeps only the first increment: 1.0 * 0.5 + beta (2) * a_J (0.5) * q (1).
        let r = dense_return(
            &[0.5, 0.9],
            &[1.0, 0.5],
            1.0,
            &RewardConfig {
                gamma: 0.0,
                beta: 2.0,
            },
        )
        .unwrap();
        assert!(close(r, 1.5), "{r}");
    }

    #[test]
    fn advantages_by_hand() {
        // R = (0, 0, 2, 2): mean 1, population std sqrt((1+1+1+1)/4) = 1; eps = 1e-4:
        // A = (-1, -1, 1, 1) / 1.0001.
        let a = advantages(&[0.0, 0.0, 2.0, 2.0], 1e-4).unwrap();
        let expected = [-1.0 / 1.0001, -1.0 / 1.0001, 1.0 / 1.0001, 1.0 / 1.0001];
        for (x, e) in a.iter().zip(expected) {
            assert!(close(*x, e), "{a:?}");
        }
        // A constant group has std 0: every advantage is 0 / eps = 0.
        assert_eq!(advantages(&[0.3, 0.3], 1e-4).unwrap(), vec![0.0, 0.0]);
    }

    fn rollout(progress: &[f64], validity: &[f64], success: f64) -> RolloutScores {
        RolloutScores {
            progress: progress.to_vec(),
            validity: validity.to_vec(),
            success,
        }
    }

    #[test]
    fn group_excludes_invalid_rollouts_and_normalises_the_rest() {
        // gamma = 1, beta = 1, threshold 0.5. Two prefixes each:
        //   k=0: p=(0.4, 1.0), a=(1, 1),   q=1.0 -> 0.4 + 0.6 + 1.0           = 2.0
        //   k=1: p=(0.2, 0.4), a=(1, 1),   q=0.0 -> 0.2 + 0.2 + 0             = 0.4
        //   k=2: p=(0.5, 0.5), a=(1, 0.3), q=0.9 -> excluded (a_J 0.3 < 0.5);
        //        R = 0.5 + 0.3*0 + 0.3*0.9 = 0.77
        //   k=3: p=(0.1, 0.6), a=(1, 0.5), q=0.4 -> 0.1 + 0.5*0.5 + 0.5*0.4   = 0.55
        //          (a_J = 0.5 is not below the threshold: kept)
        // Valid returns (2.0, 0.4, 0.55): mean 2.95/3 = 0.98333..., population std
        // sqrt(((1.01667)^2 + (0.58333)^2 + (0.43333)^2) / 3).
        let group = [
            rollout(&[0.4, 1.0], &[1.0, 1.0], 1.0),
            rollout(&[0.2, 0.4], &[1.0, 1.0], 0.0),
            rollout(&[0.5, 0.5], &[1.0, 0.3], 0.9),
            rollout(&[0.1, 0.6], &[1.0, 0.5], 0.4),
        ];
        let out = assess_group(&group, &RewardConfig::default(), &GroupConfig::default()).unwrap();
        for (r, e) in out.returns.iter().zip([2.0, 0.4, 0.77, 0.55]) {
            assert!(close(*r, e), "{:?}", out.returns);
        }
        assert_eq!(out.valid, vec![true, true, false, true]);
        assert_eq!(out.valid_count(), 3);
        assert_eq!(out.resample, None);
        let mean: f64 = 2.95 / 3.0;
        let d = [2.0 - mean, 0.4 - mean, 0.55 - mean];
        let std = ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) / 3.0).sqrt();
        assert!(close(out.mean.unwrap(), mean));
        assert!(close(out.std.unwrap(), std));
        let a: Vec<f64> = d.iter().map(|x| x / (std + 1e-4)).collect();
        assert!(close(out.advantages[0].unwrap(), a[0]));
        assert!(close(out.advantages[1].unwrap(), a[1]));
        assert_eq!(out.advantages[2], None);
        assert!(close(out.advantages[3].unwrap(), a[2]));
    }

    #[test]
    fn groups_to_resample() {
        let config = GroupConfig::default();
        // One valid rollout of three: too few.
        let group = [
            rollout(&[0.4], &[0.9], 1.0),
            rollout(&[0.4], &[0.1], 1.0),
            rollout(&[0.4], &[0.2], 1.0),
        ];
        let out = assess_group(&group, &RewardConfig::default(), &config).unwrap();
        assert_eq!(
            out.resample,
            Some(ResampleReason::TooFewValid {
                valid: 1,
                minimum: 2
            })
        );
        assert!(out.advantages.iter().all(Option::is_none));
        // Every rollout invalid: no mean at all.
        let group = [rollout(&[0.4], &[0.1], 1.0), rollout(&[0.4], &[0.2], 1.0)];
        let out = assess_group(&group, &RewardConfig::default(), &config).unwrap();
        assert_eq!(out.mean, None);
        assert!(matches!(
            out.resample,
            Some(ResampleReason::TooFewValid { valid: 0, .. })
        ));
        // Identical valid returns: negligible variance.
        let group = [rollout(&[0.4], &[1.0], 0.5), rollout(&[0.4], &[1.0], 0.5)];
        let out = assess_group(&group, &RewardConfig::default(), &config).unwrap();
        assert_eq!(
            out.resample,
            Some(ResampleReason::NegligibleVariance {
                std: 0.0,
                minimum: 1e-6
            })
        );
    }

    #[test]
    fn clipped_objective_by_hand() {
        // eps_low = 0.2, eps_high = 0.28: clip range [0.8, 1.28]. K = 2 trajectories, H = 2.
        //   k=0 (A = +1): rho = 1.5 -> min(1.5, 1.28) = 1.28 (clipped, no gradient)
        //                 rho = 0.5 -> min(0.5, 0.8)  = 0.5  (unclipped, gradient 0.5 / 4)
        //   k=1 (A = -1): rho = 1.5 -> min(-1.5, -1.28) = -1.5 (unclipped, gradient -1.5 / 4)
        //                 rho = 0.5 -> min(-0.5, -0.8)  = -0.8 (clipped, no gradient)
        //   J = (1.28 + 0.5 - 1.5 - 0.8) / 4 = -0.52 / 4 = -0.13
        let up = 1.5_f64.ln();
        let down = 0.5_f64.ln();
        let out = clipped_objective(
            &[vec![up, down], vec![up, down]],
            &[1.0, -1.0],
            &ClipRange::default(),
        )
        .unwrap();
        assert!(close(out.value, -0.13), "{}", out.value);
        assert!(close(out.gradient[0][0], 0.0));
        assert!(close(out.gradient[0][1], 0.125));
        assert!(close(out.gradient[1][0], -0.375));
        assert!(close(out.gradient[1][1], 0.0));
        assert!(close(out.clipped_fraction, 0.5));
        // The clip is asymmetric: rho = 1.25 with A = +1 is inside [0.8, 1.28] (unclipped) but
        // rho = 0.75 with A = -1 is below 0.8 (clipped at -0.8).
        let out = clipped_objective(
            &[vec![1.25_f64.ln()], vec![0.75_f64.ln()]],
            &[1.0, -1.0],
            &ClipRange::default(),
        )
        .unwrap();
        assert!(close(out.value, (1.25 - 0.8) / 2.0), "{}", out.value);
        assert!(close(out.gradient[0][0], 1.25 / 2.0));
        assert!(close(out.gradient[1][0], 0.0));
    }

    #[test]
    fn invalid_inputs_are_typed_errors() {
        let config = RewardConfig::default();
        assert_eq!(
            dense_return(&[], &[], 0.5, &config),
            Err(StatsError::TooFewValues {
                argument: "progress",
                actual: 0,
                minimum: 1
            })
        );
        assert_eq!(
            dense_return(&[0.1, 0.2], &[1.0], 0.5, &config),
            Err(StatsError::LengthMismatch {
                argument: "validity",
                actual: 1,
                other: "progress",
                expected: 2
            })
        );
        assert!(matches!(
            dense_return(&[0.1, f64::NAN], &[1.0, 1.0], 0.5, &config),
            Err(StatsError::NonFinite {
                argument: "progress",
                position: Position::Element(1),
                ..
            })
        ));
        assert!(matches!(
            dense_return(&[0.1], &[1.5], 0.5, &config),
            Err(StatsError::OutOfRange {
                argument: "validity",
                ..
            })
        ));
        assert!(matches!(
            dense_return(&[0.1], &[1.0], f64::INFINITY, &config),
            Err(StatsError::NonFinite {
                argument: "success",
                ..
            })
        ));
        let bad_gamma = RewardConfig {
            gamma: 1.1,
            beta: 1.0,
        };
        assert!(matches!(
            dense_return(&[0.1], &[1.0], 0.5, &bad_gamma),
            Err(StatsError::OutOfRange {
                argument: "gamma",
                ..
            })
        ));
        let bad_beta = RewardConfig {
            gamma: 1.0,
            beta: -1.0,
        };
        assert!(matches!(
            dense_return(&[0.1], &[1.0], 0.5, &bad_beta),
            Err(StatsError::OutOfRange {
                argument: "beta",
                ..
            })
        ));
        assert_eq!(
            advantages(&[], 1e-4),
            Err(StatsError::TooFewValues {
                argument: "returns",
                actual: 0,
                minimum: 1
            })
        );
        assert!(matches!(
            advantages(&[1.0, f64::NAN], 1e-4),
            Err(StatsError::NonFinite {
                argument: "returns",
                ..
            })
        ));
        assert!(matches!(
            advantages(&[1.0], 0.0),
            Err(StatsError::OutsideOpenInterval {
                argument: "eps",
                ..
            })
        ));
        assert!(matches!(
            advantages(&[1.0], f64::NAN),
            Err(StatsError::OutsideOpenInterval {
                argument: "eps",
                ..
            })
        ));
        assert_eq!(
            assess_group(&[], &config, &GroupConfig::default()),
            Err(StatsError::TooFewValues {
                argument: "rollouts",
                actual: 0,
                minimum: 1
            })
        );
        let one = [rollout(&[0.1], &[1.0], 0.5)];
        let bad_group = GroupConfig {
            min_valid: 1,
            ..GroupConfig::default()
        };
        assert!(matches!(
            assess_group(&one, &config, &bad_group),
            Err(StatsError::CountBelowMinimum {
                argument: "min_valid",
                ..
            })
        ));
        let bad_group = GroupConfig {
            validity_threshold: f64::NAN,
            ..GroupConfig::default()
        };
        assert!(matches!(
            assess_group(&one, &config, &bad_group),
            Err(StatsError::NonFinite {
                argument: "validity_threshold",
                ..
            })
        ));
        let clip = ClipRange::default();
        assert!(matches!(
            clipped_objective(&[], &[], &clip),
            Err(StatsError::TooFewValues {
                argument: "log_ratios",
                ..
            })
        ));
        assert!(matches!(
            clipped_objective(&[vec![0.0]], &[1.0, 2.0], &clip),
            Err(StatsError::LengthMismatch {
                argument: "advantages",
                ..
            })
        ));
        assert!(matches!(
            clipped_objective(&[vec![0.0], vec![0.0, 0.1]], &[1.0, 2.0], &clip),
            Err(StatsError::RaggedRow {
                argument: "log_ratios",
                row: 1,
                ..
            })
        ));
        assert!(matches!(
            clipped_objective(&[vec![]], &[1.0], &clip),
            Err(StatsError::EmptyEntry {
                argument: "log_ratios",
                ..
            })
        ));
        assert!(matches!(
            clipped_objective(&[vec![0.0, f64::NAN]], &[1.0], &clip),
            Err(StatsError::NonFinite {
                argument: "log_ratios",
                position: Position::Cell { row: 0, column: 1 },
                ..
            })
        ));
        assert!(matches!(
            clipped_objective(&[vec![0.0]], &[f64::NAN], &clip),
            Err(StatsError::NonFinite {
                argument: "advantages",
                ..
            })
        ));
        let bad_clip = ClipRange {
            eps_low: 1.0,
            eps_high: 0.28,
        };
        assert!(matches!(
            clipped_objective(&[vec![0.0]], &[1.0], &bad_clip),
            Err(StatsError::OutsideOpenInterval {
                argument: "eps_low",
                ..
            })
        ));
        let bad_clip = ClipRange {
            eps_low: 0.2,
            eps_high: -0.1,
        };
        assert!(matches!(
            clipped_objective(&[vec![0.0]], &[1.0], &bad_clip),
            Err(StatsError::OutsideOpenInterval {
                argument: "eps_high",
                ..
            })
        ));
    }
}
