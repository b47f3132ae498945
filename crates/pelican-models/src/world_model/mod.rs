//! The action-conditioned Video DiT of Pelican-Sim (report Sec. 3, 3.3, 3.4).
//!
//! Module map:
//! - `config`: hyperparameters and presets (report size, CPU size, test size).
//! - `counts`: total / active parameter counts for Dense and MoE, without allocating.
//! - `params`: seeded parameter store (trainable `VarMap` + non-trainable buffers).
//! - `embed`: patch embedding, unpatchify, timestep embedding with AdaLN-LoRA.
//! - `rope3d`: 3-D RoPE with NTK extrapolation.
//! - `moe`: sigmoid top-k routed MoE with selection bias, ramp and balancing loss.
//! - `action`: action-value encoder and per-odd-block FiLM.
//! - `context`: action-video Context Blocks.
//! - `block`: the DiT block (self-attention, FiLM hook, cross-attention, FFN/MoE).
//! - `kv_cache`: per-layer cache of committed chunks with a rolling window.
//! - `model`: the full forward over frame slots (bidirectional, masked, cached).
//! - `flow`: flow-matching path, loss, timestep sampling, Euler sampler with shift.
//! - `checkpoint`: reading a checkpoint folder (`load_model`).
//! - `causal`: block-causal and teacher-forcing layouts, 4-step streaming student.
//! - `rollout`: batched multi-candidate rollouts for the engine.
//! - `error`: the layer's error type.

pub mod action;
pub mod block;
pub mod causal;
pub mod checkpoint;
pub mod config;
pub mod context;
pub mod counts;
pub mod embed;
pub mod error;
pub mod flow;
pub mod kv_cache;
pub mod model;
pub mod moe;
pub mod params;
pub mod rollout;
pub mod rope3d;

pub use checkpoint::load_model;
pub use config::{ActionConfig, ContextConfig, DitConfig, MoeConfig, TextSource};
pub use counts::{ParamCount, ParamReport, parameter_report};
pub use error::{Result, WorldModelError};
pub use kv_cache::{KvCache, Window};
pub use model::{ActionConditions, DitInput, DitOutput, ModelAttention, TextInput, WorldModel};
pub use params::{Init, Params};
