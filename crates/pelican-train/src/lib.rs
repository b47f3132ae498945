//! Training of pelican's models in candle. `pelican-models` holds inference only; everything
//! that changes weights lives here (docs/ARCHITECTURE.md, "Crates"). Graph: this crate ->
//! (`pelican-models`, `pelican-data`); nothing below the CLI depends on it.
//!
//! Module map:
//! - `world_model`: the latent DiT's trainer (flow matching, teacher forcing, ODE
//!   distillation; report Sec. 3.1, 3.4), its AdamW, EMA, checkpoint saving and the
//!   pre-encoded latent clips.
//! - `evaluator`: the Qwen3-VL evaluator's trainer (report Sec. 4.1): model spec, episode
//!   clips and corrupted negatives, trainable parameters, optimiser schedule, step loop.
//! - `pixel`: the pixel-space convolutional world model's trainer (one-step regression on
//!   simulator transitions, weighted on what moves, noise on the conditioning frame).
//! - `seeded_init`: seeded initialisation of candle variables (same seed, same weights).
//! - `grpo`: the clipped GRPO objective over candle tensors (report Sec. 4.8); returns and
//!   advantages are `pelican_stats::reward`.
//! - `plan_policy`: a small stochastic policy acting on frames (grasp and place points) and its
//!   supervised, GRPO and Iter-SFT updates (policy improvement, report Sec. 4.8).

pub mod evaluator;
pub mod grpo;
pub mod pixel;
pub mod plan_policy;
pub mod seeded_init;
pub mod world_model;
