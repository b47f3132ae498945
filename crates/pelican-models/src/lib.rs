//! candle models of pelican.
//!
//! Module map:
//! - `evaluator` (feature `evaluator`): Qwen3-VL vision + text towers, processor, LoRA merge,
//!   and the q / p / a heads of the report's VLM evaluator (Sec. 4.1).
//! - `world_model`, `tokenizer`, `ops` (feature `world-model`): the action-conditioned video
//!   DiT of Sec. 3, its video tokenizers and fused ops.
//! - `pixel` (feature `world-model`): the pixel-space convolutional world model, the
//!   second backbone behind the same world-model interface.
//! - `mmap`: memory-mapped reading of safetensors model files.
//!
//! Inference only: everything that changes weights (trainers, optimisers, EMA, saving
//! checkpoints, data pipelines) is `pelican-train` (docs/ARCHITECTURE.md, "Crates").

#[cfg(feature = "evaluator")]
pub mod evaluator;

pub mod mmap;

#[cfg(any(feature = "evaluator", feature = "world-model"))]
pub mod ops;
#[cfg(feature = "world-model")]
pub mod pixel;
#[cfg(feature = "world-model")]
pub mod tokenizer;
#[cfg(feature = "world-model")]
pub mod world_model;
