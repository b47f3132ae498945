//! End-to-end: `Embodiments` over the project's robot registry.

use pelican_embodiment::registry::bundled_robots_dir;
use pelican_embodiment::{ActionRows, Clamp, Registry, render_action_video};
use pelican_engine::embodiment::Embodiments;
use pelican_proto::v1;
use pelican_proto::v1::embodiments_client::EmbodimentsClient;
use pelican_server::{Backends, ServerConfig};
use pelican_tests::TestServer;
use tonic::Code;

async fn server() -> TestServer {
    TestServer::start_with(
        ServerConfig::default(),
        Backends {
            embodiments: Some(Embodiments::load(&bundled_robots_dir()).unwrap()),
            ..Backends::default()
        },
    )
    .await
}

fn panda_rows() -> Vec<Vec<f64>> {
    (0..3)
        .map(|t| {
            let s = t as f64 * 0.2;
            vec![s, -0.3, 0.0, -2.0 + s, 0.0, 1.8, 0.8, 0.03]
        })
        .collect()
}

#[tokio::test]
async fn list_and_describe_robots() {
    let server = server().await;
    let mut client = EmbodimentsClient::new(server.channel().await);
    let robots = client
        .list_robots(v1::ListRobotsRequest {})
        .await
        .unwrap()
        .into_inner()
        .robots;
    let names: Vec<&str> = robots.iter().map(|r| r.name.as_str()).collect();
    for expected in [
        "franka_panda",
        "ur5e",
        "kuka_iiwa14",
        "sawyer",
        "piper_bimanual",
    ] {
        assert!(
            names.contains(&expected),
            "{expected} missing from {names:?}"
        );
    }
    let bimanual = robots.iter().find(|r| r.name == "piper_bimanual").unwrap();
    assert_eq!(bimanual.sides.len(), 2);

    let panda = client
        .describe_robot(v1::DescribeRobotRequest {
            robot: "franka_panda".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .robot
        .unwrap();
    assert_eq!(panda.unified_slot_mask.len(), 28);
    // Left side: 7 arm slots and the gripper slot.
    let used: Vec<usize> = (0..28).filter(|&i| panda.unified_slot_mask[i]).collect();
    assert_eq!(used, vec![0, 1, 2, 3, 4, 5, 6, 7]);
    assert_eq!(panda.joints.len(), 8);
    assert_eq!(panda.joints[3].name, "panda_joint4");
    assert!(
        panda.joints[3].upper < 0.0,
        "Panda joint 4 is limited below zero"
    );
    // Franka's published joint speed limits: 2.175 rad/s for joints 1-4, 2.61 for 5-7.
    assert!(
        (panda.joints[0].max_velocity - 2.175).abs() < 1e-9,
        "{:?}",
        panda.joints[0]
    );
    assert!(
        (panda.joints[6].max_velocity - 2.61).abs() < 1e-9,
        "{:?}",
        panda.joints[6]
    );
    assert!(!panda.default_cameras.is_empty());
    assert_eq!(panda.grippers.len(), 1);

    let err = client
        .describe_robot(v1::DescribeRobotRequest {
            robot: "no_such_robot".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::NotFound);
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn render_action_video_equals_the_library_render() {
    let server = server().await;
    let mut client = EmbodimentsClient::new(server.channel().await);
    let rows = panda_rows();
    let reply = client
        .render_action_video(v1::RenderActionVideoRequest {
            robot: "franka_panda".into(),
            camera: Some(v1::Camera {
                registry_name: "front".into(),
                ..Default::default()
            }),
            actions: Some(v1::ActionTrajectory {
                layout: v1::ActionLayout::UrdfJointOrder as i32,
                row_width: 8,
                values: rows.concat(),
                clamp_to_limits: false,
            }),
            frame_format: v1::ImageFormat::RawRgb8 as i32,
            overlay_background: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.frames.len(), 3);
    assert_eq!(reply.points_behind_camera, vec![0, 0, 0]);

    let registry = Registry::load(&bundled_robots_dir()).unwrap();
    let robot = registry.get("franka_panda").unwrap();
    let camera = robot.camera("front").unwrap();
    let expected =
        render_action_video(robot, camera, ActionRows::Native(&rows), Clamp::Reject).unwrap();
    for (frame, want) in reply.frames.iter().zip(&expected) {
        let Some(v1::image::Data::Raw(raw)) = &frame.data else {
            panic!("expected raw frames");
        };
        assert_eq!((raw.width, raw.height), want.dimensions());
        assert_eq!(
            &raw.rgb8,
            want.as_raw(),
            "the RPC draws exactly what the library draws"
        );
    }
    // Frames differ as the arm moves.
    assert_ne!(expected[0].as_raw(), expected[2].as_raw());

    // PNG by default.
    let png = client
        .render_action_video(v1::RenderActionVideoRequest {
            robot: "franka_panda".into(),
            camera: Some(v1::Camera {
                registry_name: "front".into(),
                ..Default::default()
            }),
            actions: Some(v1::ActionTrajectory {
                layout: v1::ActionLayout::UrdfJointOrder as i32,
                row_width: 8,
                values: rows[0].clone(),
                clamp_to_limits: false,
            }),
            frame_format: v1::ImageFormat::Unspecified as i32,
            overlay_background: None,
        })
        .await
        .unwrap()
        .into_inner();
    let Some(v1::image::Data::Encoded(bytes)) = &png.frames[0].data else {
        panic!("expected PNG");
    };
    assert_eq!(&bytes[..4], b"\x89PNG");
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn invalid_render_requests_name_the_field() {
    let server = server().await;
    let mut client = EmbodimentsClient::new(server.channel().await);
    let request =
        |values: Vec<f64>, width: u32, layout: v1::ActionLayout| v1::RenderActionVideoRequest {
            robot: "franka_panda".into(),
            camera: Some(v1::Camera {
                registry_name: "front".into(),
                ..Default::default()
            }),
            actions: Some(v1::ActionTrajectory {
                layout: layout as i32,
                row_width: width,
                values,
                clamp_to_limits: false,
            }),
            frame_format: 0,
            overlay_background: None,
        };
    let err = client
        .render_action_video(request(vec![0.0; 27], 27, v1::ActionLayout::Unified28))
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(
        err.message().starts_with("`actions.row_width`: must be 28"),
        "{}",
        err.message()
    );

    let mut row = panda_rows()[0].clone();
    row[3] = 1.0; // joint 4 must stay below zero
    let err = client
        .render_action_video(request(row, 8, v1::ActionLayout::UrdfJointOrder))
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(
        err.message().starts_with("`actions.values`"),
        "{}",
        err.message()
    );
    assert!(err.message().contains("limit"), "{}", err.message());

    let err = client
        .render_action_video(request(
            vec![f64::NAN; 8],
            8,
            v1::ActionLayout::UrdfJointOrder,
        ))
        .await
        .unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert!(err.message().contains("not finite"), "{}", err.message());

    let err = client
        .render_action_video(request(vec![0.0; 8], 8, v1::ActionLayout::Unspecified))
        .await
        .unwrap_err();
    assert!(
        err.message().starts_with("`actions.layout`"),
        "{}",
        err.message()
    );
    server.shutdown().await.unwrap();
}
