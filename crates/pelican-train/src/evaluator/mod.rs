//! Training of the Qwen3-VL evaluator in candle (report Sec. 4.1): a small Qwen3-VL trained
//! from scratch on simulator videos (stage `full`), then a PEFT LoRA adapter on world-model
//! videos labelled by the simulator (stage `lora`), both with the q / p / a heads.
//!
//! Module map:
//! - `spec`: the model size, its transformers `config.json`, processor files, random init.
//! - `data`: episode datasets (`pelican_data::episodes`) and the corrupted (valid = 0) clips.
//! - `params`: trainable weights (full or LoRA) and heads, saved as transformers / peft do.
//! - `optim`: AdamW with warmup + cosine decay and resumable moments.
//! - `trainer`: batches, loss, the step loop, checkpoints, validation.
//! - `io`: safetensors reads and writes with transformers' metadata.
//! - `error`: the error type.

pub mod data;
pub mod error;
pub(crate) mod io;
pub mod optim;
pub mod params;
pub mod spec;
pub mod trainer;

pub use data::{Corruption, EpisodeLabels, EpisodeSet, TaskText, synthetic_set};
pub use error::TrainError;
pub use optim::ScheduleConfig;
pub use params::{HeadVars, ModelParams};
pub use spec::ModelSpec;
pub use trainer::{
    BatchLoss, Clip, EvaluatorStage, EvaluatorTrainConfig, EvaluatorTrainProgress,
    EvaluatorTrainer, ValidationReport, load_sets,
};
