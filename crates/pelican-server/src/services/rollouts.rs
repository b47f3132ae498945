//! `pelican.v1.Rollouts`: GenerateRollouts on the world-model backend (report Sec. 3.4),
//! streaming one `RolloutCandidate` per candidate as soon as it is finished.

use std::pin::Pin;
use std::time::Instant;

use futures::Stream;
use pelican_engine::EngineError;
use pelican_engine::components::Component;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::validation::FieldPath;
use pelican_engine::world_model::{
    FinishedCandidate, MAX_CANDIDATES, RolloutsInput, ValidGenerateRollouts, WorldModelHandle,
};
use pelican_proto::v1;
use tonic::{Request, Response, Status};

use crate::convert::{self, ms};
use crate::images;
use crate::services::embodiments::check_robot_name;
use crate::{deadline, observe, status};

#[derive(Debug, Clone)]
pub struct RolloutsService {
    world_model: Option<WorldModelHandle>,
    embodiments: Option<Embodiments>,
}

impl RolloutsService {
    pub fn new(world_model: Option<WorldModelHandle>, embodiments: Option<Embodiments>) -> Self {
        Self {
            world_model,
            embodiments,
        }
    }

    fn loaded(&self) -> Result<(&WorldModelHandle, &Embodiments), EngineError> {
        let world_model = self
            .world_model
            .as_ref()
            .ok_or_else(|| EngineError::Unavailable {
                component: Component::WorldModel,
                reason: "start the server with `--world-model DIR` (a world-model checkpoint \
                         folder with a tokenizer/ sub-folder)"
                    .into(),
            })?;
        let embodiments = self
            .embodiments
            .as_ref()
            .ok_or_else(|| EngineError::Unavailable {
                component: Component::Embodiment,
                reason: "start the server with `--robots DIR` (a robot registry folder)".into(),
            })?;
        Ok((world_model, embodiments))
    }
}

/// `GenerateRolloutsRequest` -> the engine's validated request and the output format.
pub fn rollouts_request(
    embodiments: &Embodiments,
    request: v1::GenerateRolloutsRequest,
) -> Result<(ValidGenerateRollouts, v1::ImageFormat), EngineError> {
    let v1::GenerateRolloutsRequest {
        initial_frame,
        instruction,
        robot,
        camera,
        candidates,
        seed,
        frame_format,
        sampling_steps,
    } = request;
    let frame_format = image_format("frame_format", frame_format)?;
    let input = RolloutsWire {
        initial_frame,
        instruction,
        robot,
        camera,
        candidates,
        seed,
        sampling_steps,
    }
    .decode()?;
    Ok((
        ValidGenerateRollouts::new(embodiments, input)?,
        frame_format,
    ))
}

/// A wire image format, refusing unknown values.
pub(crate) fn image_format(field: &str, value: i32) -> Result<v1::ImageFormat, EngineError> {
    v1::ImageFormat::try_from(value).map_err(|_| {
        EngineError::Invalid(FieldPath::root(field).error(format!("unknown ImageFormat {value}")))
    })
}

/// The rollout part of a request as it came off the wire (GenerateRollouts and SelectAction
/// share it, field names included: the first frame is `initial_frame` in both).
pub(crate) struct RolloutsWire {
    pub initial_frame: Option<v1::Image>,
    pub instruction: String,
    pub robot: String,
    pub camera: Option<v1::Camera>,
    pub candidates: Vec<v1::ActionTrajectory>,
    pub seed: u64,
    pub sampling_steps: u32,
}

impl RolloutsWire {
    /// Decodes the frame (within the decode budget) and converts the rest; the engine then
    /// checks robot, camera and trajectories.
    pub(crate) fn decode(self) -> Result<RolloutsInput, EngineError> {
        let Self {
            initial_frame,
            instruction,
            robot,
            camera,
            candidates,
            seed,
            sampling_steps,
        } = self;
        check_robot_name(&FieldPath::root("robot"), &robot)?;
        let candidates_field = FieldPath::root("candidates");
        if candidates.len() > MAX_CANDIDATES {
            return Err(candidates_field
                .error(format!(
                    "allows at most {MAX_CANDIDATES} entries, got {}",
                    candidates.len()
                ))
                .into());
        }
        let frame = images::decode_initial_frame(&FieldPath::root("initial_frame"), initial_frame)?;
        let camera_field = FieldPath::root("camera");
        let camera =
            camera.ok_or_else(|| EngineError::Invalid(camera_field.error("is required")))?;
        let camera = convert::camera(&camera_field, camera)?;
        Ok(RolloutsInput {
            initial_frame: frame,
            instruction,
            robot,
            camera,
            candidates: candidates.into_iter().map(convert::trajectory).collect(),
            seed,
            sampling_steps,
        })
    }
}

fn candidate_message(
    candidate: FinishedCandidate,
    format: v1::ImageFormat,
    models: &[v1::ModelVersion],
    started: Instant,
) -> Result<v1::RolloutCandidate, EngineError> {
    let FinishedCandidate {
        index,
        frames,
        timings,
    } = candidate;
    Ok(v1::RolloutCandidate {
        candidate_index: index as u32,
        frames: images::encode_frames(frames, format)?,
        timings: Some(v1::StageTimings {
            render_ms: ms(timings.render),
            encode_ms: ms(timings.encode),
            rollout_ms: ms(timings.rollout),
            decode_ms: ms(timings.decode),
            queue_ms: ms(timings.queued),
            total_ms: ms(started.elapsed()),
            ..Default::default()
        }),
        models: models.to_vec(),
    })
}

type CandidateStream =
    Pin<Box<dyn Stream<Item = Result<v1::RolloutCandidate, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl v1::rollouts_server::Rollouts for RolloutsService {
    type GenerateRolloutsStream = CandidateStream;

    #[tracing::instrument(skip_all, fields(rpc = "GenerateRollouts"))]
    async fn generate_rollouts(
        &self,
        request: Request<v1::GenerateRolloutsRequest>,
    ) -> Result<Response<Self::GenerateRolloutsStream>, Status> {
        let started = Instant::now();
        let deadline = deadline::of(&request);
        let result = async {
            let (handle, embodiments) = self.loaded()?;
            let (handle, embodiments) = (handle.clone(), embodiments.clone());
            let request = request.into_inner();
            // Decoding the frame and checking trajectories is CPU work: off the async workers.
            let (valid, format) =
                tokio::task::spawn_blocking(move || rollouts_request(&embodiments, request))
                    .await
                    .map_err(|e| EngineError::Internal(format!("decode task: {e}")))??;
            let models: Vec<v1::ModelVersion> = handle
                .versions()
                .iter()
                .map(convert::model_version)
                .collect();
            let candidates = handle.generate(valid, deadline)?;
            // The engine stream stops the rollout when dropped, i.e. when the client goes away.
            let stream = futures::stream::unfold(
                (candidates, models, false),
                move |(mut candidates, models, failed)| async move {
                    if failed {
                        return None;
                    }
                    let item = candidates.next().await?;
                    let message = item
                        .and_then(|c| candidate_message(c, format, &models, started))
                        .map_err(status::to_status);
                    let failed = message.is_err();
                    Some((message, (candidates, models, failed)))
                },
            );
            Ok::<_, EngineError>(Box::pin(stream) as CandidateStream)
        }
        .await
        .map(Response::new)
        .map_err(status::to_status);
        observe::record("GenerateRollouts", started, &result);
        result
    }
}
