//! FK parity against pinocchio on URDFs from example-robot-data (fixtures made by
//! tools/fixtures/embodiment/make_fk_fixtures.py): every link pose to 1e-9.

use std::collections::BTreeMap;
use std::path::Path;

use pelican_embodiment::{Clamp, KinematicModel};
use serde::Deserialize;

#[derive(Deserialize)]
struct Pose {
    position: [f64; 3],
    rotation: [f64; 9],
}

#[derive(Deserialize)]
struct Config {
    joints: BTreeMap<String, f64>,
    links: BTreeMap<String, Pose>,
}

#[derive(Deserialize)]
struct RobotCase {
    name: String,
    urdf: String,
    configs: Vec<Config>,
}

#[derive(Deserialize)]
struct Fixture {
    robots: Vec<RobotCase>,
}

fn fixtures() -> (Fixture, &'static Path) {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures"));
    let text = std::fs::read_to_string(dir.join("fk_pinocchio.json")).expect("fixture");
    (serde_json::from_str(&text).expect("fixture json"), dir)
}

#[test]
fn every_link_pose_matches_pinocchio_to_1e9() {
    let (fixture, dir) = fixtures();
    assert_eq!(fixture.robots.len(), 3);
    let mut worst = 0.0f64;
    for robot in &fixture.robots {
        let model = KinematicModel::from_urdf_file(&dir.join(&robot.urdf)).expect("urdf loads");
        assert!(
            robot.configs.len() >= 10,
            "{}: too few configurations",
            robot.name
        );
        let mut robot_worst = 0.0f64;
        for (c, config) in robot.configs.iter().enumerate() {
            // FK itself checks no limits: the neutral configuration (config 0) lies outside
            // Panda's joint-4 range and continuous joints are sampled in [-2pi, 2pi].
            let q = model
                .configuration_from_map(config.joints.iter().map(|(k, v)| (k.as_str(), *v)))
                .expect("joint names");
            let poses = model.forward(&q).expect("fk");
            let report: BTreeMap<String, pelican_embodiment::LinkPoseReport> = model
                .link_names()
                .iter()
                .zip(&poses)
                .map(|(n, p)| (n.clone(), p.into()))
                .collect();
            // pinocchio skips no link but may name the root differently; every pinocchio link
            // must exist here and all but at most one of ours must be covered.
            assert!(
                config.links.len() + 1 >= report.len(),
                "{}: links missing",
                robot.name
            );
            for (link, expected) in &config.links {
                let got = report
                    .get(link)
                    .unwrap_or_else(|| panic!("{}: link {link} missing", robot.name));
                for k in 0..3 {
                    let e = (got.position[k] - expected.position[k]).abs();
                    robot_worst = robot_worst.max(e);
                    assert!(
                        e < 1e-9,
                        "{} config {c} link {link} position[{k}]: {e:e}",
                        robot.name
                    );
                }
                for k in 0..9 {
                    let e = (got.rotation[k] - expected.rotation[k]).abs();
                    robot_worst = robot_worst.max(e);
                    assert!(
                        e < 1e-9,
                        "{} config {c} link {link} rotation[{k}]: {e:e}",
                        robot.name
                    );
                }
            }
        }
        println!("{}: max |error| {robot_worst:.3e}", robot.name);
        worst = worst.max(robot_worst);
    }
    println!("fk parity max |error| over all robots: {worst:.3e}");
}

#[test]
fn fixture_urdfs_cover_all_joint_kinds() {
    let (fixture, dir) = fixtures();
    let mut kinds = std::collections::BTreeSet::new();
    let mut mimic = false;
    for robot in &fixture.robots {
        let model = KinematicModel::from_urdf_file(&dir.join(&robot.urdf)).expect("urdf loads");
        for joint in model.joints() {
            kinds.insert(format!("{:?}", joint.kind));
            mimic |= joint.mimic.is_some();
        }
    }
    assert_eq!(
        kinds.into_iter().collect::<Vec<_>>(),
        ["Continuous", "Fixed", "Prismatic", "Revolute"]
    );
    assert!(mimic, "a mimic joint is covered");
}

#[test]
fn mimic_finger_follows_its_master() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures"));
    let model = KinematicModel::from_urdf_file(&dir.join("urdf/panda.urdf")).expect("panda");
    // panda_finger_joint2 mimics panda_finger_joint1 and is not part of URDF joint order.
    assert_eq!(model.dof(), 8);
    assert!(model.actuated_index("panda_finger_joint2").is_none());
    let mut q = vec![0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.7, 0.03];
    let poses = model.forward(&q).expect("fk");
    let left = model.link_index("panda_leftfinger").expect("left");
    let right = model.link_index("panda_rightfinger").expect("right");
    let gap = (poses[left].translation.vector - poses[right].translation.vector).norm();
    assert!(
        (gap - 0.06).abs() < 1e-12,
        "fingers 2 x 0.03 m apart, got {gap}"
    );
    q[7] = 0.01;
    let poses = model.forward(&q).expect("fk");
    let gap = (poses[left].translation.vector - poses[right].translation.vector).norm();
    assert!((gap - 0.02).abs() < 1e-12, "got {gap}");
}

#[test]
fn configuration_maps_are_strict() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures"));
    let model = KinematicModel::from_urdf_file(&dir.join("urdf/ur5.urdf")).expect("ur5");
    let mut joints: BTreeMap<String, f64> = model
        .actuated_joint_names()
        .into_iter()
        .map(|n| (n, 0.1))
        .collect();
    assert!(model.fk_report(&joints, Clamp::Reject).is_ok());
    joints.remove("elbow_joint");
    let err = model
        .fk_report(&joints, Clamp::Reject)
        .unwrap_err()
        .to_string();
    assert!(err.contains("elbow_joint"), "{err}");
    joints.insert("elbow_joint".into(), 0.0);
    joints.insert("no_such_joint".into(), 0.0);
    let err = model
        .fk_report(&joints, Clamp::Reject)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no_such_joint"), "{err}");
    joints.remove("no_such_joint");
    joints.insert("elbow_joint".into(), 7.0);
    let err = model
        .fk_report(&joints, Clamp::Reject)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("elbow_joint") && err.contains("3.14159"),
        "{err}"
    );
    let clamped = model
        .fk_report(&joints, Clamp::Clamp)
        .expect("clamp opt-in");
    assert!(clamped.links.contains_key("tool0"));
}

#[test]
fn report_serialises_as_documented() {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures"));
    let joints: BTreeMap<String, f64> = [
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ]
    .into_iter()
    .map(|n| (n.to_string(), 0.0))
    .collect();
    let report =
        pelican_embodiment::fk_report_from_urdf(&dir.join("urdf/ur5.urdf"), &joints, Clamp::Reject)
            .expect("fk");
    let json: serde_json::Value = serde_json::to_value(&report).expect("json");
    let tool = &json["links"]["tool0"];
    assert_eq!(tool["position"].as_array().map(Vec::len), Some(3));
    assert_eq!(tool["rotation"].as_array().map(Vec::len), Some(9));
}
