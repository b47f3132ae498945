//! Imagine-then-judge (report Sec. 4.7 and 4.6): roll M candidate trajectories out in the world
//! model from one observed frame, then score every predicted video with the evaluator.
//!
//! Both Best-of-N selection and evaluation runs are built on [`Imagination::judge`]: the world
//! model encodes the first frame once and rolls the candidates out in batches on its thread, the
//! evaluator scores the decoded videos on its own thread. With an anytime budget the rollout
//! stream is cut when the remaining time would no longer cover scoring what has finished, so an
//! answer comes back by the budget (plus at most [`BUDGET_MARGIN`]) with the best finished
//! candidates; when none has finished by then the answer is
//! [`EngineError::BudgetExhausted`]. Work still running at the cut is cancelled.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use image::RgbImage;
use pelican_models::evaluator::{Checklist, RgbFrame, Score};

use crate::error::EngineError;
use crate::evaluator::{EvaluatorHandle, ScoreInput, ValidScoreRollouts};
use crate::model_version::ModelVersion;
use crate::validation::ValidationError;
use crate::world_model::{RolloutTimings, ValidGenerateRollouts, WorldModelHandle};

/// Scoring time assumed per video before the first measurement (tiny evaluators score a
/// 16-frame clip in tens of milliseconds on two cores; the estimate adapts after one call).
const INITIAL_SCORE_MS_PER_VIDEO: u64 = 50;

/// How late past its anytime budget an answer may come: scoring is cut at the budget plus this
/// margin, which covers handing the scores back and the scheduling of a loaded machine.
pub const BUDGET_MARGIN: Duration = Duration::from_millis(50);

/// An anytime budget: answer by `started + length` with what has finished.
#[derive(Debug, Clone, Copy)]
pub struct AnytimeBudget {
    pub started: Instant,
    pub length: Duration,
}

impl AnytimeBudget {
    /// When the answer is due.
    pub fn end(&self) -> Instant {
        self.started + self.length
    }

    fn exhausted(&self, requested: usize, stage: &'static str) -> EngineError {
        EngineError::BudgetExhausted {
            budget_ms: self.length.as_millis() as u64,
            requested,
            stage,
        }
    }
}

/// The evaluator's settings for one judgement, checked up front so that a bad checklist is
/// refused before any rollout runs.
#[derive(Debug, Clone)]
pub struct ValidJudgeSettings {
    instruction: String,
    checklist: Checklist,
    lambda: Option<f64>,
    tau_succ: Option<f64>,
}

impl ValidJudgeSettings {
    /// Applies the evaluator's limits (instruction and checklist sizes, lambda and tau_succ in
    /// [0, 1]) by validating a probe request of one two-frame video.
    pub fn new(
        instruction: &str,
        checklist: Checklist,
        lambda: Option<f64>,
        tau_succ: Option<f64>,
    ) -> Result<Self, ValidationError> {
        let probe = RgbFrame::new(1, 1, vec![0; 3]).map_err(|e| {
            ValidationError::new("videos", format!("cannot build the probe frame: {e}"))
        })?;
        ValidScoreRollouts::new(ScoreInput {
            videos: vec![vec![probe.clone(), probe]],
            instruction: instruction.to_string(),
            checklist: checklist.clone(),
            lambda,
            tau_succ,
        })?;
        Ok(Self {
            instruction: instruction.to_string(),
            checklist,
            lambda,
            tau_succ,
        })
    }

    pub fn checklist(&self) -> &Checklist {
        &self.checklist
    }

    pub fn lambda(&self) -> Option<f64> {
        self.lambda
    }

    pub fn tau_succ(&self) -> Option<f64> {
        self.tau_succ
    }
}

/// What to imagine and how to judge it.
#[derive(Debug, Clone)]
pub struct JudgeRequest {
    pub rollouts: ValidGenerateRollouts,
    pub settings: ValidJudgeSettings,
    /// Anytime mode: answer by the budget's end with the candidates finished by then.
    pub budget: Option<AnytimeBudget>,
}

/// One candidate rolled out and scored.
#[derive(Debug, Clone)]
pub struct JudgedCandidate {
    /// Index into the request's candidates.
    pub index: usize,
    /// Predicted frames, frame 0 being the decoded initial frame.
    pub frames: Vec<RgbImage>,
    pub score: Score,
    pub timings: RolloutTimings,
}

/// The judged candidates of one request.
#[derive(Debug, Clone)]
pub struct Judged {
    /// Finished candidates in index order; fewer than requested when the anytime budget cut
    /// the rollouts short.
    pub candidates: Vec<JudgedCandidate>,
    pub requested: usize,
    pub lambda: f64,
    pub tau_succ: f64,
    /// Time spent in the evaluator (queue included).
    pub scoring: Duration,
    pub models: Vec<ModelVersion>,
}

/// The world model and the evaluator, used together. Cheap to clone.
#[derive(Debug, Clone)]
pub struct Imagination {
    world_model: WorldModelHandle,
    evaluator: EvaluatorHandle,
    /// Running estimate of scoring time per video (microseconds), for anytime cut-offs.
    score_us_per_video: Arc<AtomicU64>,
}

impl Imagination {
    pub fn new(world_model: WorldModelHandle, evaluator: EvaluatorHandle) -> Self {
        Self {
            world_model,
            evaluator,
            score_us_per_video: Arc::new(AtomicU64::new(INITIAL_SCORE_MS_PER_VIDEO * 1000)),
        }
    }

    pub fn world_model(&self) -> &WorldModelHandle {
        &self.world_model
    }

    pub fn evaluator(&self) -> &EvaluatorHandle {
        &self.evaluator
    }

    /// Every model version a judgement depends on.
    pub fn models(&self) -> Vec<ModelVersion> {
        let mut models = self.world_model.versions().to_vec();
        models.push(self.evaluator.version().clone());
        models
    }

    /// Rolls the candidates out and scores them. Stops at `deadline` (an error) or, in anytime
    /// mode, at the budget: an answer with the candidates finished by then, or
    /// [`EngineError::BudgetExhausted`] when none has (an empty answer would help nobody).
    pub async fn judge(
        &self,
        request: JudgeRequest,
        deadline: Option<Instant>,
    ) -> Result<Judged, EngineError> {
        let JudgeRequest {
            rollouts,
            settings,
            budget,
        } = request;
        let requested = rollouts.num_candidates();
        let mut stream = self.world_model.generate(rollouts, deadline)?;
        // The frames outlive the stream: their memory stays admitted until scoring is done.
        let _memory = stream.take_memory();
        let mut finished = Vec::with_capacity(requested);
        loop {
            // The stream is cut when what remains of the budget only covers scoring what
            // has finished; before the first candidate, at the budget itself.
            let cutoff = budget.map(|b| {
                let end = b.end();
                end.checked_sub(self.scoring_estimate(finished.len()))
                    .unwrap_or(end)
            });
            let next = match cutoff {
                Some(cutoff) => match tokio::time::timeout_at(cutoff.into(), stream.next()).await {
                    Ok(next) => next,
                    Err(_) => break,
                },
                None => stream.next().await,
            };
            match next {
                Some(candidate) => finished.push(candidate?),
                None => break,
            }
        }
        // Dropping the stream stops the rollouts nobody waits for any more.
        drop(stream);
        if let Some(budget) = budget.filter(|_| finished.is_empty()) {
            return Err(budget.exhausted(requested, "imagining"));
        }
        finished.sort_by_key(|c| c.index);

        let videos: Vec<Vec<RgbFrame>> = finished
            .iter()
            .map(|c| c.frames.iter().map(to_frame).collect::<Result<_, _>>())
            .collect::<Result<_, _>>()?;
        let score_request = ValidScoreRollouts::new(ScoreInput {
            videos,
            instruction: settings.instruction,
            checklist: settings.checklist,
            lambda: settings.lambda,
            tau_succ: settings.tau_succ,
        })?;
        let started = Instant::now();
        let scored = self.evaluator.score(score_request, deadline);
        let report = match budget {
            // Dropping the scoring future at the cut withdraws the work from the evaluator.
            Some(b) => tokio::time::timeout_at((b.end() + BUDGET_MARGIN).into(), scored)
                .await
                .map_err(|_| b.exhausted(requested, "scoring"))??,
            None => scored.await?,
        };
        let scoring = started.elapsed();
        self.observe_scoring(scoring, finished.len());
        if report.scores.len() != finished.len() {
            return Err(EngineError::Internal(format!(
                "the evaluator returned {} scores for {} videos",
                report.scores.len(),
                finished.len()
            )));
        }
        let candidates = finished
            .into_iter()
            .zip(report.scores)
            .map(|(c, score)| JudgedCandidate {
                index: c.index,
                frames: c.frames,
                score,
                timings: c.timings,
            })
            .collect();
        Ok(Judged {
            candidates,
            requested,
            lambda: report.lambda,
            tau_succ: report.tau_succ,
            scoring,
            models: self.models(),
        })
    }

    fn scoring_estimate(&self, videos: usize) -> Duration {
        let per_video = self.score_us_per_video.load(Ordering::Relaxed);
        Duration::from_micros(per_video.saturating_mul(videos as u64))
    }

    /// Exponential moving average (weight 1/2 on the newest call) of scoring time per video.
    fn observe_scoring(&self, took: Duration, videos: usize) {
        if videos == 0 {
            return;
        }
        let newest = (took.as_micros() / videos as u128).min(u64::MAX as u128) as u64;
        let old = self.score_us_per_video.load(Ordering::Relaxed);
        self.score_us_per_video
            .store(old / 2 + newest / 2, Ordering::Relaxed);
    }
}

fn to_frame(image: &RgbImage) -> Result<RgbFrame, EngineError> {
    RgbFrame::new(
        image.width() as usize,
        image.height() as usize,
        image.as_raw().clone(),
    )
    .map_err(|e| EngineError::Internal(format!("predicted frame: {e}")))
}
