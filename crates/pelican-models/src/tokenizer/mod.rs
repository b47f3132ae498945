//! Video tokenizers with the Wan2.1 interface (report Sec. 3.1, eq:action_video_encoding).
//!
//! Encode `video [B, 3, 1 + T, H, W]` in `[-1, 1]` (T a multiple of 4) to normalised latents
//! `[B, C_z, 1 + T/4, H/8, W/8]`; decode back. Frame 0 is its own temporal group (causal), so
//! the conditioning latent depends only on the first frame.
//!
//! Module map:
//! - `patch`: space-to-depth over 4 frames x 8 x 8 x 3 with a PCA-fitted linear map and
//!   per-channel mean/std (CPU-scale models).
//! - `wan_vae`: the Wan2.1 causal 3-D VAE (`AutoencoderKLWan`), configurable in width.

pub mod patch;
pub mod wan_vae;

use candle_core::Tensor;

use crate::world_model::error::{Result, input_err};

pub use patch::PatchTokenizer;
pub use wan_vae::{WanVae, WanVaeConfig};

/// Latent mean of Wan2.1 (and Cosmos `wan2pt1.py`), per channel.
pub const WAN_LATENT_MEAN: [f32; 16] = [
    -0.7571, -0.7089, -0.9113, 0.1075, -0.1745, 0.9653, -0.1517, 1.5508, 0.4134, -0.0715, 0.5517,
    -0.3632, -0.1922, -0.9497, 0.2503, -0.2921,
];
/// Latent std of Wan2.1, per channel.
pub const WAN_LATENT_STD: [f32; 16] = [
    2.8184, 1.4541, 2.3275, 2.6558, 1.2196, 1.7708, 2.6052, 2.0743, 3.2687, 2.1526, 2.8652, 1.5579,
    1.6382, 1.1253, 2.8251, 1.9160,
];

/// A video tokenizer with a causal `1 + T/r_t` temporal grouping.
pub trait VideoTokenizer: Send + Sync + std::fmt::Debug {
    /// `C_z`.
    fn latent_channels(&self) -> usize;
    /// `r_t` (4).
    fn temporal_factor(&self) -> usize;
    /// Spatial factor (8).
    fn spatial_factor(&self) -> usize;
    /// `[B, 3, 1 + T, H, W]` in `[-1, 1]` -> `[B, C_z, 1 + T / r_t, H / s, W / s]`.
    fn encode(&self, video: &Tensor) -> Result<Tensor>;
    /// Inverse of [`VideoTokenizer::encode`]; output clamped to `[-1, 1]`.
    fn decode(&self, latents: &Tensor) -> Result<Tensor>;
}

/// Load the tokenizer stored in `dir`: a [`PatchTokenizer`] (`tokenizer.json`) or a diffusers
/// Wan2.1 VAE folder (`diffusion_pytorch_model.safetensors`).
pub fn load_tokenizer(
    dir: &std::path::Path,
    device: &candle_core::Device,
) -> Result<Box<dyn VideoTokenizer>> {
    if dir.join("tokenizer.json").exists() {
        Ok(Box::new(PatchTokenizer::load(dir, device)?))
    } else if dir.join("diffusion_pytorch_model.safetensors").exists() {
        Ok(Box::new(WanVae::load(dir, device)?))
    } else {
        Err(input_err(
            "tokenizer",
            format!(
                "{} holds neither tokenizer.json nor diffusion_pytorch_model.safetensors",
                dir.display()
            ),
        ))
    }
}

/// Validate a video tensor against a tokenizer's factors; returns `(B, T_video, H, W)`.
pub fn check_video(
    video: &Tensor,
    temporal: usize,
    spatial: usize,
) -> Result<(usize, usize, usize, usize)> {
    let (b, c, t, h, w) = video.dims5().map_err(|_| {
        input_err(
            "video",
            format!("expected [B, 3, T, H, W], got {:?}", video.dims()),
        )
    })?;
    if c != 3 {
        return Err(input_err(
            "video",
            format!("{c} channels, expected 3 (RGB)"),
        ));
    }
    if t == 0 || (t - 1) % temporal != 0 {
        return Err(input_err(
            "video",
            format!("{t} frames; expected 1 + {temporal} k"),
        ));
    }
    if h % spatial != 0 || w % spatial != 0 || h == 0 || w == 0 {
        return Err(input_err(
            "video",
            format!("{h}x{w} not divisible by {spatial}"),
        ));
    }
    Ok((b, t, h, w))
}
