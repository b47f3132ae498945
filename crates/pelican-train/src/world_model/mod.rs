//! Training of the world model in candle (report Sec. 3.1, 3.4).
//!
//! Module map:
//! - `optim`: AdamW with linear warmup and resumable state.
//! - `ema`: exponential moving average of the parameters.
//! - `checkpoint`: saving checkpoint folders (loading is `pelican_models`).
//! - `data`: pre-encoded latent clips (encode once with the tokenizer).
//! - `trainer`: flow matching, teacher forcing and ODE distillation stages; the loss log
//!   (`loss_log.jsonl`) and the progress callback; `train_world_model` runs a whole recipe.

pub mod checkpoint;
pub mod data;
pub mod ema;
pub mod optim;
pub mod trainer;

pub use checkpoint::{load_model, save_model};
pub use data::LatentDataset;
pub use optim::{AdamW, AdamWConfig};
pub use trainer::{
    Stage, TrainConfig, TrainProgress, Trainer, WorldModelTrainSpec, train_world_model,
};
