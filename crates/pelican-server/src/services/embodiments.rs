//! `pelican.v1.Embodiments`: the robot registry and skeleton action videos (report Sec. 3.2).

use std::time::Instant;

use pelican_embodiment::{Camera, Robot};
use pelican_engine::EngineError;
use pelican_engine::components::Component;
use pelican_engine::embodiment::{
    Embodiments, ValidTrajectory, check_background, check_render_size,
};
use pelican_engine::validation::FieldPath;
use pelican_proto::v1;
use tonic::{Request, Response, Status};

use crate::images::{self, DecodeBudget};
use crate::{convert, observe, status};

/// Longest robot name accepted, in bytes.
pub const MAX_ROBOT_NAME_BYTES: usize = 128;

#[derive(Debug, Clone)]
pub struct EmbodimentsService {
    embodiments: Option<Embodiments>,
}

impl EmbodimentsService {
    pub fn new(embodiments: Option<Embodiments>) -> Self {
        Self { embodiments }
    }

    fn loaded(&self) -> Result<&Embodiments, EngineError> {
        self.embodiments
            .as_ref()
            .ok_or_else(|| EngineError::Unavailable {
                component: Component::Embodiment,
                reason: "start the server with `--robots DIR` (a robot registry folder)".into(),
            })
    }
}

/// The registry robot named at `field` (DescribeRobot's validation): a bounded name looked up
/// among the loaded robots, never used as a path.
pub fn robot<'a>(
    emb: &'a Embodiments,
    field: &FieldPath,
    name: &str,
) -> Result<&'a Robot, EngineError> {
    check_robot_name(field, name)?;
    emb.robot(field, name)
}

/// A robot name at `field` is at most [`MAX_ROBOT_NAME_BYTES`] long.
pub fn check_robot_name(field: &FieldPath, name: &str) -> Result<(), EngineError> {
    if name.len() > MAX_ROBOT_NAME_BYTES {
        return Err(EngineError::Invalid(field.error(format!(
            "must be at most {MAX_ROBOT_NAME_BYTES} bytes, got {}",
            name.len()
        ))));
    }
    Ok(())
}

fn summary(robot: &Robot) -> v1::RobotSummary {
    let d = robot.describe();
    v1::RobotSummary {
        name: d.name,
        description: d.description,
        sides: d.sides.iter().map(|s| convert::side(s) as i32).collect(),
        actuated_joints: d.joints.len() as u32,
    }
}

/// A RenderActionVideo request whose every limit holds.
#[derive(Debug)]
pub struct ValidRender<'a> {
    robot: &'a Robot,
    camera: Camera,
    trajectory: ValidTrajectory,
    background: Option<image::RgbImage>,
    format: v1::ImageFormat,
}

impl ValidRender<'_> {
    /// Pixels of the video this request renders (rows x width x height).
    pub fn pixels(&self) -> u64 {
        self.trajectory.rows().len() as u64
            * u64::from(self.camera.width())
            * u64::from(self.camera.height())
    }
}

/// `RenderActionVideoRequest` -> a request that renders within the limits (robot, camera,
/// trajectory, background and the rendered video's size).
pub fn render_request(
    emb: &Embodiments,
    request: v1::RenderActionVideoRequest,
) -> Result<ValidRender<'_>, EngineError> {
    let v1::RenderActionVideoRequest {
        robot: robot_name,
        camera,
        actions,
        frame_format,
        overlay_background,
    } = request;
    let robot = robot(emb, &FieldPath::root("robot"), &robot_name)?;
    let camera_field = FieldPath::root("camera");
    let camera = camera.ok_or_else(|| EngineError::Invalid(camera_field.error("is required")))?;
    let camera = emb.camera(
        &camera_field,
        robot,
        convert::camera(&camera_field, camera)?,
    )?;
    let actions_field = FieldPath::root("actions");
    let actions =
        actions.ok_or_else(|| EngineError::Invalid(actions_field.error("is required")))?;
    let trajectory = emb.trajectory(&actions_field, robot, convert::trajectory(actions))?;
    check_render_size(&actions_field, &camera, trajectory.rows().len())?;
    let background = match overlay_background {
        None => None,
        Some(image) => {
            let field = FieldPath::root("overlay_background");
            let frame = images::decode(
                &field,
                &image,
                &mut DecodeBudget::new(images::DEFAULT_DECODED_BUDGET),
            )?;
            check_background(&field, &camera, frame.width as u32, frame.height as u32)?;
            Some(
                image::RgbImage::from_raw(frame.width as u32, frame.height as u32, frame.data)
                    .ok_or_else(|| EngineError::Internal("background buffer size".into()))?,
            )
        }
    };
    let format = v1::ImageFormat::try_from(frame_format).map_err(|_| {
        EngineError::Invalid(
            FieldPath::root("frame_format").error(format!("unknown ImageFormat {frame_format}")),
        )
    })?;
    Ok(ValidRender {
        robot,
        camera,
        trajectory,
        background,
        format,
    })
}

/// The whole of RenderActionVideo after the registry check: validation, rendering, encoding.
pub fn render(
    emb: &Embodiments,
    request: v1::RenderActionVideoRequest,
) -> Result<v1::RenderActionVideoResponse, EngineError> {
    let ValidRender {
        robot,
        camera,
        trajectory,
        background,
        format,
    } = render_request(emb, request)?;
    let frames = emb.render(robot, &camera, &trajectory, background.as_ref())?;
    let mut behind = Vec::with_capacity(frames.len());
    let mut renderer_points = pelican_embodiment::SkeletonRenderer::new(
        robot,
        &camera,
        pelican_embodiment::RenderStyle::for_size(camera.width(), camera.height()),
    );
    for row in trajectory.rows() {
        let pixels = renderer_points
            .project_native(row)
            .map_err(|e| EngineError::Internal(format!("projecting validated rows: {e}")))?;
        behind.push(pixels.iter().filter(|p| p.is_none()).count() as u32);
    }
    Ok(v1::RenderActionVideoResponse {
        frames: images::encode_frames(frames, format)?,
        points_behind_camera: behind,
    })
}

#[tonic::async_trait]
impl v1::embodiments_server::Embodiments for EmbodimentsService {
    async fn list_robots(
        &self,
        _request: Request<v1::ListRobotsRequest>,
    ) -> Result<Response<v1::ListRobotsResponse>, Status> {
        let started = Instant::now();
        let result = self
            .loaded()
            .map(|emb| v1::ListRobotsResponse {
                robots: emb.registry().robots().map(summary).collect(),
            })
            .map(Response::new)
            .map_err(status::to_status);
        observe::record("ListRobots", started, &result);
        result
    }

    async fn describe_robot(
        &self,
        request: Request<v1::DescribeRobotRequest>,
    ) -> Result<Response<v1::DescribeRobotResponse>, Status> {
        let started = Instant::now();
        let v1::DescribeRobotRequest { robot: name } = request.into_inner();
        let result = self
            .loaded()
            .and_then(|emb| robot(emb, &FieldPath::root("robot"), &name))
            .map(|r| v1::DescribeRobotResponse {
                robot: Some(convert::robot_description(r)),
            })
            .map(Response::new)
            .map_err(status::to_status);
        observe::record("DescribeRobot", started, &result);
        result
    }

    #[tracing::instrument(skip_all, fields(rpc = "RenderActionVideo"))]
    async fn render_action_video(
        &self,
        request: Request<v1::RenderActionVideoRequest>,
    ) -> Result<Response<v1::RenderActionVideoResponse>, Status> {
        let started = Instant::now();
        let result = async {
            let emb = self.loaded()?.clone();
            let request = request.into_inner();
            tokio::task::spawn_blocking(move || render(&emb, request))
                .await
                .map_err(|e| EngineError::Internal(format!("render task: {e}")))?
        }
        .await
        .map(Response::new)
        .map_err(status::to_status);
        observe::record("RenderActionVideo", started, &result);
        result
    }
}
