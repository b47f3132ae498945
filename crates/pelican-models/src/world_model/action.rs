//! Action-value pathway (report Sec. 3.3, eq:action_state_delta, eq:action_chunk_encoding,
//! eq:action_film).
//!
//! `s = a_0`, `delta_t = (a_t - a_{t-1}) * eta`; deltas are grouped in chunks of `r_t` (the
//! final chunk zero-padded), `M_state` and `M_delta` embed the state and chunk tokens, a
//! projector and a residual encoder give `E_val [B, T_lat, D]`, one token per latent frame
//! (broadcast over the spatial grid). Each odd block owns a residual adapter and a
//! zero-initialised scale/shift head, so a fresh pathway leaves the base model unchanged.

use candle_core::{D, Tensor};

use super::config::ActionConfig;
use super::error::{Result, input_err};
use super::params::{Init, Params};
use crate::ops::{Linear, gelu};

/// `Lin -> GELU -> Lin`.
#[derive(Clone, Debug)]
struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    fn new(p: &Params, i: usize, h: usize, o: usize) -> Result<Self> {
        Ok(Self {
            fc1: p.linear("fc1", i, h, true, Init::TruncNormalFanIn)?,
            fc2: p.linear("fc2", h, o, true, Init::TruncNormalFanIn)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(self.fc2.forward(&gelu(&self.fc1.forward(x)?)?)?)
    }
}

/// Number of latent frames (= action tokens) for `frames = T + 1` video frames.
pub fn latent_frames(frames: usize, temporal_factor: usize) -> usize {
    1 + (frames.saturating_sub(1)).div_ceil(temporal_factor)
}

/// Encodes action values into per-latent-frame embeddings `E_val`.
#[derive(Clone, Debug)]
pub struct ActionEncoder {
    state_mlp: Mlp,
    delta_mlp: Mlp,
    projector: Linear,
    residual: Vec<(Linear, Linear)>,
    eta: Tensor,
    cfg: ActionConfig,
}

impl ActionEncoder {
    pub fn new(p: &Params, d: usize, cfg: &ActionConfig) -> Result<Self> {
        let a = cfg.action_dim;
        let residual = (0..cfg.residual_layers)
            .map(|i| {
                let q = p.pp(format!("residual.{i}"));
                Ok((
                    q.linear("fc1", d, d, true, Init::TruncNormalFanIn)?,
                    q.linear("fc2", d, d, true, Init::TruncNormalFanIn)?,
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            state_mlp: Mlp::new(&p.pp("state_mlp"), a, cfg.mlp_hidden, d)?,
            delta_mlp: Mlp::new(
                &p.pp("delta_mlp"),
                a * cfg.temporal_factor,
                cfg.mlp_hidden,
                d,
            )?,
            projector: p.linear("projector", d, d, true, Init::TruncNormalFanIn)?,
            residual,
            eta: Tensor::from_vec(cfg.delta_scale.clone(), a, p.device())?,
            cfg: cfg.clone(),
        })
    }

    /// `actions [B, T + 1, action_dim] -> E_val [B, T_lat, D]`, `T_lat = 1 + ceil(T / r_t)`.
    pub fn forward(&self, actions: &Tensor) -> Result<Tensor> {
        let (b, frames, a) = actions.dims3()?;
        if a != self.cfg.action_dim {
            return Err(input_err(
                "actions",
                format!("last dim {a} != action_dim {}", self.cfg.action_dim),
            ));
        }
        if frames < 1 {
            return Err(input_err("actions", "needs at least the frame-0 state"));
        }
        let r = self.cfg.temporal_factor;
        let state = actions.narrow(1, 0, 1)?;
        let mut tokens = vec![self.state_mlp.forward(&state)?];
        let t = frames - 1;
        if t > 0 {
            let deltas =
                (actions.narrow(1, 1, t)? - actions.narrow(1, 0, t)?)?.broadcast_mul(&self.eta)?;
            let chunks = t.div_ceil(r);
            let pad = chunks * r - t;
            let deltas = if pad > 0 {
                deltas.pad_with_zeros(1, 0, pad)?
            } else {
                deltas
            };
            let grouped = deltas.reshape((b, chunks, r * a))?;
            tokens.push(self.delta_mlp.forward(&grouped)?);
        }
        let e = Tensor::cat(&tokens, 1)?;
        let mut e = self.projector.forward(&e)?;
        for (fc1, fc2) in &self.residual {
            e = (&e + fc2.forward(&fc1.forward(&e)?.silu()?)?)?;
        }
        Ok(e)
    }
}

/// Per-odd-block adapter and scale/shift head of eq:action_film.
#[derive(Clone, Debug)]
pub struct ActionFilm {
    adapter1: Linear,
    adapter2: Linear,
    scale_shift: Linear,
}

impl ActionFilm {
    pub fn new(p: &Params, d: usize, adapter_hidden: usize) -> Result<Self> {
        Ok(Self {
            adapter1: p.linear("adapter1", d, adapter_hidden, true, Init::TruncNormalFanIn)?,
            adapter2: p.linear("adapter2", adapter_hidden, d, true, Init::TruncNormalFanIn)?,
            scale_shift: p.linear("scale_shift", d, 2 * d, true, Init::Zeros)?,
        })
    }

    /// `(gamma, beta)`, each `[B, F, D]`, from the slot-aligned `E_val [B, F, D]`.
    pub fn gamma_beta(&self, e: &Tensor) -> Result<(Tensor, Tensor)> {
        let inj = (e + self.adapter2.forward(&self.adapter1.forward(e)?.silu()?)?)?;
        let gb = self.scale_shift.forward(&inj)?;
        let d = gb.dim(D::Minus1)? / 2;
        Ok((gb.narrow(D::Minus1, 0, d)?, gb.narrow(D::Minus1, d, d)?))
    }
}
