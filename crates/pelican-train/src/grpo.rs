//! The clipped GRPO objective over candle tensors (report Sec. 4.8, Eq.
//! policy_improvement_grpo; docs/ARCHITECTURE.md, "Reward, GRPO and Bradley-Terry"):
//!
//! `J = 1/(K H) sum_k sum_h min(rho_hk A_k, clip(rho_hk, 1 - eps_low, 1 + eps_high) A_k)`,
//! `rho_hk = exp(log pi(c_hk) - log pi_old(c_hk))`.
//!
//! Returns, the terminal-validity filter, resampling and the advantages `A_k` are plain f64
//! arithmetic in `pelican_stats::reward`, whose `clipped_objective` is the reference this
//! differentiable version is tested against. The defaults of the clip margins (0.2 and 0.28)
//! are `pelican_stats::reward::ClipRange::default()`; the report gives no values.

use candle_core::{Tensor, Var};

/// Invalid input to [`grpo_objective`].
#[derive(Debug, thiserror::Error)]
pub enum GrpoError {
    /// A tensor does not have the shape the objective needs.
    #[error("`{argument}` has shape {actual:?}; expected {expected}")]
    Shape {
        /// The tensor argument.
        argument: &'static str,
        /// Its shape.
        actual: Vec<usize>,
        /// What it must be.
        expected: String,
    },
    /// A clip margin outside its open interval.
    #[error("`{argument}` = {value} must lie strictly between {lower} and {upper}")]
    ClipMargin {
        /// `eps_low` or `eps_high`.
        argument: &'static str,
        /// Its value.
        value: f64,
        /// Exclusive lower limit.
        lower: f64,
        /// Exclusive upper limit.
        upper: f64,
    },
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// The clipped GRPO objective (to be maximised; minimise its negation), a scalar tensor.
///
/// * `log_probs`: `[K, H]`, the current policy's log-probability of each sampled action chunk
///   (differentiable);
/// * `old_log_probs`: `[K, H]`, the behaviour policy's (treated as constant: detached);
/// * `advantages`: `[K]`, one per trajectory, shared by its `H` chunks (detached).
///
/// The gradient with respect to `log_probs[k][h]` is `rho A_k / (K H)` where the unclipped term
/// is the smaller and 0 where the clipped one is (candle splits an exact tie evenly between the
/// two equal terms, which inside the clip range gives the same `rho A_k / (K H)`).
///
/// Errors: shapes other than the above (or `K`, `H` of 0), `eps_low` not in (0, 1), `eps_high`
/// not above 0, or a failing tensor operation.
pub fn grpo_objective(
    log_probs: &Tensor,
    old_log_probs: &Tensor,
    advantages: &Tensor,
    eps_low: f64,
    eps_high: f64,
) -> Result<Tensor, GrpoError> {
    check_margin("eps_low", eps_low, 1.0)?;
    check_margin("eps_high", eps_high, f64::INFINITY)?;
    let shape = log_probs.dims().to_vec();
    let &[k, h] = shape.as_slice() else {
        return Err(GrpoError::Shape {
            argument: "log_probs",
            actual: shape,
            expected: "[K, H]".into(),
        });
    };
    if k == 0 || h == 0 {
        return Err(GrpoError::Shape {
            argument: "log_probs",
            actual: shape,
            expected: "[K, H] with K, H >= 1".into(),
        });
    }
    if old_log_probs.dims() != [k, h] {
        return Err(GrpoError::Shape {
            argument: "old_log_probs",
            actual: old_log_probs.dims().to_vec(),
            expected: format!("[{k}, {h}] like log_probs"),
        });
    }
    if advantages.dims() != [k] {
        return Err(GrpoError::Shape {
            argument: "advantages",
            actual: advantages.dims().to_vec(),
            expected: format!("[{k}], one per trajectory"),
        });
    }
    let dtype = log_probs.dtype();
    let old = old_log_probs.detach().to_dtype(dtype)?;
    let advantage = advantages
        .detach()
        .to_dtype(dtype)?
        .unsqueeze(1)?
        .broadcast_as((k, h))?;
    let ratio = (log_probs - old)?.exp()?;
    let unclipped = (&ratio * &advantage)?;
    let clipped = (ratio.clamp(1.0 - eps_low, 1.0 + eps_high)? * &advantage)?;
    Ok(unclipped.minimum(&clipped)?.mean_all()?)
}

fn check_margin(argument: &'static str, value: f64, upper: f64) -> Result<(), GrpoError> {
    if value > 0.0 && value < upper {
        Ok(())
    } else {
        Err(GrpoError::ClipMargin {
            argument,
            value,
            lower: 0.0,
            upper,
        })
    }
}

/// Convenience for tests and small trainers: the objective's value and its gradient with
/// respect to `log_probs` (a [`Var`]).
pub fn grpo_objective_and_gradient(
    log_probs: &Var,
    old_log_probs: &Tensor,
    advantages: &Tensor,
    eps_low: f64,
    eps_high: f64,
) -> Result<(f64, Tensor), GrpoError> {
    let objective = grpo_objective(
        log_probs.as_tensor(),
        old_log_probs,
        advantages,
        eps_low,
        eps_high,
    )?;
    let grads = objective.backward()?;
    let gradient = grads
        .get(log_probs.as_tensor())
        .cloned()
        .ok_or_else(|| candle_core::Error::Msg("no gradient for log_probs".into()))?;
    Ok((
        objective.to_dtype(candle_core::DType::F64)?.to_scalar()?,
        gradient,
    ))
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device};
    use pelican_stats::reward::{ClipRange, clipped_objective};

    use super::*;

    #[test]
    fn matches_the_f64_reference_in_value_and_gradient() {
        // The hand case of pelican_stats::reward: clip [0.8, 1.28], K = 2, H = 2,
        // ratios (1.5, 0.5) for both trajectories, A = (+1, -1): J = -0.13, gradient
        // ((0, 0.125), (-0.375, 0)); plus a third trajectory with ratios inside the range.
        let dev = Device::Cpu;
        let ratios = [[1.5_f64, 0.5], [1.5, 0.5], [1.1, 0.9]];
        let advantages = [1.0_f64, -1.0, 0.7];
        let old = [[-1.0_f64, -2.0], [-0.5, -0.3], [-1.2, -0.1]];
        let new: Vec<Vec<f64>> = old
            .iter()
            .zip(&ratios)
            .map(|(o, r)| o.iter().zip(r).map(|(o, r)| o + r.ln()).collect())
            .collect();
        let clip = ClipRange::default();
        let reference = clipped_objective(
            &ratios
                .iter()
                .map(|r| r.iter().map(|x| x.ln()).collect())
                .collect::<Vec<_>>(),
            &advantages,
            &clip,
        )
        .unwrap();
        let flat: Vec<f64> = new.iter().flatten().copied().collect();
        let log_probs = Var::from_tensor(&Tensor::from_vec(flat, (3, 2), &dev).unwrap()).unwrap();
        let old_t = Tensor::from_vec(
            old.iter().flatten().copied().collect::<Vec<_>>(),
            (3, 2),
            &dev,
        )
        .unwrap();
        let adv_t = Tensor::from_vec(advantages.to_vec(), 3, &dev).unwrap();
        let (value, gradient) =
            grpo_objective_and_gradient(&log_probs, &old_t, &adv_t, clip.eps_low, clip.eps_high)
                .unwrap();
        assert!((value - reference.value).abs() < 1e-12, "{value}");
        let gradient: Vec<Vec<f64>> = gradient.to_vec2().unwrap();
        for (g, r) in gradient
            .iter()
            .flatten()
            .zip(reference.gradient.iter().flatten())
        {
            assert!(
                (g - r).abs() < 1e-12,
                "{gradient:?} vs {:?}",
                reference.gradient
            );
        }
        // The first two rows are the hand case.
        let first_four = (1.28 + 0.5 - 1.5 - 0.8) / 4.0;
        assert!((first_four - -0.13_f64).abs() < 1e-12);
        assert!((gradient[0][1] - 0.5 / 6.0).abs() < 1e-12);
        assert!((gradient[1][0] + 1.5 / 6.0).abs() < 1e-12);
        // And in f32, as training runs, to f32 precision.
        let f32_value = grpo_objective(
            &log_probs.as_tensor().to_dtype(DType::F32).unwrap(),
            &old_t,
            &adv_t,
            clip.eps_low,
            clip.eps_high,
        )
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
        assert!((f64::from(f32_value) - reference.value).abs() < 1e-6);
    }

    #[test]
    fn bad_shapes_and_margins_name_the_argument() {
        let dev = Device::Cpu;
        let lp = Tensor::zeros((2, 3), DType::F32, &dev).unwrap();
        let adv = Tensor::zeros(2, DType::F32, &dev).unwrap();
        let err = |r: Result<Tensor, GrpoError>| r.unwrap_err().to_string();
        let flat = Tensor::zeros(6, DType::F32, &dev).unwrap();
        assert!(err(grpo_objective(&flat, &lp, &adv, 0.2, 0.28)).contains("`log_probs`"));
        let other = Tensor::zeros((2, 2), DType::F32, &dev).unwrap();
        assert!(err(grpo_objective(&lp, &other, &adv, 0.2, 0.28)).contains("`old_log_probs`"));
        let three = Tensor::zeros(3, DType::F32, &dev).unwrap();
        assert!(err(grpo_objective(&lp, &lp, &three, 0.2, 0.28)).contains("`advantages`"));
        assert!(err(grpo_objective(&lp, &lp, &adv, 1.0, 0.28)).contains("`eps_low`"));
        assert!(err(grpo_objective(&lp, &lp, &adv, 0.2, f64::NAN)).contains("`eps_high`"));
        let empty = Tensor::zeros((0, 3), DType::F32, &dev).unwrap();
        let none = Tensor::zeros(0, DType::F32, &dev).unwrap();
        assert!(err(grpo_objective(&empty, &empty, &none, 0.2, 0.28)).contains("K, H >= 1"));
    }
}
