//! `pelican.v1.Evaluator`: ScoreRollouts on the loaded evaluator backend.

use std::time::Instant;

use pelican_engine::EngineError;
use pelican_engine::components::Component;
use pelican_engine::evaluator::{EvaluatorHandle, ScoreInput, ValidScoreRollouts};
use pelican_engine::validation::FieldPath;
use pelican_proto::v1;
use tonic::{Request, Response, Status};

use crate::images::{self, DecodeBudget};
use crate::{convert, deadline, observe, status};

#[derive(Debug, Clone)]
pub struct EvaluatorService {
    handle: Option<EvaluatorHandle>,
}

impl EvaluatorService {
    pub fn new(handle: Option<EvaluatorHandle>) -> Self {
        Self { handle }
    }
}

/// `ScoreRolloutsRequest` -> the engine's validated request (frames decoded within budget).
pub fn score_request(request: v1::ScoreRolloutsRequest) -> Result<ValidScoreRollouts, EngineError> {
    let v1::ScoreRolloutsRequest {
        videos,
        instruction,
        checklist,
        lambda,
        tau_succ,
    } = request;
    let mut budget = DecodeBudget::new(images::DEFAULT_DECODED_BUDGET);
    let root = FieldPath::root("videos");
    let limit = pelican_engine::evaluator::MAX_VIDEOS;
    if videos.len() > limit {
        return Err(root
            .error(format!(
                "allows at most {limit} entries, got {}",
                videos.len()
            ))
            .into());
    }
    let mut decoded = Vec::with_capacity(videos.len());
    for (i, video) in videos.iter().enumerate() {
        let v1::Video { frames, fps } = video;
        // Informational only (the evaluator samples frames uniformly), but a rate that is
        // not a rate is a client bug worth naming rather than ignoring.
        if !(*fps == 0.0 || (fps.is_finite() && *fps > 0.0)) {
            return Err(root
                .index(i)
                .field("fps")
                .error(format!(
                    "must be 0 (unknown) or a finite positive rate, got {fps}"
                ))
                .into());
        }
        let path = root.index(i).field("frames");
        let max = pelican_engine::evaluator::MAX_FRAMES;
        if frames.len() > max {
            return Err(path
                .error(format!(
                    "allows at most {max} entries, got {}",
                    frames.len()
                ))
                .into());
        }
        let frames = frames
            .iter()
            .enumerate()
            .map(|(j, f)| images::decode(&path.index(j), f, &mut budget))
            .collect::<Result<Vec<_>, _>>()?;
        decoded.push(frames);
    }
    let checklist = checklist.map(convert::checklist).unwrap_or_default();
    Ok(ValidScoreRollouts::new(ScoreInput {
        videos: decoded,
        instruction,
        checklist,
        lambda,
        tau_succ,
    })?)
}

pub fn not_loaded() -> EngineError {
    EngineError::Unavailable {
        component: Component::Evaluator,
        reason: "start the server with `--evaluator DIR` (a Qwen3-VL folder with heads)".into(),
    }
}

#[tonic::async_trait]
impl v1::evaluator_server::Evaluator for EvaluatorService {
    #[tracing::instrument(skip_all, fields(rpc = "ScoreRollouts"))]
    async fn score_rollouts(
        &self,
        request: Request<v1::ScoreRolloutsRequest>,
    ) -> Result<Response<v1::ScoreRolloutsResponse>, Status> {
        let started = Instant::now();
        let deadline = deadline::of(&request);
        let result = async {
            let handle = self.handle.as_ref().ok_or_else(not_loaded)?;
            // A place in the queue first: under overload the call is refused before its
            // videos are decoded, and decoded requests never outnumber the queue's capacity.
            let reservation = handle.reserve()?;
            let request = request.into_inner();
            // Decoding is CPU work proportional to the request: keep it off the async workers.
            let valid = tokio::task::spawn_blocking(move || score_request(request))
                .await
                .map_err(|e| EngineError::Internal(format!("decode task: {e}")))??;
            let decoded = started.elapsed();
            let report = handle.score_reserved(reservation, valid, deadline).await?;
            Ok::<_, EngineError>(v1::ScoreRolloutsResponse {
                scores: report.scores.iter().map(convert::scores).collect(),
                lambda: report.lambda,
                tau_succ: report.tau_succ,
                model: Some(convert::model_version(&report.model)),
                timings: Some(v1::StageTimings {
                    encode_ms: decoded.as_secs_f64() * 1e3,
                    queue_ms: report.queued.as_secs_f64() * 1e3,
                    score_ms: report.scoring.as_secs_f64() * 1e3,
                    total_ms: started.elapsed().as_secs_f64() * 1e3,
                    ..Default::default()
                }),
            })
        }
        .await
        .map(Response::new)
        .map_err(status::to_status);
        observe::record("ScoreRollouts", started, &result);
        result
    }
}
