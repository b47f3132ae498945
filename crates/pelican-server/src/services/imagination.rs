//! `pelican.v1.Imagination`: one imagination session per `Session` call (docs/ARCHITECTURE.md,
//! "Imagination sessions"). The request stream is read one message at a time, each answered
//! before the next is read; the session lives in the response stream's state, so a client
//! that disconnects (tonic drops the response stream) frees it at once.

use std::pin::Pin;
use std::time::Instant;

use futures::{Stream, StreamExt};
use pelican_engine::EngineError;
use pelican_engine::components::Component;
use pelican_engine::session::{ChunkOutcome, Session, SessionInput, Sessions};
use pelican_engine::validation::FieldPath;
use pelican_proto::v1;
use tonic::{Request, Response, Status, Streaming};

use crate::convert::{self, ms};
use crate::images;
use crate::services::embodiments::check_robot_name;
use crate::services::rollouts::image_format;
use crate::{deadline, observe, status};

#[derive(Debug, Clone)]
pub struct ImaginationService {
    sessions: Option<Sessions>,
}

impl ImaginationService {
    pub fn new(sessions: Option<Sessions>) -> Self {
        Self { sessions }
    }
}

/// `SessionOpen` -> the engine's input and the output format.
fn open_input(open: v1::SessionOpen) -> Result<(SessionInput, v1::ImageFormat), EngineError> {
    let v1::SessionOpen {
        initial_frame,
        instruction,
        robot,
        camera,
        seed,
        frame_format,
        max_frames,
        score_each_chunk,
        checklist,
        lambda,
        tau_succ,
        gamma,
        beta,
    } = open;
    let root = FieldPath::root("open");
    let format = image_format("open.frame_format", frame_format)?;
    check_robot_name(&root.field("robot"), &robot)?;
    let frame = images::decode_initial_frame(&root.field("initial_frame"), initial_frame)?;
    let camera_field = root.field("camera");
    let camera = camera.ok_or_else(|| EngineError::Invalid(camera_field.error("is required")))?;
    let camera = convert::camera(&camera_field, camera)?;
    Ok((
        SessionInput {
            initial_frame: frame,
            instruction,
            robot,
            camera,
            seed,
            max_frames,
            score_each_chunk,
            checklist: convert::checklist(checklist.unwrap_or_default()),
            lambda,
            tau_succ,
            gamma,
            beta,
        },
        format,
    ))
}

fn opened_message(session: &Session, models: &[v1::ModelVersion]) -> v1::SessionResponse {
    let limits = session.limits();
    v1::SessionResponse {
        kind: Some(v1::session_response::Kind::Opened(v1::SessionOpened {
            limits: Some(v1::SessionLimits {
                max_chunks: limits.max_chunks as u32,
                max_frames: limits.max_frames as u32,
                max_rows_per_chunk: limits.max_rows_per_chunk as u32,
                idle_timeout_ms: limits.idle.as_millis() as u64,
                memory_bytes: limits.memory_bytes,
            }),
            models: models.to_vec(),
        })),
    }
}

fn chunk_message(
    outcome: ChunkOutcome,
    format: v1::ImageFormat,
    started: Instant,
) -> Result<v1::SessionResponse, EngineError> {
    let ChunkOutcome {
        index,
        frames,
        first_frame_index,
        scores,
        timings,
        scoring,
    } = outcome;
    let frames = images::encode_frames(frames, format)?;
    let scores = scores.map(|s| v1::SessionScores {
        scores: Some(v1::Scores {
            q: s.score.q,
            p: s.score.p,
            a: s.score.a,
            u: s.score.u,
            success: s.score.z,
        }),
        prefix_frames: s.prefix_frames as u32,
        dense_reward: s.dense_reward,
        scored_prefixes: s.scored_prefixes as u32,
        lambda: s.lambda,
        tau_succ: s.tau_succ,
    });
    Ok(v1::SessionResponse {
        kind: Some(v1::session_response::Kind::Chunk(v1::SessionChunkResult {
            chunk_index: index as u32,
            frames,
            first_frame_index: first_frame_index as u32,
            scores,
            timings: Some(v1::StageTimings {
                render_ms: ms(timings.render),
                rollout_ms: ms(timings.rollout),
                queue_ms: ms(timings.queued),
                score_ms: ms(scoring),
                total_ms: ms(started.elapsed()),
                ..Default::default()
            }),
        })),
    })
}

/// The state of one call: the request stream, and the session once opened.
struct Driver {
    sessions: Sessions,
    inbound: Streaming<v1::SessionRequest>,
    session: Option<(Session, v1::ImageFormat)>,
    models: Vec<v1::ModelVersion>,
    deadline: Option<Instant>,
    done: bool,
}

/// What one client message leads to.
enum Step {
    Answer(v1::SessionResponse),
    /// The client ended its stream or went away: end quietly.
    End,
}

impl Driver {
    async fn next(&mut self) -> Result<Step, EngineError> {
        let idle = self.sessions.limits().idle;
        let message = match tokio::time::timeout(idle, self.inbound.next()).await {
            Err(_) => return Err(self.sessions.idle_error()),
            // A broken request stream is the client going away.
            Ok(None | Some(Err(_))) => return Ok(Step::End),
            Ok(Some(Ok(message))) => message,
        };
        let started = Instant::now();
        let v1::SessionRequest { kind } = message;
        let kind = kind.ok_or_else(|| {
            EngineError::Invalid(
                FieldPath::root("kind").error("must be one of `open`, `chunk` or `close`"),
            )
        })?;
        match kind {
            v1::session_request::Kind::Open(open) => {
                if self.session.is_some() {
                    return Err(FieldPath::root("open")
                        .error("this session is already open; send `chunk` or `close`")
                        .into());
                }
                // Decoding the frame is CPU work: off the async workers.
                let (input, format) = tokio::task::spawn_blocking(move || open_input(open))
                    .await
                    .map_err(|e| EngineError::Internal(format!("decode task: {e}")))??;
                let session = self.sessions.open(input, self.deadline).await?;
                let answer = opened_message(&session, &self.models);
                self.session = Some((session, format));
                Ok(Step::Answer(answer))
            }
            v1::session_request::Kind::Chunk(chunk) => {
                let (session, format) = self.session.as_mut().ok_or_else(|| {
                    EngineError::Invalid(
                        FieldPath::root("chunk").error("the first message must be `open`"),
                    )
                })?;
                let v1::SessionChunk { actions, score } = chunk;
                let actions = actions.ok_or_else(|| {
                    EngineError::Invalid(
                        FieldPath::root("chunk")
                            .field("actions")
                            .error("is required"),
                    )
                })?;
                let outcome = session
                    .step(convert::trajectory(actions), score, self.deadline)
                    .await?;
                Ok(Step::Answer(chunk_message(outcome, *format, started)?))
            }
            v1::session_request::Kind::Close(v1::SessionClose {}) => {
                let (session, _) = self.session.take().ok_or_else(|| {
                    EngineError::Invalid(
                        FieldPath::root("close").error("the first message must be `open`"),
                    )
                })?;
                self.done = true;
                Ok(Step::Answer(v1::SessionResponse {
                    kind: Some(v1::session_response::Kind::Closed(v1::SessionClosed {
                        chunks: session.chunks() as u32,
                        frames: session.frames().len() as u32,
                    })),
                }))
            }
        }
    }
}

type SessionStream = Pin<Box<dyn Stream<Item = Result<v1::SessionResponse, Status>> + Send>>;

#[tonic::async_trait]
impl v1::imagination_server::Imagination for ImaginationService {
    type SessionStream = SessionStream;

    #[tracing::instrument(skip_all, fields(rpc = "Session"))]
    async fn session(
        &self,
        request: Request<Streaming<v1::SessionRequest>>,
    ) -> Result<Response<Self::SessionStream>, Status> {
        let started = Instant::now();
        let deadline = deadline::of(&request);
        let result = self
            .sessions
            .clone()
            .ok_or_else(|| EngineError::Unavailable {
                component: Component::WorldModel,
                reason: "start the server with `--world-model DIR` and `--robots DIR` (or the \
                         embedded default models)"
                    .into(),
            })
            .map(|sessions| {
                let models = sessions
                    .models()
                    .iter()
                    .map(convert::model_version)
                    .collect();
                let driver = Driver {
                    sessions,
                    inbound: request.into_inner(),
                    session: None,
                    models,
                    deadline,
                    done: false,
                };
                let stream = futures::stream::unfold(driver, |mut driver| async move {
                    if driver.done {
                        return None;
                    }
                    match driver.next().await {
                        Ok(Step::Answer(message)) => Some((Ok(message), driver)),
                        Ok(Step::End) => None,
                        Err(error) => {
                            // Any error ends the session; its place and memory go now.
                            driver.session = None;
                            driver.done = true;
                            Some((Err(status::to_status(error)), driver))
                        }
                    }
                });
                Response::new(Box::pin(stream) as SessionStream)
            })
            .map_err(status::to_status);
        observe::record("Session", started, &result);
        result
    }
}
