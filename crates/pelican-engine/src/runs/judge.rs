//! What a run needs per work item: imagine the policy's trajectory from the condition's initial
//! frame and judge the predicted video. [`ConditionJudge`] is that one operation, so the runner
//! can be tested with a deterministic judge and served with the real models ([`ModelJudge`]).

use std::future::Future;
use std::time::Instant;

use pelican_models::evaluator::RgbFrame;
use tokio::sync::Mutex;

use crate::embodiment::Embodiments;
use crate::error::EngineError;
use crate::evaluator::ValidScoreRollouts;
use crate::imagination::Imagination;
use crate::model_version::ModelVersion;
use crate::runs::plan::ValidCondition;
use crate::world_model::ValidGenerateRollouts;

/// The evaluator's verdict on one imagined rollout (report Sec. 4.1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JudgedOutcome {
    pub q: f64,
    pub p: f64,
    pub a: f64,
    pub u: f64,
    /// z = 1[q >= tau_succ].
    pub success: bool,
    /// The utility weight and success threshold the evaluator applied.
    pub lambda: f64,
    pub tau_succ: f64,
}

/// Rolls out and scores one condition.
pub trait ConditionJudge: Send + Sync {
    /// Imagines `condition`'s trajectory and judges the result. Stops at `deadline`; dropping
    /// the future stops the work.
    fn judge(
        &self,
        condition: &ValidCondition,
        deadline: Option<Instant>,
    ) -> impl Future<Output = Result<JudgedOutcome, EngineError>> + Send;

    /// Every checkpoint the outcomes depend on (stored with the run; a resume with other
    /// models is refused, since it would mix their numbers).
    fn models(&self) -> Vec<ModelVersion>;
}

/// The real judge, on the service's [`Imagination`] (world model + evaluator): the world model
/// rolls the trajectory out, the evaluator scores the video.
///
/// It drives the two stages itself rather than through `Imagination::judge`, for determinism
/// with overlap: each item is one rollout request (one candidate) with its own seed, and at most
/// one rollout and one scoring request of this judge are in flight at a time (the two stage
/// locks), so an item's numbers never depend on which other items happened to share a batch
/// and a resumed run reproduces an uninterrupted one exactly; the locks still let the evaluator
/// score item i while the world model rolls out item i + 1.
#[derive(Debug)]
pub struct ModelJudge {
    imagination: Imagination,
    embodiments: Embodiments,
    rollout_turn: Mutex<()>,
    score_turn: Mutex<()>,
}

impl ModelJudge {
    pub fn new(imagination: Imagination, embodiments: Embodiments) -> Self {
        Self {
            imagination,
            embodiments,
            rollout_turn: Mutex::new(()),
            score_turn: Mutex::new(()),
        }
    }
}

impl ConditionJudge for ModelJudge {
    async fn judge(
        &self,
        condition: &ValidCondition,
        deadline: Option<Instant>,
    ) -> Result<JudgedOutcome, EngineError> {
        let request = ValidGenerateRollouts::new(&self.embodiments, condition.rollout_input())?;
        let frames = {
            let _turn = self.rollout_turn.lock().await;
            let mut stream = self.imagination.world_model().generate(request, deadline)?;
            let mut frames = None;
            while let Some(candidate) = stream.next().await {
                frames = Some(candidate?.frames);
            }
            frames.ok_or_else(|| {
                EngineError::Internal("the world model finished without a candidate".into())
            })?
        };
        let video = frames
            .into_iter()
            .map(|f| {
                let (w, h) = f.dimensions();
                RgbFrame::new(w as usize, h as usize, f.into_raw())
                    .map_err(|e| EngineError::Internal(format!("predicted frame: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let request = ValidScoreRollouts::new(condition.score_input(video))?;
        let report = {
            let _turn = self.score_turn.lock().await;
            self.imagination
                .evaluator()
                .score(request, deadline)
                .await?
        };
        let score = report
            .scores
            .first()
            .ok_or_else(|| EngineError::Internal("the evaluator returned no score".into()))?;
        Ok(JudgedOutcome {
            q: score.q,
            p: score.p,
            a: score.a,
            u: score.u,
            success: score.z,
            lambda: report.lambda,
            tau_succ: report.tau_succ,
        })
    }

    fn models(&self) -> Vec<ModelVersion> {
        self.imagination.models()
    }
}
