//! The VLM evaluator of report Sec. 4.1: Qwen3-VL with a merged LoRA adapter and three heads on
//! the final hidden state (terminal success q, five-level progress p, visual validity a).
//!
//! Module map:
//! - [`config`]: `config.json` in the transformers 4.57 flat and 5.x nested layouts.
//! - [`layers`]: weights by name, GEMM linear, f32 norms, eager attention.
//! - [`vision`]: vision tower (patch embed, interpolated positions, 2-D RoPE ViT, mergers).
//! - [`text`]: text decoder (GQA, q/k norm, interleaved M-RoPE, DeepStack, causal mask).
//! - [`rope_index`]: 3-D position ids of a multimodal prompt.
//! - [`model`]: checkpoint loading and the multimodal forward pass.
//! - [`lora`]: PEFT LoRA adapters merged at load time.
//! - [`forward_io`]: transformers-named safetensors in, `hidden` + `logits` out (CLI `forward`).
//! - [`image_ops`]: smart resize, antialiased bicubic uint8 resampling, normalise, patchify.
//! - [`processor`]: chat template, placeholder expansion, tokenizer, pixel inputs.
//! - [`scoring`]: the `Evaluator`: frame sampling, prompt, batched scoring with a shared prefix.
//! - [`heads`]: q / p / a heads, utility and success decision.
//! - `blas` (feature `openblas`): f32 GEMM through the system OpenBLAS.
//! - [`error`]: the layer's error type.

#[cfg(feature = "openblas")]
pub mod blas;
pub mod config;
pub mod error;
pub mod forward_io;
pub mod heads;
pub mod image_ops;
pub mod layers;
pub mod lora;
pub mod model;
pub mod processor;
pub mod rope_index;
pub mod scoring;
pub mod text;
pub mod vision;

pub use config::Qwen3VlConfig;
pub use error::EvaluatorError;
pub use heads::{EvaluatorHeads, HeadOutputs, Score, ScoreOverrides, UtilityConfig};
pub use image_ops::RgbFrame;
pub use lora::{LoraAdapter, LoraReport};
pub use model::{ModelInputs, Qwen3VlModel};
pub use processor::Qwen3VlProcessor;
pub use scoring::{Checklist, Evaluator, EvaluatorConfig};
pub use vision::GridThw;
