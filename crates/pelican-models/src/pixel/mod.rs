//! The pixel-space convolutional world model, the second backbone behind the world-model
//! interface (docs/ARCHITECTURE.md, "World-model backbones"): small enough to train and serve
//! on a CPU, it predicts frames directly in pixels, one frame at a time, so the few pixels of a
//! grasped object are not averaged away by a latent tokenizer.
//!
//! Module map:
//! - `config`: hyperparameters (`config.json` of a checkpoint).
//! - `im2col`: 3x3 patch extraction with its adjoint, so convolutions train through GEMM.
//! - `net`: the FiLM-conditioned U-Net.
//! - `frames`: pooling, joint features and upsampling shared by training and serving.
//! - `model`: loading a checkpoint and the batched, cancellable rollout.

pub mod config;
pub mod frames;
pub mod im2col;
pub mod model;
pub mod net;

pub use config::{BACKBONE_TAG, PixelConfig};
pub use model::{
    PixelCandidate, PixelRollout, PixelRolloutOptions, PixelRolloutRequest, PixelState,
    PixelWorldModel, read_config,
};
pub use net::PixelUnet;
