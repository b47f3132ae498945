//! The world-model rollout job (report Sec. 3, 3.4): from one initial frame and `M` candidate
//! action trajectories, predict each candidate's frames, handing each over as soon as it is
//! finished. The network is a [`WorldModelBackbone`] (the report's latent DiT, or the
//! pixel-space convolutional model; docs/ARCHITECTURE.md, "World-model backbones") running on
//! the shared backend worker's thread (`crate::backend`).
//!
//! Frame count: the DiT's tokenizer groups `1 + 4 k` frames into `1 + k` latents (temporal
//! factor 4), so a trajectory needs `1 + 4 k` rows (k >= 1); the pixel-space model predicts one
//! frame per step and takes any count from 2. The rollout returns one frame per row, frame 0
//! being the (decoded) initial frame.
//!
//! Module map:
//! - [`request`]: [`RolloutsInput`] -> [`ValidGenerateRollouts`], the model-independent checks.
//! - [`limits`]: [`ModelLimits`], what a loaded model accepts (rows, frame size, tasks).
//! - [`backbone`]: [`WorldModelBackbone`], [`RolloutJob`], [`FinishedCandidate`] and
//!   [`load_backbone`], the dispatch on the checkpoint's `config.json`.
//! - [`dit`]: [`DitBackbone`], the latent DiT and its tokenizer, and its folder layout.
//! - [`pixel`]: [`PixelBackbone`], the pixel-space convolutional model, and its folder layout.
//! - [`handle`]: [`WorldModelHandle`] on the shared worker, and [`RolloutStream`].
//! - [`frames`]: RGB8 frames <-> tokenizer tensors.

pub mod backbone;
pub mod dit;
pub mod frames;
pub mod handle;
pub mod limits;
pub mod pixel;
pub mod request;

pub use backbone::{
    ChunkFrames, FinishedCandidate, RolloutJob, RolloutTimings, SessionChunkJob, SessionState,
    WorldModelBackbone, load_backbone,
};
pub use dit::DitBackbone;
pub use frames::{frames_to_tensor, tensor_to_frames};
pub use handle::{RolloutStream, WorldModelHandle, WorldModelQueueConfig};
pub use limits::ModelLimits;
pub use pixel::PixelBackbone;
pub use request::{RolloutsInput, ValidGenerateRollouts};

/// Most candidates in one request.
pub const MAX_CANDIDATES: usize = 32;
/// Longest instruction in bytes.
pub const MAX_INSTRUCTION_BYTES: usize = 2048;
/// Most sampling steps of the bidirectional sampler.
pub const MAX_SAMPLING_STEPS: u32 = 200;
/// Most pixels of one request's action videos, candidates x rows x width x height (2^29:
/// e.g. 32 candidates of 33 rows at 480x640 fit). Every candidate's action video is rendered
/// at the camera's size before encoding, so this bounds the memory one request can claim on
/// the model thread.
pub const MAX_ROLLOUT_PIXELS: u64 = 1 << 29;
/// File of the task instructions, in task-id order.
pub const TASKS_FILE: &str = "tasks.json";
/// Sub-folder of the tokenizer.
pub const TOKENIZER_DIR: &str = "tokenizer";
