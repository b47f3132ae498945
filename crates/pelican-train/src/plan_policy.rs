//! A small learnable stochastic policy that acts on the frames it sees, and its three updates:
//! supervised (behaviour cloning of a demo checkpoint), GRPO (report Sec. 4.8, Eq.
//! policy_improvement_grpo) and Iter-SFT (maximum likelihood on filtered rollouts). Used by
//! `pelican improve` (issue 18, item 3; docs/ARCHITECTURE.md, "Policy improvement").
//!
//! **Actions.** The policy commands pick-and-place in two chunks (`pelican_sim::targeted`):
//! from frame 0 it picks a grasp point, from frame 8 (after the grasp chunk; an imagined frame
//! inside the world model) a place point, both `(x, y)` in metres. Each phase's action is
//! Gaussian, `a ~ N(mu_phase(frame), diag(sigma_phase^2))`, with a state-independent learnable
//! `log sigma` per phase and axis: the log-probability GRPO needs is exact, and exploration
//! is what `sigma` says.
//!
//! **Network.** Three convolutions over the 64 x 64 frame (stride 2, 2, 1), a spatial soft-argmax
//! that turns each of the last layer's channels into the (x, y) image position it attends to,
//! then one two-layer head per phase. Keypoints suit the job (find the cube, find the plate)
//! and keep the network at about 20 k parameters, so thousands of updates fit in minutes on a
//! CPU. Outputs are scaled into metres by a fixed affine map (`centre + scale * out`) fitted to
//! the supervised targets, so the heads start near the data.

use std::path::Path;

use candle_core::{D, DType, Device, Tensor, Var};
use candle_nn::{Conv2d, Conv2dConfig, Init, Linear, Module, VarMap};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::grpo::{GrpoError, grpo_objective};
use crate::seeded_init::seeded_var_builder;
use crate::world_model::{AdamW, AdamWConfig};

/// Weights file of a saved policy.
pub const WEIGHTS_FILE: &str = "policy.safetensors";
/// Configuration file of a saved policy.
pub const CONFIG_FILE: &str = "policy.json";
/// Smallest `log sigma` an update may leave (1 mm): below it a Gaussian's log-density blows up
/// and GRPO's ratios with it.
pub const MIN_LOG_STD: f32 = -6.9;
/// Initial log inverse temperature of the keypoint softmax: sharp enough at the start that
/// each channel's attention follows its strongest response instead of averaging the frame.
const INITIAL_LOG_GAIN: f32 = 2.5;

/// Errors of the policy and its updates.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Optimiser(#[from] pelican_models::world_model::error::WorldModelError),
    #[error(transparent)]
    Grpo(#[from] GrpoError),
    /// Input of the wrong shape or content.
    #[error("`{field}`: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error("{path}: {reason}")]
    Io { path: String, reason: String },
}

type Result<T> = std::result::Result<T, PolicyError>;

fn invalid(field: &'static str, reason: impl Into<String>) -> PolicyError {
    PolicyError::Invalid {
        field,
        reason: reason.into(),
    }
}

/// The two decisions of an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Phase {
    /// The grasp point, from frame 0.
    Grasp,
    /// The place point, from the frame after the grasp chunk.
    Place,
}

impl Phase {
    pub const ALL: [Phase; 2] = [Phase::Grasp, Phase::Place];

    fn index(self) -> usize {
        match self {
            Phase::Grasp => 0,
            Phase::Place => 1,
        }
    }
}

/// One (x, y) pair per phase (grasp, place).
pub type PerPhase = [[f32; 2]; 2];

/// Sizes and output scaling of a [`PlanPolicy`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanPolicyConfig {
    /// Square frame size the policy sees.
    pub frame_size: usize,
    /// Channels of the three convolutions.
    pub channels: [usize; 3],
    /// Width of each phase head's hidden layer.
    pub hidden: usize,
    /// Output affine map into metres, per phase: `centre + scale * out`.
    pub centre: PerPhase,
    pub scale: PerPhase,
}

impl Default for PlanPolicyConfig {
    fn default() -> Self {
        Self {
            frame_size: 64,
            channels: [16, 32, 32],
            hidden: 64,
            centre: [[0.0; 2]; 2],
            scale: [[1.0; 2]; 2],
        }
    }
}

/// The policy: shared convolutional trunk, one Gaussian head per phase.
pub struct PlanPolicy {
    cfg: PlanPolicyConfig,
    varmap: VarMap,
    convs: [Conv2d; 3],
    heads: [(Linear, Linear); 2],
    log_std: Var,
    /// Log of the keypoint softmax's inverse temperature (learned).
    gain: Var,
    device: Device,
}

impl PlanPolicy {
    /// A fresh policy with weights drawn from `seed`.
    pub fn new(cfg: PlanPolicyConfig, seed: u64, device: &Device) -> Result<Self> {
        if cfg.frame_size < 8 || cfg.channels.contains(&0) || cfg.hidden == 0 {
            return Err(invalid(
                "policy",
                format!("frame_size >= 8 and non-zero channels and hidden needed, got {cfg:?}"),
            ));
        }
        let varmap = VarMap::new();
        let vb = seeded_var_builder(&varmap, seed, device);
        let conv = |i: usize, c_in: usize, k: usize, stride: usize| {
            let fan_in = (c_in * k * k) as f64;
            let vb = vb.pp(format!("conv{i}"));
            let weight =
                vb.get_with_hints((cfg.channels[i], c_in, k, k), "weight", he_normal(fan_in))?;
            let bias = vb.get_with_hints(cfg.channels[i], "bias", Init::Const(0.0))?;
            candle_core::Result::Ok(Conv2d::new(
                weight,
                Some(bias),
                Conv2dConfig {
                    padding: k / 2,
                    stride,
                    ..Conv2dConfig::default()
                },
            ))
        };
        let convs = [
            conv(0, 3, 5, 2)?,
            conv(1, cfg.channels[0], 3, 2)?,
            conv(2, cfg.channels[1], 3, 1)?,
        ];
        let keypoints = 2 * cfg.channels[2];
        let linear = |name: String, fan_in: usize, out: usize| {
            let vb = vb.pp(name);
            let weight = vb.get_with_hints((out, fan_in), "weight", he_normal(fan_in as f64))?;
            let bias = vb.get_with_hints(out, "bias", Init::Const(0.0))?;
            candle_core::Result::Ok(Linear::new(weight, Some(bias)))
        };
        let head = |name: &str| -> candle_core::Result<(Linear, Linear)> {
            Ok((
                linear(format!("{name}.0"), keypoints, cfg.hidden)?,
                linear(format!("{name}.1"), cfg.hidden, 2)?,
            ))
        };
        let heads = [head("grasp")?, head("place")?];
        let log_std = Var::from_tensor(&Tensor::full(-3f32, (2, 2), device)?)?;
        let gain = Var::from_tensor(&Tensor::full(INITIAL_LOG_GAIN, 1, device)?)?;
        {
            let mut data = varmap
                .data()
                .lock()
                .map_err(|_| invalid("policy", "variable map lock poisoned"))?;
            data.insert("log_std".into(), log_std.clone());
            data.insert("keypoint_log_gain".into(), gain.clone());
        }
        Ok(Self {
            cfg,
            varmap,
            convs,
            heads,
            log_std,
            gain,
            device: device.clone(),
        })
    }

    pub fn config(&self) -> &PlanPolicyConfig {
        &self.cfg
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Number of trainable values.
    pub fn parameter_count(&self) -> usize {
        self.vars().iter().map(|(_, v)| v.elem_count()).sum()
    }

    fn vars(&self) -> Vec<(String, Var)> {
        let mut vars: Vec<(String, Var)> = self
            .varmap
            .data()
            .lock()
            .map(|d| d.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars
    }

    /// Frames (RGB8, `frame_size` square, row-major) as the network's input `[B, 3, S, S]`.
    pub fn frames(&self, frames: &[&[u8]]) -> Result<Tensor> {
        let s = self.cfg.frame_size;
        let mut data = Vec::with_capacity(frames.len() * s * s * 3);
        for (i, f) in frames.iter().enumerate() {
            if f.len() != s * s * 3 {
                return Err(invalid(
                    "frames",
                    format!(
                        "frame {i} has {} bytes; the policy sees {s}x{s} RGB ({} bytes)",
                        f.len(),
                        s * s * 3
                    ),
                ));
            }
            data.extend_from_slice(f);
        }
        Ok(
            Tensor::from_vec(data, (frames.len(), s, s, 3), &self.device)?
                .to_dtype(DType::F32)?
                .affine(1.0 / 127.5, -1.0)?
                .permute((0, 3, 1, 2))?
                .contiguous()?,
        )
    }

    /// Mean action in metres, `[B, 2]`.
    pub fn mean(&self, frames: &Tensor, phase: Phase) -> Result<Tensor> {
        let mut x = frames.clone();
        for (i, conv) in self.convs.iter().enumerate() {
            x = conv.forward(&x)?;
            if i < 2 {
                x = x.relu()?;
            }
        }
        let (b, c, h, w) = x.dims4()?;
        let logits = x
            .reshape((b, c, h * w))?
            .broadcast_mul(&self.gain.as_tensor().exp()?)?;
        // The composed softmax: candle's fused `softmax_last_dim` has no backward pass, and the
        // trunk learns through this one.
        let attention = candle_nn::ops::softmax(&logits, D::Minus1)?;
        let (xs, ys) = grid(h, w, &self.device)?;
        let kx = attention.broadcast_mul(&xs)?.sum(D::Minus1)?;
        let ky = attention.broadcast_mul(&ys)?.sum(D::Minus1)?;
        let keypoints = Tensor::cat(&[kx, ky], 1)?;
        let (l1, l2) = &self.heads[phase.index()];
        let out = l2.forward(&l1.forward(&keypoints)?.relu()?)?;
        let p = phase.index();
        let centre = Tensor::new(&self.cfg.centre[p], &self.device)?;
        let scale = Tensor::new(&self.cfg.scale[p], &self.device)?;
        Ok(out.broadcast_mul(&scale)?.broadcast_add(&centre)?)
    }

    /// `log sigma` of a phase, `[2]`.
    pub fn log_std(&self, phase: Phase) -> Result<Tensor> {
        Ok(self.log_std.as_tensor().get(phase.index())?)
    }

    /// Log-density of `actions` (`[B, 2]`, metres) under the policy at `frames`, `[B]`.
    pub fn log_prob(&self, frames: &Tensor, phase: Phase, actions: &Tensor) -> Result<Tensor> {
        let mean = self.mean(frames, phase)?;
        let log_std = self.log_std(phase)?;
        gaussian_log_prob(actions, &mean, &log_std)
    }

    /// Draws one action per frame: `(actions, log-probabilities)`. The noise comes from `rng`,
    /// so the same seed gives the same draws.
    pub fn sample(
        &self,
        frames: &Tensor,
        phase: Phase,
        rng: &mut ChaCha8Rng,
    ) -> Result<(Vec<[f64; 2]>, Vec<f64>)> {
        let mean = self.mean(frames, phase)?.detach();
        let log_std = self.log_std(phase)?.detach();
        let b = mean.dim(0)?;
        let noise: Vec<f32> = (0..b * 2).map(|_| StandardNormal.sample(rng)).collect();
        let noise = Tensor::from_vec(noise, (b, 2), &self.device)?;
        let actions = mean.broadcast_add(&noise.broadcast_mul(&log_std.exp()?)?)?;
        let logp = gaussian_log_prob(&actions, &mean, &log_std)?.to_vec1::<f32>()?;
        let rows = actions.to_vec2::<f32>()?;
        Ok((
            rows.iter()
                .map(|r| [f64::from(r[0]), f64::from(r[1])])
                .collect(),
            logp.into_iter().map(f64::from).collect(),
        ))
    }

    /// The mean actions (the policy without exploration noise).
    pub fn act_mean(&self, frames: &Tensor, phase: Phase) -> Result<Vec<[f64; 2]>> {
        Ok(self
            .mean(frames, phase)?
            .to_vec2::<f32>()?
            .iter()
            .map(|r| [f64::from(r[0]), f64::from(r[1])])
            .collect())
    }

    /// Sets `log sigma` of a phase.
    pub fn set_log_std(&self, phase: Phase, values: [f32; 2]) -> Result<()> {
        let mut all = self.log_std.as_tensor().to_vec2::<f32>()?;
        all[phase.index()] = values.to_vec();
        let flat: Vec<f32> = all.into_iter().flatten().collect();
        self.log_std
            .set(&Tensor::from_vec(flat, (2, 2), &self.device)?)?;
        Ok(())
    }

    /// `sigma` of each phase in metres.
    pub fn stds(&self) -> Result<[[f64; 2]; 2]> {
        let v = self.log_std.as_tensor().exp()?.to_vec2::<f32>()?;
        Ok([
            [f64::from(v[0][0]), f64::from(v[0][1])],
            [f64::from(v[1][0]), f64::from(v[1][1])],
        ])
    }

    /// Writes `policy.json` and `policy.safetensors` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let io = |path: &Path, e: &dyn std::fmt::Display| PolicyError::Io {
            path: path.display().to_string(),
            reason: e.to_string(),
        };
        std::fs::create_dir_all(dir).map_err(|e| io(dir, &e))?;
        let config = dir.join(CONFIG_FILE);
        let text = serde_json::to_string_pretty(&self.cfg).map_err(|e| io(&config, &e))?;
        std::fs::write(&config, text).map_err(|e| io(&config, &e))?;
        self.varmap.save(dir.join(WEIGHTS_FILE))?;
        Ok(())
    }

    /// Reads a policy written by [`PlanPolicy::save`].
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let config = dir.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&config).map_err(|e| PolicyError::Io {
            path: config.display().to_string(),
            reason: e.to_string(),
        })?;
        let cfg: PlanPolicyConfig = serde_json::from_str(&text).map_err(|e| PolicyError::Io {
            path: config.display().to_string(),
            reason: e.to_string(),
        })?;
        let mut policy = Self::new(cfg, 0, device)?;
        policy.varmap.load(dir.join(WEIGHTS_FILE))?;
        Ok(policy)
    }

    /// A copy with its own variables (the frozen behaviour policy of a GRPO iteration, or a
    /// method's own starting point).
    pub fn duplicate(&self) -> Result<Self> {
        let copy = Self::new(self.cfg.clone(), 0, &self.device)?;
        let source = self.vars();
        let data = copy
            .varmap
            .data()
            .lock()
            .map_err(|_| invalid("policy", "variable map lock poisoned"))?;
        for (name, var) in &source {
            if let Some(target) = data.get(name) {
                target.set(&var.as_tensor().copy()?)?;
            }
        }
        drop(data);
        Ok(copy)
    }
}

/// Whether a variable belongs to the convolutional trunk (convolutions and keypoint gain).
fn is_trunk(name: &str) -> bool {
    name.starts_with("conv") || name == "keypoint_log_gain"
}

/// He initialisation for a ReLU layer of `fan_in` inputs.
fn he_normal(fan_in: f64) -> Init {
    Init::Randn {
        mean: 0.0,
        stdev: (2.0 / fan_in).sqrt(),
    }
}

/// Image coordinates in [-1, 1] of an `h x w` grid, flattened row-major: `(xs, ys)`, `[h*w]`.
fn grid(h: usize, w: usize, device: &Device) -> Result<(Tensor, Tensor)> {
    let coord = |i: usize, n: usize| -> f32 {
        if n == 1 {
            0.0
        } else {
            2.0 * i as f32 / (n - 1) as f32 - 1.0
        }
    };
    let xs: Vec<f32> = (0..h * w).map(|k| coord(k % w, w)).collect();
    let ys: Vec<f32> = (0..h * w).map(|k| coord(k / w, h)).collect();
    Ok((
        Tensor::from_vec(xs, h * w, device)?,
        Tensor::from_vec(ys, h * w, device)?,
    ))
}

/// `sum_d log N(a_d; mu_d, sigma_d^2)` per row: `[B]`.
fn gaussian_log_prob(actions: &Tensor, mean: &Tensor, log_std: &Tensor) -> Result<Tensor> {
    let z = actions
        .sub(mean)?
        .broadcast_div(&log_std.exp()?.unsqueeze(0)?)?;
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    let per_dim = (z.sqr()?.affine(-0.5, -half_log_2pi)?).broadcast_sub(&log_std.unsqueeze(0)?)?;
    Ok(per_dim.sum(1)?)
}

/// Supervised examples of one phase: frames (RGB8) and the actions taken on them (metres).
#[derive(Debug, Clone, Default)]
pub struct PhaseExamples {
    pub frames: Vec<Vec<u8>>,
    pub actions: Vec<[f64; 2]>,
}

/// Settings of [`fit_supervised`].
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SupervisedConfig {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
}

/// What supervised fitting reached.
#[derive(Debug, Clone, Serialize)]
pub struct SupervisedFit {
    /// Mean squared error of the means (m^2) per phase, over all examples, at the end.
    pub mse: [f64; 2],
    /// The fitted `sigma` per phase and axis (m): the residual spread.
    pub sigma: [[f64; 2]; 2],
    /// Loss every 50 steps.
    pub curve: Vec<(usize, f64)>,
}

/// The output affine map that puts a fresh head's outputs on the data: per phase, the mean and
/// spread of the supervised actions.
pub fn output_map(examples: &[PhaseExamples; 2]) -> Result<(PerPhase, PerPhase)> {
    let mut centre = [[0f32; 2]; 2];
    let mut scale = [[1f32; 2]; 2];
    for (p, ex) in examples.iter().enumerate() {
        if ex.actions.len() < 2 {
            return Err(invalid(
                "examples",
                "each phase needs at least 2 supervised actions",
            ));
        }
        let n = ex.actions.len() as f64;
        for d in 0..2 {
            let m = ex.actions.iter().map(|a| a[d]).sum::<f64>() / n;
            let v = ex.actions.iter().map(|a| (a[d] - m).powi(2)).sum::<f64>() / n;
            centre[p][d] = m as f32;
            scale[p][d] = v.sqrt().max(1e-3) as f32;
        }
    }
    Ok((centre, scale))
}

/// Behaviour cloning: the means regress the examples' actions (squared error, both phases in
/// every step), then each phase's `sigma` is set to the residual spread per axis — the
/// maximum-likelihood Gaussian around the fitted means.
pub fn fit_supervised(
    policy: &PlanPolicy,
    examples: &[PhaseExamples; 2],
    cfg: &SupervisedConfig,
) -> Result<SupervisedFit> {
    if cfg.steps == 0 || cfg.batch == 0 {
        return Err(invalid("supervised", "steps and batch must be above 0"));
    }
    let mut opt = AdamW::new(
        policy.vars(),
        AdamWConfig {
            lr: cfg.lr,
            weight_decay: 0.0,
            warmup_steps: 0,
            max_grad_norm: 0.0,
            ..AdamWConfig::default()
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut curve = Vec::new();
    for step in 0..cfg.steps {
        // Cosine decay to zero: the labels are a noisy policy's, and a decaying step lets the
        // means settle on their average instead of chasing the last batches.
        let progress = step as f64 / cfg.steps as f64;
        opt.set_lr(cfg.lr * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos()));
        let mut loss = Tensor::zeros((), DType::F32, policy.device())?;
        for phase in Phase::ALL {
            let ex = &examples[phase.index()];
            let idx: Vec<usize> = (0..cfg.batch)
                .map(|_| rand::Rng::random_range(&mut rng, 0..ex.actions.len()))
                .collect();
            let frames: Vec<&[u8]> = idx.iter().map(|&i| ex.frames[i].as_slice()).collect();
            let x = policy.frames(&frames)?;
            let target = actions_tensor(idx.iter().map(|&i| ex.actions[i]), policy.device())?;
            let mean = policy.mean(&x, phase)?;
            // Squared error in units of the output scale, so both axes and phases weigh alike.
            let scale = Tensor::new(&policy.cfg.scale[phase.index()], policy.device())?;
            let err = mean.sub(&target)?.broadcast_div(&scale)?;
            loss = (loss + err.sqr()?.mean_all()?)?;
        }
        let grads = loss.backward()?;
        opt.step(&grads)?;
        if step % 50 == 0 || step + 1 == cfg.steps {
            curve.push((step, f64::from(loss.to_scalar::<f32>()?)));
        }
    }
    let mut mse = [0.0; 2];
    for phase in Phase::ALL {
        let ex = &examples[phase.index()];
        let mut sq = [0f64; 2];
        for chunk in (0..ex.actions.len()).collect::<Vec<_>>().chunks(256) {
            let frames: Vec<&[u8]> = chunk.iter().map(|&i| ex.frames[i].as_slice()).collect();
            let means = policy.act_mean(&policy.frames(&frames)?, phase)?;
            for (m, &i) in means.iter().zip(chunk) {
                for d in 0..2 {
                    sq[d] += (m[d] - ex.actions[i][d]).powi(2);
                }
            }
        }
        let n = ex.actions.len() as f64;
        mse[phase.index()] = (sq[0] + sq[1]) / n;
        let sigma = [(sq[0] / n).sqrt(), (sq[1] / n).sqrt()];
        policy.set_log_std(
            phase,
            [
                sigma[0].max(1e-3).ln() as f32,
                sigma[1].max(1e-3).ln() as f32,
            ],
        )?;
    }
    Ok(SupervisedFit {
        mse,
        sigma: policy.stds()?,
        curve,
    })
}

fn actions_tensor(actions: impl Iterator<Item = [f64; 2]>, device: &Device) -> Result<Tensor> {
    let flat: Vec<f32> = actions.flat_map(|a| [a[0] as f32, a[1] as f32]).collect();
    let n = flat.len() / 2;
    Ok(Tensor::from_vec(flat, (n, 2), device)?)
}

/// One decision of a rollout as the update sees it: the frame, the action and the behaviour
/// policy's log-probability of it.
#[derive(Debug, Clone)]
pub struct Decision {
    pub frame: Vec<u8>,
    pub action: [f64; 2],
    pub old_log_prob: f64,
}

/// A rollout's two decisions (grasp, place) and its advantage (GRPO) or selection (SFT).
#[derive(Debug, Clone)]
pub struct TrajectorySample {
    pub decisions: [Decision; 2],
    pub advantage: f64,
}

/// Settings of the policy updates.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct UpdateConfig {
    pub lr: f64,
    /// Gradient steps per batch of rollouts (each over the whole batch).
    pub epochs: usize,
    pub eps_low: f64,
    pub eps_high: f64,
    /// Whether the updates also move the convolutional trunk (its keypoints); when false only
    /// the two heads and `log sigma` learn, so a few noisy rollouts cannot undo the
    /// perception that cloning taught.
    pub train_trunk: bool,
}

/// The learner: a policy and its optimiser state across iterations.
pub struct PolicyLearner {
    pub policy: PlanPolicy,
    opt: AdamW,
    cfg: UpdateConfig,
}

/// What one update did.
#[derive(Debug, Clone, Serialize)]
pub struct UpdateStats {
    /// Objective (GRPO) or mean log-likelihood (SFT) before the first step and after the last.
    pub before: f64,
    pub after: f64,
    /// Fraction of (trajectory, chunk) ratios outside the clip range after the last step (GRPO).
    pub clipped: f64,
}

impl PolicyLearner {
    pub fn new(policy: PlanPolicy, cfg: UpdateConfig) -> Result<Self> {
        if cfg.epochs == 0 || !(cfg.lr.is_finite() && cfg.lr > 0.0) {
            return Err(invalid("update", "epochs above 0 and a positive lr needed"));
        }
        let vars = policy
            .vars()
            .into_iter()
            .filter(|(name, _)| cfg.train_trunk || !is_trunk(name))
            .collect();
        let opt = AdamW::new(
            vars,
            AdamWConfig {
                lr: cfg.lr,
                weight_decay: 0.0,
                warmup_steps: 0,
                max_grad_norm: 1.0,
                ..AdamWConfig::default()
            },
        )?;
        Ok(Self { policy, opt, cfg })
    }

    fn batch(&self, samples: &[TrajectorySample], phase: Phase) -> Result<(Tensor, Tensor)> {
        let p = phase.index();
        let frames: Vec<&[u8]> = samples
            .iter()
            .map(|s| s.decisions[p].frame.as_slice())
            .collect();
        Ok((
            self.policy.frames(&frames)?,
            actions_tensor(
                samples.iter().map(|s| s.decisions[p].action),
                self.policy.device(),
            )?,
        ))
    }

    /// Both phases' frames and actions of `samples`; at least one sample.
    fn inputs(&self, samples: &[TrajectorySample]) -> Result<[(Tensor, Tensor); 2]> {
        if samples.is_empty() {
            return Err(invalid("samples", "an update needs at least one rollout"));
        }
        Ok([
            self.batch(samples, Phase::Grasp)?,
            self.batch(samples, Phase::Place)?,
        ])
    }

    /// `[K, 2]` log-probabilities of the samples' actions under the current policy.
    fn log_probs(&self, inputs: &[(Tensor, Tensor); 2]) -> Result<Tensor> {
        let cols = Phase::ALL
            .iter()
            .map(|&ph| {
                let (x, a) = &inputs[ph.index()];
                self.policy.log_prob(x, ph, a)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Tensor::stack(&cols, 1)?)
    }

    fn clamp_log_std(&self) -> Result<()> {
        let t = self.policy.log_std.as_tensor().clamp(MIN_LOG_STD, 0.0)?;
        self.policy.log_std.set(&t)?;
        Ok(())
    }

    /// `epochs` steps of gradient ascent on the clipped GRPO objective (report Sec. 4.8) over
    /// `samples`, every chunk of a trajectory sharing its advantage.
    pub fn grpo_step(&mut self, samples: &[TrajectorySample]) -> Result<UpdateStats> {
        let inputs = self.inputs(samples)?;
        let k = samples.len();
        let old: Vec<f32> = samples
            .iter()
            .flat_map(|s| s.decisions.iter().map(|d| d.old_log_prob as f32))
            .collect();
        let old = Tensor::from_vec(old, (k, 2), self.policy.device())?;
        let adv: Vec<f32> = samples.iter().map(|s| s.advantage as f32).collect();
        let adv = Tensor::from_vec(adv, k, self.policy.device())?;
        let mut before = f64::NAN;
        for epoch in 0..self.cfg.epochs {
            let lp = self.log_probs(&inputs)?;
            let objective = grpo_objective(&lp, &old, &adv, self.cfg.eps_low, self.cfg.eps_high)?;
            if epoch == 0 {
                before = f64::from(objective.to_scalar::<f32>()?);
            }
            let grads = objective.neg()?.backward()?;
            self.opt.step(&grads)?;
            self.clamp_log_std()?;
        }
        let lp = self.log_probs(&inputs)?;
        let after = f64::from(
            grpo_objective(&lp, &old, &adv, self.cfg.eps_low, self.cfg.eps_high)?
                .to_scalar::<f32>()?,
        );
        let ratio = lp.sub(&old)?.exp()?.flatten_all()?.to_vec1::<f32>()?;
        let (lo, hi) = (1.0 - self.cfg.eps_low, 1.0 + self.cfg.eps_high);
        let clipped = ratio
            .iter()
            .filter(|&&r| f64::from(r) < lo || f64::from(r) > hi)
            .count() as f64
            / ratio.len() as f64;
        Ok(UpdateStats {
            before,
            after,
            clipped,
        })
    }

    /// `epochs` steps of maximum likelihood on `samples` (Iter-SFT on the rollouts a filter
    /// kept; advantages are ignored).
    pub fn sft_step(&mut self, samples: &[TrajectorySample]) -> Result<UpdateStats> {
        let inputs = self.inputs(samples)?;
        let mut before = f64::NAN;
        for epoch in 0..self.cfg.epochs {
            let ll = self.log_probs(&inputs)?.sum(1)?.mean_all()?;
            if epoch == 0 {
                before = f64::from(ll.to_scalar::<f32>()?);
            }
            let grads = ll.neg()?.backward()?;
            self.opt.step(&grads)?;
            self.clamp_log_std()?;
        }
        let after = f64::from(
            self.log_probs(&inputs)?
                .sum(1)?
                .mean_all()?
                .to_scalar::<f32>()?,
        );
        Ok(UpdateStats {
            before,
            after,
            clipped: 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> PlanPolicy {
        PlanPolicy::new(
            PlanPolicyConfig {
                frame_size: 16,
                channels: [4, 4, 4],
                hidden: 8,
                ..PlanPolicyConfig::default()
            },
            7,
            &Device::Cpu,
        )
        .unwrap()
    }

    fn frame(v: u8) -> Vec<u8> {
        (0..16 * 16 * 3)
            .map(|i| (i as u8).wrapping_mul(v))
            .collect()
    }

    /// The log-density is the closed-form diagonal Gaussian's.
    #[test]
    fn log_prob_is_the_diagonal_gaussian_density() {
        let p = tiny();
        p.set_log_std(Phase::Place, [-2.0, -1.0]).unwrap();
        let f = frame(3);
        let x = p.frames(&[&f]).unwrap();
        let mean = p.act_mean(&x, Phase::Place).unwrap()[0];
        let a = [mean[0] + 0.1, mean[1] - 0.3];
        let lp = p
            .log_prob(
                &x,
                Phase::Place,
                &actions_tensor([a].into_iter(), &Device::Cpu).unwrap(),
            )
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()[0];
        let (s0, s1) = ((-2f64).exp(), (-1f64).exp());
        let expected = -0.5 * (0.1 / s0).powi(2)
            - s0.ln()
            - 0.5 * (0.3 / s1).powi(2)
            - s1.ln()
            - (2.0 * std::f64::consts::PI).ln();
        assert!(
            (f64::from(lp) - expected).abs() < 1e-4,
            "{lp} vs {expected}"
        );
    }

    /// Same seed, same draws; a sample's reported log-probability is the density's.
    #[test]
    fn sampling_is_seeded_and_reports_its_log_probability() {
        let p = tiny();
        let f = frame(5);
        let x = p.frames(&[&f, &f]).unwrap();
        let (a1, l1) = p
            .sample(&x, Phase::Grasp, &mut ChaCha8Rng::seed_from_u64(1))
            .unwrap();
        let (a2, _) = p
            .sample(&x, Phase::Grasp, &mut ChaCha8Rng::seed_from_u64(1))
            .unwrap();
        let (a3, _) = p
            .sample(&x, Phase::Grasp, &mut ChaCha8Rng::seed_from_u64(2))
            .unwrap();
        assert_eq!(a1, a2);
        assert_ne!(a1, a3);
        let lp = p
            .log_prob(
                &x,
                Phase::Grasp,
                &actions_tensor(a1.iter().copied(), &Device::Cpu).unwrap(),
            )
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        for (a, b) in lp.iter().zip(&l1) {
            assert!((f64::from(*a) - b).abs() < 1e-4);
        }
    }

    /// GRPO moves probability towards the rollout with the positive advantage: after the
    /// update its chunks are likelier and the other's less likely.
    #[test]
    fn grpo_raises_the_advantaged_rollout_and_lowers_the_other() {
        let p = tiny();
        let f = frame(2);
        let x = p.frames(&[&f]).unwrap();
        let m = [
            p.act_mean(&x, Phase::Grasp).unwrap()[0],
            p.act_mean(&x, Phase::Place).unwrap()[0],
        ];
        let sigma = p.stds().unwrap();
        let decision = |ph: usize, sign: f64| {
            let action = [m[ph][0] + sign * sigma[ph][0], m[ph][1]];
            let lp = p
                .log_prob(
                    &x,
                    Phase::ALL[ph],
                    &actions_tensor([action].into_iter(), &Device::Cpu).unwrap(),
                )
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()[0];
            Decision {
                frame: f.clone(),
                action,
                old_log_prob: f64::from(lp),
            }
        };
        let good = TrajectorySample {
            decisions: [decision(0, 1.0), decision(1, 1.0)],
            advantage: 1.0,
        };
        let bad = TrajectorySample {
            decisions: [decision(0, -1.0), decision(1, -1.0)],
            advantage: -1.0,
        };
        let samples = vec![good.clone(), bad.clone()];
        let mut learner = PolicyLearner::new(
            p,
            UpdateConfig {
                lr: 1e-3,
                epochs: 3,
                eps_low: 0.2,
                eps_high: 0.28,
                train_trunk: false,
            },
        )
        .unwrap();
        let stats = learner.grpo_step(&samples).unwrap();
        assert!(stats.after > stats.before, "{stats:?}");
        let lp = learner.log_probs(&learner.inputs(&samples).unwrap());
        let lp = lp.unwrap().to_vec2::<f32>().unwrap();
        for (h, (g, b)) in good.decisions.iter().zip(&bad.decisions).enumerate() {
            assert!(f64::from(lp[0][h]) > g.old_log_prob);
            assert!(f64::from(lp[1][h]) < b.old_log_prob);
        }
    }

    /// Supervised fitting finds a constant target and sets sigma to the residual spread.
    #[test]
    fn supervised_fitting_learns_a_target_and_its_spread() {
        let mut ex = PhaseExamples::default();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for i in 0..64 {
            let n: f64 = StandardNormal.sample(&mut rng);
            ex.frames.push(frame(i as u8));
            ex.actions.push([0.5 + 0.01 * n, -0.2]);
        }
        let examples = [ex.clone(), ex];
        let (centre, scale) = output_map(&examples).unwrap();
        assert!(
            (centre[0][0] - 0.5).abs() < 0.01 && scale[0][0] < 0.02,
            "{centre:?} {scale:?}"
        );
        let p = PlanPolicy::new(
            PlanPolicyConfig {
                centre,
                scale,
                ..tiny().config().clone()
            },
            7,
            &Device::Cpu,
        )
        .unwrap();
        let fit = fit_supervised(
            &p,
            &examples,
            &SupervisedConfig {
                steps: 300,
                batch: 16,
                lr: 1e-2,
                seed: 0,
            },
        )
        .unwrap();
        let x = p.frames(&[&examples[0].frames[0]]).unwrap();
        let m = p.act_mean(&x, Phase::Grasp).unwrap()[0];
        assert!(
            (m[0] - 0.5).abs() < 0.01 && (m[1] + 0.2).abs() < 0.01,
            "{m:?}"
        );
        assert!(fit.sigma[0][0] < 0.03, "{:?}", fit.sigma);
    }

    #[test]
    fn a_saved_policy_loads_with_the_same_outputs() {
        let p = tiny();
        p.set_log_std(Phase::Grasp, [-1.5, -2.5]).unwrap();
        let dir = tempfile::tempdir().unwrap();
        p.save(dir.path()).unwrap();
        let q = PlanPolicy::load(dir.path(), &Device::Cpu).unwrap();
        let f = frame(9);
        let x = p.frames(&[&f]).unwrap();
        assert_eq!(
            p.act_mean(&x, Phase::Place).unwrap(),
            q.act_mean(&x, Phase::Place).unwrap()
        );
        assert_eq!(p.stds().unwrap(), q.stds().unwrap());
        let e = p.frames(&[&f[..10]]).unwrap_err();
        assert!(e.to_string().contains("frames"), "{e}");
    }

    /// Every variable a phase uses gets a gradient through the keypoint softmax, the trunk
    /// included; the other phase's head gets none.
    #[test]
    fn every_layer_of_a_phase_gets_gradients() {
        let p = tiny();
        let f = frame(7);
        let x = p.frames(&[&f]).unwrap();
        let actions = actions_tensor([[0.3, -0.1]].into_iter(), &Device::Cpu).unwrap();
        let loss = p
            .log_prob(&x, Phase::Grasp, &actions)
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = loss.backward().unwrap();
        for (name, var) in p.vars() {
            let g = grads.get(var.as_tensor()).map(|g| {
                g.abs()
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
            });
            if name.starts_with("place") {
                assert!(g.is_none(), "{name}");
            } else {
                assert!(g.is_some_and(|g| g > 0.0), "{name}: {g:?}");
            }
        }
    }
}
