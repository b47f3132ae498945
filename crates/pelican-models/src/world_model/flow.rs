//! Rectified-flow training and sampling (report Sec. 3.1, eq:flow_path, eq:flow_loss; notes
//! Sec. 1 "Training" and "Inference").
//!
//! Path `Z_tau = (1 - tau) Z_0 + tau eps`, target velocity `U = eps - Z_0`; the conditioning
//! latent stays clean (frame replace, condition mask 1, sigma 0) and only target frames enter
//! the loss. Training sigmas are logit-normal, warped by the shift `s -> shift s / (1 + (shift -
//! 1) s)` (Cosmos' `FlowMatchEulerDiscreteScheduler(shift)`); the sampler is Euler on the shifted
//! grid `linspace(1, 0, steps + 1)`, 35 steps by default.

use candle_core::{Device, Tensor};
use rand_chacha::ChaCha8Rng;

use super::error::{Result, input_err};
use super::model::{ActionConditions, DitInput, ModelAttention, TextInput, WorldModel};
use super::params::normal;

/// Default number of sampler steps (Cosmos-Predict 2.5).
pub const DEFAULT_STEPS: usize = 35;
/// Default sigma shift (Cosmos-Predict 2.5).
pub const DEFAULT_SHIFT: f64 = 5.0;

/// `shift s / (1 + (shift - 1) s)`.
pub fn shift_sigma(s: f64, shift: f64) -> f64 {
    shift * s / (1.0 + (shift - 1.0) * s)
}

/// Euler grid from 1 to 0 (`steps + 1` values) warped by `shift`.
pub fn euler_sigmas(steps: usize, shift: f64) -> Vec<f64> {
    (0..=steps)
        .map(|i| shift_sigma(1.0 - i as f64 / steps.max(1) as f64, shift))
        .collect()
}

/// Logit-normal sigma, `sigmoid(N(0, 1))`, warped by `shift`.
pub fn sample_training_sigma(rng: &mut ChaCha8Rng, shift: f64) -> f64 {
    let u = 1.0 / (1.0 + (-normal(rng)).exp());
    shift_sigma(u, shift)
}

/// A standard-normal tensor drawn from `rng`.
pub fn randn(rng: &mut ChaCha8Rng, shape: &[usize], dev: &Device) -> Result<Tensor> {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| normal(rng) as f32).collect();
    Ok(Tensor::from_vec(v, shape, dev)?)
}

/// Inputs and targets of one flow-matching step over whole clips.
#[derive(Clone, Debug)]
pub struct FlowBatch {
    /// `[B, C, T, H, W]`: clean conditioning frames, noisy target frames.
    pub latents: Tensor,
    pub cond_mask: Tensor,
    pub sigma: Tensor,
    /// `eps - Z_0`, `[B, C, T, H, W]`.
    pub target: Tensor,
    /// `[B, 1, T, 1, 1]`, 1 on target frames.
    pub loss_mask: Tensor,
}

/// Build a flow-matching batch from clean clips `[B, C, T, H, W]`, `n_cond` conditioning
/// frames, one sigma per clip and noise of the clips' shape.
pub fn flow_batch(
    clean: &Tensor,
    n_cond: usize,
    sigmas: &[f64],
    noise: &Tensor,
) -> Result<FlowBatch> {
    let (b, _, t, _, _) = clean.dims5()?;
    if sigmas.len() != b {
        return Err(input_err(
            "sigmas",
            format!("{} sigmas for batch {b}", sigmas.len()),
        ));
    }
    if n_cond >= t {
        return Err(input_err(
            "n_cond",
            format!("{n_cond} conditioning frames leave no target in {t}"),
        ));
    }
    let dev = clean.device();
    let mut sig = Vec::with_capacity(b * t);
    let mut cond = Vec::with_capacity(b * t);
    for &s in sigmas {
        for f in 0..t {
            sig.push(if f < n_cond { 0.0 } else { s as f32 });
            cond.push(if f < n_cond { 1.0f32 } else { 0.0 });
        }
    }
    let sigma = Tensor::from_vec(sig, (b, t), dev)?;
    let cond_mask = Tensor::from_vec(cond, (b, t), dev)?;
    let s5 = sigma.reshape((b, 1, t, 1, 1))?;
    let latents = (clean.broadcast_mul(&(1.0 - &s5)?)? + noise.broadcast_mul(&s5)?)?;
    let target = (noise - clean)?;
    let loss_mask = (1.0 - cond_mask.reshape((b, 1, t, 1, 1))?)?;
    Ok(FlowBatch {
        latents,
        cond_mask,
        sigma,
        target,
        loss_mask,
    })
}

/// Target-only MSE (eq:flow_loss): mean squared error over target-frame entries.
pub fn flow_loss(pred: &Tensor, target: &Tensor, loss_mask: &Tensor) -> Result<Tensor> {
    let se = (pred - target)?
        .sqr()?
        .broadcast_mul(loss_mask)?
        .sum_all()?;
    // Entries per (clip, frame): C * H * W.
    let per_frame = pred.elem_count() / (pred.dim(0)? * pred.dim(2)?).max(1);
    let denom = loss_mask.sum_all()?.to_scalar::<f32>()? as f64 * per_frame as f64;
    Ok(se.affine(1.0 / denom.max(1.0), 0.0)?)
}

/// Euler integration of `dx/dsigma = v(x, sigma)` along `sigmas`; `check(step)` runs before
/// every step and may stop the loop (cancellation, deadline).
pub fn euler_integrate(
    x: &Tensor,
    sigmas: &[f64],
    mut velocity: impl FnMut(&Tensor, f64) -> Result<Tensor>,
    mut check: impl FnMut(usize) -> Result<()>,
) -> Result<Tensor> {
    let mut x = x.clone();
    for (i, w) in sigmas.windows(2).enumerate() {
        check(i)?;
        let v = velocity(&x, w[0])?;
        // Sampling needs no graph: detaching frees each pass's activations at once.
        x = (x + v.affine(w[1] - w[0], 0.0)?)?.detach();
    }
    Ok(x)
}

/// Bidirectional sampling of the target frames given `n_cond` clean conditioning frames
/// (`cond [B, C, n_cond, H, W]`) and initial noise `[B, C, T - n_cond, H, W]`.
#[allow(clippy::too_many_arguments)]
pub fn sample_bidirectional(
    model: &WorldModel,
    cond: &Tensor,
    noise: &Tensor,
    text: &TextInput,
    actions: Option<&ActionConditions>,
    steps: usize,
    shift: f64,
    check: impl FnMut(usize) -> Result<()>,
) -> Result<Tensor> {
    let (b, _, n_cond, _, _) = cond.dims5()?;
    let t_tar = noise.dim(2)?;
    let t = n_cond + t_tar;
    let dev = cond.device();
    let positions: Vec<usize> = (0..t).collect();
    let mask_v: Vec<f32> = (0..b)
        .flat_map(|_| (0..t).map(|f| if f < n_cond { 1.0 } else { 0.0 }))
        .collect();
    let cond_mask = Tensor::from_vec(mask_v, (b, t), dev)?;
    let sigmas = euler_sigmas(steps, shift);
    let target = euler_integrate(
        noise,
        &sigmas,
        |x, s| {
            let latents = Tensor::cat(&[cond, x], 2)?;
            let sig: Vec<f32> = (0..b)
                .flat_map(|_| (0..t).map(|f| if f < n_cond { 0.0 } else { s as f32 }))
                .collect();
            let sigma = Tensor::from_vec(sig, (b, t), dev)?;
            let inp = DitInput {
                latents: &latents,
                cond_mask: &cond_mask,
                sigma: &sigma,
                positions: &positions,
                text,
                actions,
                routed_scale: 1.0,
            };
            let out = model.forward(&inp, ModelAttention::Full(None))?;
            Ok(out.velocity.narrow(2, n_cond, t_tar)?)
        },
        check,
    )?;
    Ok(Tensor::cat(&[cond, &target], 2)?)
}
