//! `pelican.v1.Selection`: SelectAction, Best-of-N selection (report Sec. 4.7) on the world
//! model and evaluator backends.

use std::time::Instant;

use pelican_engine::EngineError;
use pelican_engine::components::Component;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::imagination::ValidJudgeSettings;
use pelican_engine::selection::{Selection, SelectionRule, Selector, ValidSelectAction};
use pelican_engine::world_model::ValidGenerateRollouts;
use pelican_proto::v1;
use tonic::{Request, Response, Status};

use crate::convert::{self, ms};
use crate::services::rollouts::{RolloutsWire, image_format};
use crate::{deadline, images, observe, status};

#[derive(Debug, Clone)]
pub struct SelectionService {
    selector: Option<Selector>,
    embodiments: Option<Embodiments>,
}

impl SelectionService {
    pub fn new(selector: Option<Selector>, embodiments: Option<Embodiments>) -> Self {
        Self {
            selector,
            embodiments,
        }
    }

    fn loaded(&self) -> Result<(&Selector, &Embodiments), EngineError> {
        let selector = self
            .selector
            .as_ref()
            .ok_or_else(|| EngineError::Unavailable {
                component: Component::Selection,
                reason: "selection needs both model backends: start the server with \
                         `--world-model DIR` and `--evaluator DIR`"
                    .into(),
            })?;
        let embodiments = self
            .embodiments
            .as_ref()
            .ok_or_else(|| EngineError::Unavailable {
                component: Component::Embodiment,
                reason: "start the server with `--robots DIR` (a robot registry folder)".into(),
            })?;
        Ok((selector, embodiments))
    }
}

fn rule(rule: Option<v1::SelectionRule>) -> SelectionRule {
    match rule.and_then(|r| r.rule) {
        None | Some(v1::selection_rule::Rule::Argmax(_)) => SelectionRule::Argmax,
        Some(v1::selection_rule::Rule::Softmax(v1::Softmax { temperature })) => {
            SelectionRule::Softmax { temperature }
        }
        Some(v1::selection_rule::Rule::TopK(v1::TopK { k })) => {
            SelectionRule::TopK { k: k as usize }
        }
    }
}

/// What the response needs besides the engine's answer.
#[derive(Debug, Clone, Copy)]
pub struct ResponseOptions {
    pub return_frames: bool,
    pub frame_format: v1::ImageFormat,
}

/// `SelectActionRequest` -> the engine's validated request and the response options.
pub fn select_request(
    embodiments: &Embodiments,
    request: v1::SelectActionRequest,
) -> Result<(ValidSelectAction, ResponseOptions), EngineError> {
    let v1::SelectActionRequest {
        initial_frame,
        instruction,
        checklist,
        robot,
        camera,
        candidates,
        lambda,
        rule: wire_rule,
        budget_ms,
        interpolate_to,
        seed,
        return_frames,
        frame_format,
    } = request;
    let frame_format = image_format("frame_format", frame_format)?;
    let settings = ValidJudgeSettings::new(
        &instruction,
        checklist.map(convert::checklist).unwrap_or_default(),
        lambda,
        None,
    )?;
    let input = RolloutsWire {
        initial_frame,
        instruction,
        robot,
        camera,
        candidates,
        seed,
        // The causal 4-step student: selection is the latency-bound path.
        sampling_steps: 0,
    }
    .decode()?;
    let rollouts = ValidGenerateRollouts::new(embodiments, input)?;
    let valid = ValidSelectAction::new(
        rollouts,
        settings,
        rule(wire_rule),
        budget_ms,
        interpolate_to,
    )?;
    Ok((
        valid,
        ResponseOptions {
            return_frames,
            frame_format,
        },
    ))
}

fn response(
    selection: Selection,
    requested: usize,
    options: &ResponseOptions,
) -> Result<v1::SelectActionResponse, EngineError> {
    let judged = &selection.judged;
    let mut candidates: Vec<v1::CandidateResult> = (0..requested)
        .map(|index| v1::CandidateResult {
            index: index as u32,
            finished: false,
            scores: None,
            predicted_frames: Vec::new(),
        })
        .collect();
    for c in &judged.candidates {
        let slot = candidates.get_mut(c.index).ok_or_else(|| {
            EngineError::Internal(format!("candidate index {} out of range", c.index))
        })?;
        slot.finished = true;
        slot.scores = Some(convert::scores(&c.score));
        if options.return_frames {
            slot.predicted_frames = c
                .frames
                .iter()
                .map(|f| {
                    images::encode(
                        f.width(),
                        f.height(),
                        f.as_raw().clone(),
                        options.frame_format,
                    )
                    .map_err(EngineError::Internal)
                })
                .collect::<Result<_, _>>()?;
        }
    }
    let t = selection.timings;
    Ok(v1::SelectActionResponse {
        chosen_index: selection.chosen as u32,
        candidates,
        finished_candidates: judged.candidates.len() as u32,
        timings: Some(v1::StageTimings {
            render_ms: ms(t.render),
            encode_ms: ms(t.encode),
            rollout_ms: ms(t.rollout),
            decode_ms: ms(t.decode),
            score_ms: ms(t.score),
            queue_ms: ms(t.queue),
            total_ms: ms(t.total),
        }),
        from_cache: selection.from_cache,
        models: judged.models.iter().map(convert::model_version).collect(),
    })
}

#[tonic::async_trait]
impl v1::selection_server::Selection for SelectionService {
    #[tracing::instrument(skip_all, fields(rpc = "SelectAction"))]
    async fn select_action(
        &self,
        request: Request<v1::SelectActionRequest>,
    ) -> Result<Response<v1::SelectActionResponse>, Status> {
        let started = Instant::now();
        let deadline = deadline::of(&request);
        let result = async {
            let (selector, embodiments) = self.loaded()?;
            let (selector, embodiments) = (selector.clone(), embodiments.clone());
            let request = request.into_inner();
            // Decoding the frame and checking trajectories is CPU work: off the async workers.
            let (valid, options) =
                tokio::task::spawn_blocking(move || select_request(&embodiments, request))
                    .await
                    .map_err(|e| EngineError::Internal(format!("decode task: {e}")))??;
            let requested = valid.num_candidates();
            // Dropping this future (client gone) drops the rollout stream, which stops the work.
            let selection = selector.select(valid, deadline, started).await?;
            tracing::info!(
                candidates = requested,
                finished = selection.finished(),
                chosen = selection.chosen,
                from_cache = selection.from_cache,
                total_ms = ms(selection.timings.total),
                "selected"
            );
            response(selection, requested, &options)
        }
        .await
        .map(Response::new)
        .map_err(status::to_status);
        observe::record("SelectAction", started, &result);
        result
    }
}
