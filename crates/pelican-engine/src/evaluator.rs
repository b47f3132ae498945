//! The evaluator job (report Sec. 4.1): score videos with q, p, a and the utility
//! u = a * (q + lambda * (1 - q) * p), on the evaluator's own thread behind a batching queue.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use pelican_models::evaluator::{
    Checklist, Evaluator, EvaluatorConfig, EvaluatorError, RgbFrame, Score, ScoreOverrides,
    UtilityConfig,
};

use crate::backend::config::BackendConfig;
use crate::backend::worker::{BatchBackend, BatchWorker, Reservation, Work, WorkerConfig};
use crate::components::Component;
use crate::error::EngineError;
use crate::model_version::ModelVersion;
use crate::validation::{FieldPath, ValidationError, check_count, check_in_range};

/// Most videos in one scoring request.
pub const MAX_VIDEOS: usize = 64;
/// Frames per video.
pub const MIN_FRAMES: usize = 2;
pub const MAX_FRAMES: usize = 512;
/// Longest instruction in bytes.
pub const MAX_INSTRUCTION_BYTES: usize = 2048;
/// Checklist entries per list, and bytes per entry.
pub const MAX_CHECKLIST_ITEMS: usize = 16;
pub const MAX_CHECKLIST_ITEM_BYTES: usize = 512;

/// A scoring request as the caller gave it (frames already decoded).
#[derive(Debug, Clone, Default)]
pub struct ScoreInput {
    pub videos: Vec<Vec<RgbFrame>>,
    pub instruction: String,
    pub checklist: Checklist,
    pub lambda: Option<f64>,
    pub tau_succ: Option<f64>,
}

/// A scoring request whose every limit holds: 1..=64 videos of 2..=512 frames of one size
/// each, a non-empty instruction, a bounded checklist and lambda / tau_succ in [0, 1].
#[derive(Debug, Clone)]
pub struct ValidScoreRollouts {
    videos: Vec<Vec<RgbFrame>>,
    instruction: String,
    checklist: Checklist,
    overrides: ScoreOverrides,
}

impl ValidScoreRollouts {
    pub fn new(input: ScoreInput) -> Result<Self, ValidationError> {
        let ScoreInput {
            videos,
            instruction,
            checklist,
            lambda,
            tau_succ,
        } = input;
        let root = FieldPath::root("videos");
        check_count(&root, videos.len(), 1, MAX_VIDEOS)?;
        for (i, video) in videos.iter().enumerate() {
            let path = root.index(i).field("frames");
            check_count(&path, video.len(), MIN_FRAMES, MAX_FRAMES)?;
            let (w, h) = (video[0].width, video[0].height);
            if let Some(j) = video.iter().position(|f| f.width != w || f.height != h) {
                return Err(path.index(j).error(format!(
                    "every frame of a video must have one size: frame 0 is {w}x{h}, this one is {}x{}",
                    video[j].width, video[j].height
                )));
            }
        }
        check_text(
            &FieldPath::root("instruction"),
            &instruction,
            1,
            MAX_INSTRUCTION_BYTES,
        )?;
        let checklist_path = FieldPath::root("checklist");
        for (field, items) in [
            ("success_criteria", &checklist.success),
            ("failure_modes", &checklist.failure),
        ] {
            let path = checklist_path.field(field);
            check_count(&path, items.len(), 0, MAX_CHECKLIST_ITEMS)?;
            for (k, item) in items.iter().enumerate() {
                check_text(&path.index(k), item, 1, MAX_CHECKLIST_ITEM_BYTES)?;
            }
        }
        let lambda = lambda
            .map(|v| check_in_range(&FieldPath::root("lambda"), v, 0.0, 1.0))
            .transpose()?;
        let tau_succ = tau_succ
            .map(|v| check_in_range(&FieldPath::root("tau_succ"), v, 0.0, 1.0))
            .transpose()?;
        Ok(Self {
            videos,
            instruction,
            checklist,
            overrides: ScoreOverrides { lambda, tau_succ },
        })
    }

    pub fn num_videos(&self) -> usize {
        self.videos.len()
    }
}

fn check_text(path: &FieldPath, text: &str, min: usize, max: usize) -> Result<(), ValidationError> {
    if text.len() < min {
        return Err(path.error(format!("must not be empty (at least {min} byte)")));
    }
    if text.len() > max {
        return Err(path.error(format!("must be at most {max} bytes, got {}", text.len())));
    }
    Ok(())
}

/// Where an evaluator checkpoint lives.
#[derive(Debug, Clone)]
pub struct EvaluatorPaths {
    /// Hugging Face Qwen3-VL folder (config.json, safetensors, tokenizer, processor configs).
    pub model_dir: PathBuf,
    /// PEFT LoRA adapter folder, merged at load time.
    pub adapter_dir: Option<PathBuf>,
    /// Folder with `heads.safetensors` + `heads.json`; defaults to the adapter folder, else
    /// the model folder.
    pub heads_dir: Option<PathBuf>,
}

impl EvaluatorPaths {
    fn heads(&self) -> &Path {
        self.heads_dir
            .as_deref()
            .or(self.adapter_dir.as_deref())
            .unwrap_or(&self.model_dir)
    }
}

/// One request on the evaluator queue.
pub struct ScoreWork {
    request: ValidScoreRollouts,
}

impl Work for ScoreWork {
    type Output = Vec<Score>;

    fn cost(&self) -> usize {
        self.request.videos.len()
    }

    /// Requests share a batch when the evaluator sees the same prompt: same instruction,
    /// checklist and utility settings.
    fn compatible(&self, other: &Self) -> bool {
        self.request.instruction == other.request.instruction
            && self.request.checklist == other.request.checklist
            && self.request.overrides == other.request.overrides
    }
}

/// The candle evaluator as a batch backend.
struct CandleEvaluator {
    evaluator: Evaluator,
}

impl BatchBackend for CandleEvaluator {
    type Work = ScoreWork;

    fn max_batch_cost(&self) -> usize {
        self.evaluator.config().max_batch
    }

    fn run(
        &mut self,
        batch: &[&ScoreWork],
        stop: &dyn Fn() -> bool,
    ) -> Vec<Result<Vec<Score>, EngineError>> {
        if stop() {
            return batch
                .iter()
                .map(|_| {
                    Err(EngineError::Cancelled {
                        stage: "scoring".into(),
                    })
                })
                .collect();
        }
        let first = &batch[0].request;
        let videos: Vec<Vec<RgbFrame>> = batch
            .iter()
            .flat_map(|w| w.request.videos.iter().cloned())
            .collect();
        match self.evaluator.score(
            &videos,
            &first.instruction,
            &first.checklist,
            &first.overrides,
        ) {
            Ok(scores) => {
                let mut scores = scores.into_iter();
                batch
                    .iter()
                    .map(|w| Ok(scores.by_ref().take(w.request.videos.len()).collect()))
                    .collect()
            }
            Err(error) => {
                // Every request of the batch gets the same failure.
                let failure = BatchFailure::from(error);
                batch.iter().map(|_| Err(failure.to_engine())).collect()
            }
        }
    }
}

/// A batch failure in a form every request of the batch can get a copy of
/// (`EvaluatorError` carries non-clonable sources).
enum BatchFailure {
    Invalid(ValidationError),
    Internal(String),
}

impl From<EvaluatorError> for BatchFailure {
    fn from(error: EvaluatorError) -> Self {
        match error {
            EvaluatorError::Input { field, reason } => {
                Self::Invalid(ValidationError::new(field, reason))
            }
            other @ (EvaluatorError::Config { .. }
            | EvaluatorError::Io { .. }
            | EvaluatorError::Weight { .. }
            | EvaluatorError::Adapter(_)
            | EvaluatorError::Tokenizer(_)
            | EvaluatorError::Candle(_)) => Self::Internal(format!("evaluator: {other}")),
        }
    }
}

impl BatchFailure {
    fn to_engine(&self) -> EngineError {
        match self {
            Self::Invalid(v) => EngineError::Invalid(v.clone()),
            Self::Internal(m) => EngineError::Internal(m.clone()),
        }
    }
}

/// The answer to a scoring request.
#[derive(Debug, Clone)]
pub struct ScoreReport {
    pub scores: Vec<Score>,
    pub lambda: f64,
    pub tau_succ: f64,
    pub model: ModelVersion,
    pub queued: Duration,
    pub scoring: Duration,
}

/// A loaded evaluator on its own thread. Cheap to clone.
#[derive(Debug, Clone)]
pub struct EvaluatorHandle {
    worker: BatchWorker<ScoreWork>,
    version: ModelVersion,
    utility: UtilityConfig,
}

/// Settings of the evaluator queue.
#[derive(Debug, Clone)]
pub struct EvaluatorQueueConfig {
    /// Most scoring requests admitted at once.
    pub capacity: usize,
    /// Most videos per forward batch.
    pub max_batch: usize,
    /// Device and dtype of the model.
    pub backend: BackendConfig,
}

impl Default for EvaluatorQueueConfig {
    fn default() -> Self {
        Self {
            capacity: 32,
            max_batch: 8,
            backend: BackendConfig::default(),
        }
    }
}

impl EvaluatorHandle {
    /// Loads the checkpoint on the queue config's device and dtype, merges the adapter and
    /// starts the evaluator thread.
    pub fn load(paths: &EvaluatorPaths, queue: &EvaluatorQueueConfig) -> Result<Self, EngineError> {
        let config_path = paths.model_dir.join("evaluator.json");
        let mut config = if config_path.is_file() {
            let text = std::fs::read_to_string(&config_path).map_err(|e| {
                EngineError::Internal(format!("cannot read {}: {e}", config_path.display()))
            })?;
            serde_json::from_str::<EvaluatorConfig>(&text)
                .map_err(|e| EngineError::Internal(format!("{}: {e}", config_path.display())))?
        } else {
            EvaluatorConfig::default()
        };
        config.max_batch = queue.max_batch;
        let utility = config.utility;
        let (device, dtype) = queue.backend.resolve(Component::Evaluator)?;
        let evaluator = Evaluator::load(
            &paths.model_dir,
            paths.adapter_dir.as_deref(),
            paths.heads(),
            config,
            dtype,
            &device,
        )
        .map_err(|e| EngineError::Unavailable {
            component: Component::Evaluator,
            reason: format!("cannot load {}: {e}", paths.model_dir.display()),
        })?;
        let mut dirs: Vec<&Path> = vec![&paths.model_dir];
        dirs.extend(paths.adapter_dir.as_deref());
        if let Some(h) = paths.heads_dir.as_deref() {
            dirs.push(h);
        }
        let version = ModelVersion::of_dirs("evaluator", &dirs)?;
        let worker = BatchWorker::spawn(
            CandleEvaluator { evaluator },
            WorkerConfig {
                name: "evaluator".into(),
                component: Component::Evaluator,
                capacity: queue.capacity,
                retry_after: Duration::from_millis(500),
            },
        )?;
        tracing::info!(model = %paths.model_dir.display(), sha256 = %version.sha256, "evaluator loaded");
        Ok(Self {
            worker,
            version,
            utility,
        })
    }

    pub fn version(&self) -> &ModelVersion {
        &self.version
    }

    pub fn health(&self) -> tokio::sync::watch::Receiver<bool> {
        self.worker.health()
    }

    /// Scores `request`; cancelled when the returned future is dropped.
    pub async fn score(
        &self,
        request: ValidScoreRollouts,
        deadline: Option<Instant>,
    ) -> Result<ScoreReport, EngineError> {
        let reservation = self.reserve()?;
        self.score_reserved(reservation, request, deadline).await
    }

    /// A place in the evaluator queue, or `Overloaded` when it is full: taken before a
    /// request's videos are decoded, so refused calls cost no decoding and decoded requests
    /// are bounded by the queue's capacity.
    pub fn reserve(&self) -> Result<Reservation, EngineError> {
        self.worker.reserve()
    }

    /// [`EvaluatorHandle::score`] in a place taken with [`EvaluatorHandle::reserve`].
    pub async fn score_reserved(
        &self,
        reservation: Reservation,
        request: ValidScoreRollouts,
        deadline: Option<Instant>,
    ) -> Result<ScoreReport, EngineError> {
        let lambda = request.overrides.lambda.unwrap_or(self.utility.lambda);
        let tau_succ = request.overrides.tau_succ.unwrap_or(self.utility.tau_succ);
        let done = self
            .worker
            .submit_reserved(reservation, ScoreWork { request }, deadline)
            .await?;
        Ok(ScoreReport {
            scores: done.output,
            lambda,
            tau_succ,
            model: self.version.clone(),
            queued: done.queued,
            scoring: done.run,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(w: usize, h: usize) -> RgbFrame {
        RgbFrame::new(w, h, vec![0; w * h * 3]).unwrap()
    }

    fn input(videos: Vec<Vec<RgbFrame>>) -> ScoreInput {
        ScoreInput {
            videos,
            instruction: "put the red cube on the plate".into(),
            ..Default::default()
        }
    }

    #[test]
    fn validation_names_fields_and_limits() {
        let err = ValidScoreRollouts::new(input(vec![])).unwrap_err();
        assert_eq!(err.to_string(), "`videos`: needs at least 1 entries, got 0");
        let err = ValidScoreRollouts::new(input(vec![vec![frame(4, 4)]])).unwrap_err();
        assert_eq!(err.field, "videos[0].frames");
        let err = ValidScoreRollouts::new(input(vec![vec![frame(4, 4), frame(4, 5)]])).unwrap_err();
        assert_eq!(err.field, "videos[0].frames[1]");
        let mut bad = input(vec![vec![frame(4, 4), frame(4, 4)]]);
        bad.lambda = Some(1.5);
        assert_eq!(ValidScoreRollouts::new(bad).unwrap_err().field, "lambda");
        let mut bad = input(vec![vec![frame(4, 4), frame(4, 4)]]);
        bad.instruction.clear();
        assert_eq!(
            ValidScoreRollouts::new(bad).unwrap_err().field,
            "instruction"
        );
        let mut bad = input(vec![vec![frame(4, 4), frame(4, 4)]]);
        bad.checklist.failure = vec!["x".repeat(600)];
        assert_eq!(
            ValidScoreRollouts::new(bad).unwrap_err().field,
            "checklist.failure_modes[0]"
        );
    }
}
