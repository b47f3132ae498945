//! Differentiable tensor ops shared by the world model, its tokenizers and training.
//!
//! candle 0.11.1 ships several fast ops without a backward pass (`ops::layer_norm`,
//! `ops::rms_norm`, `ops::sdpa`, `rotary_emb::rope`, `nn::LayerNorm::forward`, ...): using them
//! in training silently drops gradients. Everything here is built from ops that do have a
//! backward, or is a `CustomOp` with a hand-written backward.
//!
//! Module map:
//! - `norm`: LayerNorm without affine, RMSNorm with a learned scale (composite, differentiable).
//! - `attention`: composite scaled dot-product attention with an additive mask.
//! - `fused`: `CustomOp` GELU (erf), last-dim softmax and LayerNorm without affine, each with
//!   an analytic backward kernel; one pass instead of candle's chain of elementwise kernels.
//! - `conv3d`: causal 3-D convolution as a sum of per-temporal-tap 2-D convolutions (candle has
//!   no conv3d).
//! - `linear`: a bias-optional linear layer for tensors of any rank.
//! - `channel`: `CustomOp` bias add and FiLM modulation on channel-last tensors, whose
//!   backward sums run along contiguous rows instead of candle's strided reductions.

pub mod attention;
pub mod channel;
pub mod conv3d;
pub mod fused;
pub mod linear;
pub mod norm;

pub use attention::{NEG_INF, attention};
pub use fused::{gelu, layer_norm_no_affine, softmax_last_dim};
pub use linear::Linear;
pub use norm::rms_norm;
