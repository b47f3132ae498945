//! The seam between the world-model queue and a network: a [`WorldModelBackbone`] turns one
//! admitted [`RolloutJob`] (first frame, candidate action trajectories, instruction) into
//! predicted frames, candidate by candidate. The queue, admission, cancellation, deadlines,
//! health and metrics are the shared worker's (`crate::backend::worker`); a backbone only
//! computes. [`load_backbone`] picks the implementation from the checkpoint folder's
//! `config.json` (docs/ARCHITECTURE.md, "World-model backbones").

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use image::RgbImage;

use super::dit::DitBackbone;
use super::limits::ModelLimits;
use super::pixel::PixelBackbone;
use super::request::ValidGenerateRollouts;
use crate::backend::config::BackendConfig;
use crate::components::Component;
use crate::error::EngineError;
use crate::model_version::ModelVersion;

/// Stage timings of one finished candidate. Rendering and encoding are shared by the request.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RolloutTimings {
    pub queued: Duration,
    pub render: Duration,
    pub encode: Duration,
    /// From the start of the rollout until this candidate's latents were ready, decoding of
    /// earlier candidates excluded.
    pub rollout: Duration,
    pub decode: Duration,
}

/// One finished candidate.
#[derive(Debug, Clone)]
pub struct FinishedCandidate {
    /// Index into the request's candidates.
    pub index: usize,
    /// One frame per action row, frame 0 being the decoded initial frame.
    pub frames: Vec<RgbImage>,
    pub timings: RolloutTimings,
}

/// One admitted request, as a backbone runs it.
#[derive(Debug)]
pub struct RolloutJob {
    pub request: ValidGenerateRollouts,
    /// Task id of the instruction (checked by [`ModelLimits::check`]).
    pub task: u32,
    pub deadline: Option<Instant>,
    /// Set when the client went away; a backbone polls it between steps.
    pub cancel: Arc<AtomicBool>,
    /// When the request was queued (for [`RolloutTimings::queued`]).
    pub submitted: Instant,
}

/// What a session keeps of a backbone between chunks (docs/ARCHITECTURE.md, "Imagination
/// sessions"), owned by the session and lent to the model thread for each chunk.
#[derive(Debug)]
pub enum SessionState {
    /// The pixel model's last predicted frame at its work resolution.
    Pixel(pelican_models::pixel::PixelState),
    /// The latent DiT's causal KV cache, noise stream and rows so far (`super::dit`).
    Dit(Box<super::dit::DitSession>),
}

/// One chunk of a session, as a backbone runs it.
#[derive(Debug)]
pub struct SessionChunkJob {
    /// The chunk's rows in the robot's URDF joint order, row 0 the state it starts from.
    pub rows: Vec<Vec<f64>>,
    pub robot: pelican_embodiment::Robot,
    pub camera: pelican_embodiment::Camera,
    /// Task id of the session's instruction.
    pub task: u32,
    pub seed: u64,
    pub deadline: Option<Instant>,
    pub cancel: Arc<AtomicBool>,
    pub submitted: Instant,
}

/// The frames of one session chunk.
#[derive(Debug, Clone)]
pub struct ChunkFrames {
    /// One predicted frame per row after row 0.
    pub frames: Vec<RgbImage>,
    pub timings: RolloutTimings,
}

/// A world-model network behind the shared queue. It runs on the model thread only, so it
/// need not be `Sync`.
pub trait WorldModelBackbone: Send + 'static {
    /// Short name for logs (`dit`, `pixel`).
    fn name(&self) -> &'static str;
    /// What requests it accepts.
    fn limits(&self) -> &ModelLimits;
    /// Identities of the files it was loaded from (the model first).
    fn versions(&self) -> &[ModelVersion];
    /// Runs `job`, handing each finished candidate to `emit` as soon as it is ready. An error
    /// from `emit` (the client left) stops the job and is returned.
    fn run(
        &self,
        job: &RolloutJob,
        emit: &mut dyn FnMut(FinishedCandidate) -> Result<(), EngineError>,
    ) -> Result<(), EngineError>;

    /// The state a session starts from, given its first frame (already checked against
    /// [`ModelLimits`]). Backbones that cannot keep state between chunks refuse.
    fn open_session(&self, _first_frame: &RgbImage) -> Result<SessionState, EngineError> {
        Err(EngineError::NotImplemented(Component::ImaginationSessions))
    }

    /// Runs one chunk of a session from `state`, which moves to the chunk's last frame.
    fn continue_session(
        &self,
        _state: &mut SessionState,
        _job: &SessionChunkJob,
    ) -> Result<ChunkFrames, EngineError> {
        Err(EngineError::NotImplemented(Component::ImaginationSessions))
    }
}

/// `config.json` key naming the backbone; absent means the latent DiT (every checkpoint
/// written before a second backbone existed).
pub const BACKBONE_KEY: &str = "backbone";

/// The backbones this build knows, by their `config.json` name.
pub const BACKBONES: &[&str] = &["dit", pelican_models::pixel::BACKBONE_TAG];

pub(super) fn unavailable(dir: &Path, reason: impl std::fmt::Display) -> EngineError {
    EngineError::Unavailable {
        component: Component::WorldModel,
        reason: format!("cannot load {}: {reason}", dir.display()),
    }
}

/// Which backbone a checkpoint folder holds, from `config.json`'s [`BACKBONE_KEY`].
pub fn backbone_name(dir: &Path) -> Result<String, EngineError> {
    let path = dir.join(pelican_data::checkpoint::CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| unavailable(&path, e))?;
    let config: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| unavailable(&path, e))?;
    match config.get(BACKBONE_KEY) {
        None => Ok("dit".into()),
        Some(serde_json::Value::String(name)) => Ok(name.clone()),
        Some(other) => Err(unavailable(
            &path,
            format!("`{BACKBONE_KEY}` must be a string, got {other}"),
        )),
    }
}

/// Loads the backbone a checkpoint folder holds on `backend`'s device and dtype.
pub fn load_backbone(
    dir: &Path,
    backend: &BackendConfig,
    max_batch: usize,
) -> Result<Box<dyn WorldModelBackbone>, EngineError> {
    match backbone_name(dir)?.as_str() {
        "dit" => Ok(Box::new(DitBackbone::load(dir, backend, max_batch)?)),
        pelican_models::pixel::BACKBONE_TAG => {
            Ok(Box::new(PixelBackbone::load(dir, backend, max_batch)?))
        }
        other => Err(unavailable(
            dir,
            format!("backbone `{other}` is not built into this version (known: {BACKBONES:?})"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_backbone_is_named_by_config_json() {
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join("config.json");
        std::fs::write(&config, r#"{"latent_channels": 4}"#).unwrap();
        assert_eq!(backbone_name(dir.path()).unwrap(), "dit");
        std::fs::write(&config, r#"{"backbone": "dit"}"#).unwrap();
        assert_eq!(backbone_name(dir.path()).unwrap(), "dit");
        std::fs::write(&config, r#"{"backbone": "teapot"}"#).unwrap();
        let err = load_backbone(dir.path(), &BackendConfig::default(), 1)
            .err()
            .unwrap()
            .to_string();
        assert!(err.contains("backbone `teapot`"), "{err}");
        std::fs::write(&config, r#"{"backbone": 3}"#).unwrap();
        assert!(backbone_name(dir.path()).is_err());
    }
}
