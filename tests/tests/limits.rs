//! Request limits: names are registry keys and never paths, cameras and rendered videos are
//! bounded, and every refusal is INVALID_ARGUMENT (or NOT_FOUND for an unknown name) naming the
//! field and the limit. The rollout and selection limits are checked through the same public
//! validation functions the handlers (and the fuzz targets) run, since those RPCs need models
//! before they validate.

use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::EngineError;
use pelican_engine::embodiment::Embodiments;
use pelican_proto::v1;
use pelican_proto::v1::embodiments_client::EmbodimentsClient;
use pelican_server::services::{embodiments, rollouts, selection};
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use tonic::Code;

fn registry() -> Embodiments {
    Embodiments::load(&bundled_robots_dir()).unwrap()
}

async fn server() -> TestServer {
    TestServer::start_with(
        ServerConfig::default(),
        Backends {
            embodiments: Some(registry()),
            ..Backends::default()
        },
    )
    .await
}

/// The Panda's first registry camera scaled to `width` x `height`.
fn camera(emb: &Embodiments, width: u32, height: u32) -> v1::Camera {
    let robot = emb.registry().get("franka_panda").unwrap();
    let spec = robot.cameras().values().next().unwrap().spec().clone();
    let (sx, sy) = (
        f64::from(width) / f64::from(spec.width),
        f64::from(height) / f64::from(spec.height),
    );
    v1::Camera {
        registry_name: String::new(),
        intrinsics: Some(v1::CameraIntrinsics {
            fx: spec.fx * sx,
            fy: spec.fy * sy,
            cx: spec.cx * sx,
            cy: spec.cy * sy,
            width,
            height,
        }),
        t_cam: spec.t_cam,
        distortion: Vec::new(),
    }
}

/// `rows` copies of one Panda configuration inside its joint limits.
fn still(rows: usize) -> v1::ActionTrajectory {
    v1::ActionTrajectory {
        layout: v1::ActionLayout::UrdfJointOrder as i32,
        row_width: 8,
        values: (0..rows)
            .flat_map(|_| [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8, 0.03])
            .collect(),
        clamp_to_limits: false,
    }
}

fn render(robot: &str, camera: v1::Camera, rows: usize) -> v1::RenderActionVideoRequest {
    v1::RenderActionVideoRequest {
        robot: robot.into(),
        camera: Some(camera),
        actions: Some(still(rows)),
        frame_format: v1::ImageFormat::Png as i32,
        overlay_background: None,
    }
}

fn assert_invalid(status: &tonic::Status, field: &str, limit: &str) {
    assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
    assert!(
        status.message().starts_with(&format!("`{field}`")),
        "expected `{field}` in {:?}",
        status.message()
    );
    assert!(
        status.message().contains(limit),
        "expected {limit:?} in {:?}",
        status.message()
    );
}

#[tokio::test]
async fn robot_and_camera_names_never_reach_the_file_system() {
    let server = server().await;
    let emb = registry();
    let mut client = EmbodimentsClient::new(server.channel().await);
    for name in [
        "../../etc",
        "../franka_panda",
        "franka_panda/../ur5e",
        "franka_panda/robot.urdf",
        "/etc/passwd",
        "./franka_panda",
    ] {
        let status = client
            .describe_robot(v1::DescribeRobotRequest { robot: name.into() })
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::NotFound, "{name}: {status:?}");
        let status = client
            .render_action_video(render(name, camera(&emb, 64, 64), 2))
            .await
            .unwrap_err();
        assert_eq!(status.code(), Code::NotFound, "{name}: {status:?}");
    }
    let status = client
        .describe_robot(v1::DescribeRobotRequest {
            robot: "a".repeat(10_000),
        })
        .await
        .unwrap_err();
    assert_invalid(&status, "robot", "at most 128 bytes");

    let by_name = |name: &str| v1::Camera {
        registry_name: name.into(),
        ..Default::default()
    };
    let status = client
        .render_action_video(render("franka_panda", by_name("../../../etc/passwd"), 2))
        .await
        .unwrap_err();
    assert_invalid(&status, "camera.registry_name", "has no camera");
    let status = client
        .render_action_video(render("franka_panda", by_name(&"c".repeat(129)), 2))
        .await
        .unwrap_err();
    assert_invalid(&status, "camera.registry_name", "at most 128 bytes");
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn cameras_and_rendered_videos_are_bounded() {
    let server = server().await;
    let emb = registry();
    let mut client = EmbodimentsClient::new(server.channel().await);
    let status = client
        .render_action_video(render("franka_panda", camera(&emb, 100_000, 64), 2))
        .await
        .unwrap_err();
    assert_invalid(&status, "camera.intrinsics", "[1, 4096]");
    let status = client
        .render_action_video(render("franka_panda", camera(&emb, 64, 0), 2))
        .await
        .unwrap_err();
    assert_invalid(&status, "camera.intrinsics", "[1, 4096]");
    // 6 frames of 4096 x 4096 would be 302 MB of pixels.
    let status = client
        .render_action_video(render("franka_panda", camera(&emb, 4096, 4096), 6))
        .await
        .unwrap_err();
    assert_invalid(&status, "actions", "268435456 bytes");
    let status = client
        .render_action_video(render("franka_panda", camera(&emb, 64, 64), 257))
        .await
        .unwrap_err();
    assert_invalid(&status, "actions.values", "1..=256 rows");
    // Within the limits it renders.
    let reply = client
        .render_action_video(render("franka_panda", camera(&emb, 64, 48), 3))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.frames.len(), 3);
    server.shutdown().await.unwrap();
}

fn frame(width: u32, height: u32) -> v1::Image {
    v1::Image {
        data: Some(v1::image::Data::Raw(v1::RawImage {
            width,
            height,
            rgb8: vec![0; (width * height * 3) as usize],
        })),
    }
}

fn invalid_field(result: Result<impl std::fmt::Debug, EngineError>) -> String {
    match result {
        Err(EngineError::Invalid(e)) => format!("`{}`: {}", e.field, e.reason),
        other => panic!("expected INVALID_ARGUMENT, got {other:?}"),
    }
}

#[test]
fn rollout_and_selection_pixels_are_bounded() {
    let emb = registry();
    let rollouts_request = |candidates: usize, rows: usize| v1::GenerateRolloutsRequest {
        initial_frame: Some(frame(512, 512)),
        instruction: "pick up the cube".into(),
        robot: "franka_panda".into(),
        camera: Some(camera(&emb, 512, 512)),
        candidates: (0..candidates).map(|_| still(rows)).collect(),
        seed: 0,
        frame_format: 0,
        sampling_steps: 0,
    };
    // 32 x 64 x 512 x 512 = 2^29 pixels is the limit.
    rollouts::rollouts_request(&emb, rollouts_request(32, 64)).unwrap();
    let err = invalid_field(rollouts::rollouts_request(&emb, rollouts_request(32, 65)));
    assert!(err.starts_with("`candidates`"), "{err}");
    assert!(err.contains("536870912"), "{err}");
    let err = invalid_field(rollouts::rollouts_request(&emb, rollouts_request(33, 5)));
    assert!(err.contains("at most 32 entries"), "{err}");
    // The encoding of returned frames is `frame_format` in every request (it was `format` here).
    let mut encoding = rollouts_request(1, 5);
    encoding.frame_format = 99;
    let err = invalid_field(rollouts::rollouts_request(&emb, encoding));
    assert!(
        err.starts_with("`frame_format`: unknown ImageFormat 99"),
        "{err}"
    );
    let mut steps = rollouts_request(1, 5);
    steps.sampling_steps = 201;
    let err = invalid_field(rollouts::rollouts_request(&emb, steps));
    assert!(
        err.starts_with("`sampling_steps`: must be at most 200"),
        "{err}"
    );

    let select = |interpolate_to: u32| v1::SelectActionRequest {
        initial_frame: Some(frame(2048, 2048)),
        instruction: "pick up the cube".into(),
        robot: "franka_panda".into(),
        camera: Some(camera(&emb, 2048, 2048)),
        candidates: vec![still(2), still(2)],
        interpolate_to,
        ..Default::default()
    };
    selection::select_request(&emb, select(5)).unwrap();
    // Interpolation multiplies the rows: 2 x 256 x 2048 x 2048 is over the limit.
    let err = invalid_field(selection::select_request(&emb, select(256)));
    assert!(err.starts_with("`interpolate_to`"), "{err}");
    let err = invalid_field(selection::select_request(&emb, select(257)));
    assert!(err.starts_with("`interpolate_to`"), "{err}");
    let mut budget = select(0);
    budget.budget_ms = 600_001;
    let err = invalid_field(selection::select_request(&emb, budget));
    assert!(
        err.starts_with("`budget_ms`: must be at most 600000"),
        "{err}"
    );
    let mut long = select(0);
    long.checklist = Some(v1::Checklist {
        success_criteria: vec!["ok".into(); 17],
        failure_modes: Vec::new(),
    });
    let err = invalid_field(selection::select_request(&emb, long));
    assert!(
        err.starts_with("`checklist.success_criteria`: allows at most 16"),
        "{err}"
    );
}

#[test]
fn render_validation_is_public_for_the_fuzzers() {
    let emb = registry();
    let err = invalid_field(
        embodiments::render_request(&emb, render("franka_panda", camera(&emb, 64, 64), 0))
            .map(|_| ()),
    );
    assert!(err.starts_with("`actions.values`"), "{err}");
    embodiments::render_request(&emb, render("franka_panda", camera(&emb, 64, 64), 2)).unwrap();
    let mut encoding = render("franka_panda", camera(&emb, 64, 64), 2);
    encoding.frame_format = 99;
    let err = invalid_field(embodiments::render_request(&emb, encoding).map(|_| ()));
    assert!(
        err.starts_with("`frame_format`: unknown ImageFormat 99"),
        "{err}"
    );
}

#[test]
fn an_out_of_limit_joint_is_named_in_the_api_terms() {
    let emb = registry();
    let mut zeros = still(5);
    zeros.values.iter_mut().for_each(|v| *v = 0.0);
    let request = v1::GenerateRolloutsRequest {
        initial_frame: Some(frame(64, 64)),
        instruction: "pick up the cube".into(),
        robot: "franka_panda".into(),
        camera: Some(camera(&emb, 64, 64)),
        candidates: vec![still(5), zeros.clone()],
        ..Default::default()
    };
    let err = invalid_field(rollouts::rollouts_request(&emb, request.clone()));
    // The robot, the joint, the value, the limit and the request option that clamps.
    assert!(
        err.starts_with("`candidates[1].values`: robot `franka_panda`: row 0, column 3"),
        "{err}"
    );
    assert!(
        err.contains("panda_joint4") && err.contains("value 0 outside the limit [-3.07"),
        "{err}"
    );
    assert!(err.contains("set `clamp_to_limits`"), "{err}");
    assert!(!err.contains("Clamp::"), "{err}");
    // Opting in clamps instead.
    let mut clamped = request;
    clamped.candidates[1].clamp_to_limits = true;
    rollouts::rollouts_request(&emb, clamped).unwrap();
}
