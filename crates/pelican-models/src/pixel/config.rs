//! Hyperparameters of the pixel-space world model, stored as the checkpoint's `config.json`.

use serde::{Deserialize, Serialize};

use crate::world_model::error::{Result, config_err};

/// The `backbone` tag of a pixel-space checkpoint's `config.json` (a DiT config has none).
pub const BACKBONE_TAG: &str = "pixel_unet";

/// A convolutional U-Net that predicts frame `t` from frame `t - 1`, the action-video frames
/// `t - 1` and `t` and the unified joint values at both (docs/ARCHITECTURE.md, "Pixel-space
/// world model"). It works at `work_size` pixels (frames are average-pooled down and the
/// prediction upsampled bilinearly), one frame at a time, so a rollout of `F` frames costs
/// `F - 1` network evaluations and any frame count works.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PixelConfig {
    /// Always [`BACKBONE_TAG`].
    pub backbone: String,
    /// Width and height of the frames the model takes and returns (square).
    pub frame_size: usize,
    /// Width and height the network runs at; `frame_size` must be a multiple of it.
    pub work_size: usize,
    /// Channels per U-Net level, finest first; each level halves the resolution.
    pub channels: Vec<usize>,
    /// Residual blocks per level on the way down and on the way up.
    pub blocks_per_level: usize,
    /// Residual blocks at the coarsest level.
    pub mid_blocks: usize,
    /// Width of the joint/task embedding that drives FiLM in every block.
    pub embed_dim: usize,
    /// Width of one action row (the unified layout's 28).
    pub action_dim: usize,
    /// Entries of the task table (instructions in `tasks.json`).
    pub num_tasks: usize,
    /// Scale of the joint deltas `u_t - u_{t-1}` fed to the embedding (report Sec. 3.3's eta).
    pub delta_scale: f64,
}

impl PixelConfig {
    /// The demo's size: 64x64 frames run at 32x32, levels of 32 / 64 / 128 channels.
    pub fn cpu_small(num_tasks: usize) -> Self {
        Self {
            backbone: BACKBONE_TAG.into(),
            frame_size: 64,
            work_size: 32,
            channels: vec![32, 64, 128],
            blocks_per_level: 1,
            mid_blocks: 2,
            embed_dim: 128,
            action_dim: 28,
            num_tasks,
            delta_scale: 10.0,
        }
    }

    /// A tiny size for tests.
    pub fn test_tiny(num_tasks: usize) -> Self {
        Self {
            frame_size: 16,
            work_size: 8,
            channels: vec![4, 8],
            blocks_per_level: 1,
            mid_blocks: 1,
            embed_dim: 8,
            ..Self::cpu_small(num_tasks)
        }
    }

    /// Average-pooling factor from frames to the network's resolution.
    pub fn pool(&self) -> usize {
        self.frame_size / self.work_size
    }

    pub fn validate(&self) -> Result<()> {
        if self.backbone != BACKBONE_TAG {
            return Err(config_err(
                "backbone",
                format!("must be {BACKBONE_TAG:?}, got {:?}", self.backbone),
            ));
        }
        if self.channels.is_empty() || self.channels.contains(&0) {
            return Err(config_err("channels", "must be non-empty and positive"));
        }
        let levels = self.channels.len() as u32;
        let step = 1usize << (levels - 1);
        if self.work_size == 0 || !self.work_size.is_multiple_of(step) {
            return Err(config_err(
                "work_size",
                format!(
                    "must be a positive multiple of 2^(levels - 1) = {step}, got {}",
                    self.work_size
                ),
            ));
        }
        if self.frame_size == 0 || !self.frame_size.is_multiple_of(self.work_size) {
            return Err(config_err(
                "frame_size",
                format!(
                    "must be a positive multiple of work_size {}, got {}",
                    self.work_size, self.frame_size
                ),
            ));
        }
        if self.embed_dim == 0 || self.action_dim == 0 || self.num_tasks == 0 {
            return Err(config_err(
                "embed_dim",
                "embed_dim, action_dim and num_tasks must be >= 1",
            ));
        }
        if self.blocks_per_level == 0 {
            return Err(config_err("blocks_per_level", "must be >= 1"));
        }
        Ok(())
    }
}
