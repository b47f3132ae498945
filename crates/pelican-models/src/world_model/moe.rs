//! Sparse MoE feed-forward of every main DiT block (report Sec. 3.3, eq:router, eq:moe,
//! eq:moe_balance): 1 shared + `N_r` routed GELU experts, sigmoid token-choice top-`K_r`
//! routing whose selection bias changes only the choice, mixture weights from the unbiased
//! affinities normalised over the chosen experts and scaled by `kappa_r`, and a routed-branch
//! multiplier `s_r`.

use candle_core::{D, DType, Tensor};

use super::config::MoeConfig;
use super::error::Result;
use super::params::{Init, Params};
use crate::ops::{Linear, gelu};

/// Two-layer GELU feed-forward without biases (Cosmos `GPT2FeedForward`).
#[derive(Clone, Debug)]
pub struct Ffn {
    fc1: Linear,
    fc2: Linear,
}

impl Ffn {
    pub fn new(p: &Params, d: usize, hidden: usize) -> Result<Self> {
        Ok(Self {
            fc1: p.linear("layer1", d, hidden, false, Init::TruncNormalFanIn)?,
            fc2: p.linear("layer2", hidden, d, false, Init::TruncNormalFanIn)?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.fc2.forward(&gelu(&self.fc1.forward(x)?)?)?)
    }

    /// `(W1 [hidden, D], W2 [D, hidden])`.
    pub fn weights(&self) -> (&Tensor, &Tensor) {
        (self.fc1.weight(), self.fc2.weight())
    }
}

/// How routed experts are evaluated. Both give the same result (the mixture weight of an
/// unselected expert is exactly zero); they differ in cost.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dispatch {
    /// Each expert runs only on its tokens (`index_select` / `index_add`): `K_r / N_r` of the
    /// routed FLOPs, about six tensor ops per expert.
    Sparse,
    /// All experts run on all tokens as two batched GEMMs: `N_r / K_r` times the routed FLOPs
    /// but a handful of ops, which wins when passes are small and op overhead dominates
    /// (streaming chunks on CPU).
    Dense,
}

/// Extra FLOPs that [`Dispatch::Dense`] may spend to save the sparse path's per-expert op
/// overhead (about eight experts x six ops of some tens of microseconds on CPU, i.e. the
/// time of ~16 MFLOP at this machine's effective 10-20 GFLOP/s).
pub const DENSE_DISPATCH_EXTRA_FLOPS: usize = 16_000_000;

/// The routing decision for a set of tokens.
#[derive(Clone, Debug)]
pub struct Routing {
    /// `rho = sigmoid(W_r u)`, `[N, N_r]` (carries gradient).
    pub affinities: Tensor,
    /// Chosen experts per token (`K_r` each), from `rho + b`.
    pub selected: Vec<Vec<u32>>,
    /// `[N, N_r]` mixture weights, zero off the selection, `kappa * rho_i / sum_J rho_j` on it.
    pub weights: Tensor,
}

/// Routing statistics of one MoE layer for one forward pass.
#[derive(Clone, Debug)]
pub struct LayerRoutingStats {
    /// Tokens assigned to each routed expert.
    pub counts: Vec<u64>,
    /// `N_r * sum_i f_i P_i` of this layer (differentiable through `P_i`).
    pub balance_term: Tensor,
}

#[derive(Clone, Debug)]
pub struct Moe {
    router: Tensor,
    bias: candle_core::Var,
    shared: Vec<Ffn>,
    routed: Vec<Ffn>,
    cfg: MoeConfig,
}

impl Moe {
    pub fn new(p: &Params, d: usize, cfg: &MoeConfig) -> Result<Self> {
        let shared = (0..cfg.num_shared)
            .map(|i| Ffn::new(&p.pp(format!("shared.{i}")), d, cfg.expert_hidden))
            .collect::<Result<Vec<_>>>()?;
        let routed = (0..cfg.num_routed)
            .map(|i| Ffn::new(&p.pp(format!("routed.{i}")), d, cfg.expert_hidden))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            router: p.get(
                "router.weight",
                &[cfg.num_routed, d],
                Init::TruncNormalFanIn,
            )?,
            bias: p.buffer_var("selection_bias", &[cfg.num_routed])?,
            shared,
            routed,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &MoeConfig {
        &self.cfg
    }

    /// The selection-bias buffer `b_r` (non-gradient state).
    pub fn selection_bias(&self) -> &Tensor {
        self.bias.as_tensor()
    }

    /// eq:router for `u [N, D]`.
    pub fn route(&self, u: &Tensor) -> Result<Routing> {
        let nr = self.cfg.num_routed;
        let k = self.cfg.top_k;
        let rho = candle_nn::ops::sigmoid(&u.matmul(&self.router.t()?)?)?;
        let scores = rho
            .detach()
            .broadcast_add(&self.bias.as_tensor().detach())?;
        let order = scores
            .arg_sort_last_dim(false)?
            .narrow(1, 0, k)?
            .to_dtype(DType::U32)?;
        let selected: Vec<Vec<u32>> = order.to_vec2::<u32>()?;
        let n = selected.len();
        let mut mask = vec![0f32; n * nr];
        for (row, sel) in selected.iter().enumerate() {
            for &e in sel {
                mask[row * nr + e as usize] = 1.0;
            }
        }
        let mask = Tensor::from_vec(mask, (n, nr), u.device())?;
        let masked = (&rho * &mask)?;
        let denom = masked.sum_keepdim(D::Minus1)?;
        let weights = masked
            .broadcast_div(&denom)?
            .affine(self.cfg.route_scale, 0.0)?;
        Ok(Routing {
            affinities: rho,
            selected,
            weights,
        })
    }

    /// eq:moe: `shared(u) + s_r * sum_J g_i E_i(u)` for `u [N, D]`, plus this layer's
    /// routing statistics. Dispatch is dense when that costs at most
    /// [`DENSE_DISPATCH_EXTRA_FLOPS`] more than sparse, sparse otherwise.
    pub fn forward(&self, u: &Tensor, routed_scale: f64) -> Result<(Tensor, LayerRoutingStats)> {
        let (n, d) = u.dims2()?;
        let unselected = self.cfg.num_routed - self.cfg.top_k;
        let extra = n * unselected * 4 * d * self.cfg.expert_hidden;
        let dispatch = if extra <= DENSE_DISPATCH_EXTRA_FLOPS {
            Dispatch::Dense
        } else {
            Dispatch::Sparse
        };
        self.forward_with(u, routed_scale, dispatch)
    }

    /// [`Moe::forward`] with an explicit dispatch strategy.
    pub fn forward_with(
        &self,
        u: &Tensor,
        routed_scale: f64,
        dispatch: Dispatch,
    ) -> Result<(Tensor, LayerRoutingStats)> {
        let (n, d) = u.dims2()?;
        let nr = self.cfg.num_routed;
        let routing = self.route(u)?;
        let mut per_expert: Vec<Vec<u32>> = vec![Vec::new(); nr];
        for (row, sel) in routing.selected.iter().enumerate() {
            for &e in sel {
                per_expert[e as usize].push(row as u32);
            }
        }
        let mut shared_out: Option<Tensor> = None;
        for e in &self.shared {
            let y = e.forward(u)?;
            shared_out = Some(match shared_out {
                Some(s) => (s + y)?,
                None => y,
            });
        }
        let mut routed_out = Tensor::zeros((n, d), u.dtype(), u.device())?;
        if routed_scale != 0.0 && dispatch == Dispatch::Dense {
            routed_out = self.dense_routed(u, &routing.weights)?;
        } else if routed_scale != 0.0 {
            for (i, rows) in per_expert.iter().enumerate() {
                if rows.is_empty() {
                    continue;
                }
                let idx = Tensor::new(rows.as_slice(), u.device())?;
                let x_i = u.index_select(&idx, 0)?;
                let w_i = routing
                    .weights
                    .narrow(1, i, 1)?
                    .contiguous()?
                    .index_select(&idx, 0)?;
                let y_i = self.routed[i].forward(&x_i)?.broadcast_mul(&w_i)?;
                routed_out = routed_out.index_add(&idx, &y_i, 0)?;
            }
        }
        let out = match shared_out {
            Some(s) => (s + routed_out.affine(routed_scale, 0.0)?)?,
            None => routed_out.affine(routed_scale, 0.0)?,
        };
        let counts: Vec<u64> = per_expert.iter().map(|r| r.len() as u64).collect();
        let balance_term = self.balance_term(&routing.affinities, &counts)?;
        Ok((
            out,
            LayerRoutingStats {
                counts,
                balance_term,
            },
        ))
    }

    /// `sum_i g_i E_i(u)` with every expert on every token: `[N, N_r h]` then `[N_r, N, D]`.
    fn dense_routed(&self, u: &Tensor, weights: &Tensor) -> Result<Tensor> {
        let n = u.dim(0)?;
        let nr = self.routed.len();
        let h = self.cfg.expert_hidden;
        let w1: Vec<&Tensor> = self.routed.iter().map(|e| e.weights().0).collect();
        let w2t: Vec<Tensor> = self
            .routed
            .iter()
            .map(|e| e.weights().1.t())
            .collect::<candle_core::Result<_>>()?;
        let hidden = gelu(&u.matmul(&Tensor::cat(&w1, 0)?.t()?)?)?; // [N, N_r h]
        let hidden = hidden.reshape((n, nr, h))?.transpose(0, 1)?.contiguous()?; // [N_r, N, h]
        let y = hidden.matmul(&Tensor::stack(&w2t, 0)?.contiguous()?)?; // [N_r, N, D]
        let g = weights.t()?.contiguous()?.unsqueeze(2)?; // [N_r, N, 1]
        Ok(y.broadcast_mul(&g)?.sum(0)?)
    }

    /// `N_r * sum_i f_i P_i` with `f_i = count_i / (N K)` (constant) and
    /// `P_i = mean_n rho_i / sum_j rho_j` (differentiable).
    fn balance_term(&self, rho: &Tensor, counts: &[u64]) -> Result<Tensor> {
        let n = rho.dim(0)?;
        let nr = self.cfg.num_routed;
        let total = (n * self.cfg.top_k).max(1) as f32;
        let f: Vec<f32> = counts.iter().map(|&c| c as f32 / total).collect();
        let f = Tensor::from_vec(f, nr, rho.device())?;
        let p = rho.broadcast_div(&rho.sum_keepdim(D::Minus1)?)?.mean(0)?;
        Ok((p * f)?.sum_all()?.affine(nr as f64, 0.0)?)
    }

    /// Sign update of the selection bias from per-expert token counts:
    /// `b_i += rate * sign(mean(c) - c_i)` (Megatron / DeepSeek-V3).
    pub fn update_bias(&self, counts: &[u64]) -> Result<()> {
        let bias_var = &self.bias;
        let mean = counts.iter().sum::<u64>() as f64 / counts.len().max(1) as f64;
        let rate = self.cfg.bias_update_rate;
        let delta: Vec<f32> = counts
            .iter()
            .map(|&c| {
                let diff = mean - c as f64;
                (rate
                    * if diff > 0.0 {
                        1.0
                    } else if diff < 0.0 {
                        -1.0
                    } else {
                        0.0
                    }) as f32
            })
            .collect();
        let delta = Tensor::from_vec(delta, counts.len(), bias_var.device())?;
        bias_var.set(&(bias_var.as_tensor() + delta)?)?;
        Ok(())
    }
}

/// The linear `s_r(q)` ramp: 0 at iteration 0, 1 from `ramp_steps` on.
pub fn routed_ramp(step: u64, ramp_steps: u64) -> f64 {
    if ramp_steps == 0 {
        1.0
    } else {
        (step as f64 / ramp_steps as f64).min(1.0)
    }
}
