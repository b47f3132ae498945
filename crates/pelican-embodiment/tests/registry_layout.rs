//! Registry loading, Psi pack/unpack and the errors of bad rows.

use pelican_embodiment::layout::{UNIFIED_DIM, slot_name};
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_embodiment::{Clamp, EmbodimentError, Registry};

fn registry() -> Registry {
    Registry::load(&bundled_robots_dir()).expect("registry loads")
}

#[test]
fn registry_ships_the_five_robots() {
    let reg = registry();
    assert_eq!(
        reg.names(),
        [
            "franka_panda",
            "kuka_iiwa14",
            "piper_bimanual",
            "sawyer",
            "ur5e"
        ]
    );
    let dof = |n: &str| reg.get(n).expect(n).model().dof();
    // arm joints + one gripper master joint (mimic fingers are not actuated)
    assert_eq!(dof("franka_panda"), 8);
    assert_eq!(dof("ur5e"), 7);
    assert_eq!(dof("kuka_iiwa14"), 8);
    assert_eq!(dof("sawyer"), 8);
    assert_eq!(dof("piper_bimanual"), 14);
    let err = reg.get("nope").unwrap_err();
    assert!(matches!(err, EmbodimentError::UnknownRobot { .. }));
}

#[test]
fn slot_masks_follow_the_unified_layout() {
    let reg = registry();
    let mask = |n: &str| reg.get(n).expect(n).mapping().slot_mask();
    let panda = mask("franka_panda");
    assert!(
        panda[..8].iter().all(|&m| m),
        "7 arm slots + gripper on the left"
    );
    assert!(panda[8..].iter().all(|&m| !m), "no hand, no right side");
    let ur5e = mask("ur5e");
    assert!(ur5e[..6].iter().all(|&m| m));
    assert!(!ur5e[6], "a 6-DoF arm leaves the 7th slot empty");
    assert!(ur5e[7]);
    let piper = mask("piper_bimanual");
    for base in [0, 14] {
        assert!(piper[base..base + 6].iter().all(|&m| m));
        assert!(!piper[base + 6]);
        assert!(piper[base + 7]);
        assert!(piper[base + 8..base + 14].iter().all(|&m| !m));
    }
    assert_eq!(slot_name(7), "left.gripper");
    assert_eq!(slot_name(20), "right.arm[6]");
    assert_eq!(slot_name(27), "right.hand[5]");
}

#[test]
fn describe_lists_joints_limits_and_slots() {
    let reg = registry();
    let d = reg.get("piper_bimanual").expect("piper").describe();
    assert_eq!(d.sides, ["left", "right"]);
    assert_eq!(d.joints.len(), 14);
    assert_eq!(d.joints[7].name, "right_joint1");
    assert_eq!(d.joints[7].slot, 14);
    assert_eq!(
        d.mimic_joints,
        ["left_finger_joint2", "right_finger_joint2"]
    );
    assert_eq!(d.slot_mask.len(), UNIFIED_DIM);
    assert_eq!(d.used_slots.len(), 14);
    assert!(d.cameras.contains(&"front".to_string()));
    let j = &d.joints[0];
    assert_eq!((j.lower, j.upper), (Some(-2.618), Some(2.618)));
    let json = serde_json::to_value(&d).expect("serialisable");
    assert_eq!(json["joints"][0]["kind"], "revolute");
}

#[test]
fn pack_unpack_round_trip_and_gripper_normalisation() {
    let reg = registry();
    let robot = reg.get("ur5e").expect("ur5e");
    let native = vec![vec![0.1, -1.2, 1.5, -0.3, 1.57, 0.2, 0.02125]];
    let unified = robot
        .mapping()
        .pack(robot.model(), &native, Clamp::Reject)
        .expect("pack");
    assert_eq!(unified[0][..6], native[0][..6]);
    assert_eq!(unified[0][6], 0.0, "7th arm slot of a 6-DoF arm");
    assert!((unified[0][7] - 0.5).abs() < 1e-15, "half-open gripper");
    assert!(unified[0][8..].iter().all(|&v| v == 0.0));
    let back = robot
        .mapping()
        .unpack(robot.model(), &unified, Clamp::Reject)
        .expect("unpack");
    for (a, b) in back[0].iter().zip(&native[0]) {
        assert!((a - b).abs() < 1e-15);
    }
    let piper = reg.get("piper_bimanual").expect("piper");
    let mut row = [0.0; UNIFIED_DIM];
    row[1] = 1.0; // left joint2
    row[7] = 1.0; // left gripper open
    row[14 + 2] = -1.0; // right joint3
    let q = piper
        .mapping()
        .unpack_row(piper.model(), 0, &row, Clamp::Reject)
        .expect("unpack");
    let names = piper.model().actuated_joint_names();
    let idx = |n: &str| names.iter().position(|x| x == n).expect(n);
    assert_eq!(q[idx("left_joint2")], 1.0);
    assert_eq!(q[idx("left_finger_joint1")], 0.035);
    assert_eq!(q[idx("right_joint3")], -1.0);
    assert_eq!(q[idx("right_finger_joint1")], 0.0);
}

#[test]
fn bad_rows_are_rejected_with_row_column_and_limit() {
    let reg = registry();
    let robot = reg.get("franka_panda").expect("panda");
    let (model, psi) = (robot.model(), robot.mapping());
    let good = vec![0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0, 0.04];
    let err = psi
        .pack(model, &[good[..7].to_vec()], Clamp::Reject)
        .unwrap_err();
    assert!(
        matches!(
            err,
            EmbodimentError::RowWidth {
                row: 0,
                expected: 8,
                got: 7,
                ..
            }
        ),
        "{err}"
    );
    let mut nan = good.clone();
    nan[2] = f64::NAN;
    let err = psi
        .pack(model, &[good.clone(), nan], Clamp::Reject)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("row 1, column 2 (panda_joint3)") && err.contains("not finite"),
        "{err}"
    );
    let mut high = good.clone();
    high[3] = 0.5;
    let err = psi
        .pack(model, &[high.clone()], Clamp::Reject)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("row 0, column 3 (panda_joint4)") && err.contains("[-3.0718, -0.0698]"),
        "{err}"
    );
    let clamped = psi
        .pack(model, &[high], Clamp::Clamp)
        .expect("clamp opt-in");
    assert_eq!(clamped[0][3], -0.0698);

    let mut unified = psi.pack(model, &[good], Clamp::Reject).expect("pack")[0];
    unified[20] = 0.3;
    let err = psi
        .unpack_row(model, 4, &unified, Clamp::Reject)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("row 4, column 20 (right.arm[6])") && err.contains("must be 0"),
        "{err}"
    );
    unified[20] = 0.0;
    unified[7] = 1.5;
    let err = psi
        .unpack_row(model, 0, &unified, Clamp::Reject)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("left.gripper opening") && err.contains("[0, 1]"),
        "{err}"
    );
    unified[7] = 1.0;
    unified[0] = f64::INFINITY;
    let err = psi
        .unpack_row(model, 0, &unified, Clamp::Reject)
        .unwrap_err()
        .to_string();
    assert!(err.contains("column 0 (left.arm[0])"), "{err}");
    let err = psi
        .unpack_row(model, 0, &unified[..27], Clamp::Reject)
        .unwrap_err()
        .to_string();
    assert!(err.contains("expected 28"), "{err}");
}

#[test]
fn unified_rows_from_plain_vectors_check_width_and_finiteness() {
    use pelican_embodiment::layout::unified_rows;
    let ok = unified_rows(&[vec![0.0; 28], vec![1.0; 28]]).expect("two rows");
    assert_eq!(ok.len(), 2);
    let err = unified_rows(&[vec![0.0; 28], vec![0.0; 14]])
        .unwrap_err()
        .to_string();
    assert!(err.contains("row 1: expected 28"), "{err}");
    let mut nan = vec![0.0; 28];
    nan[21] = f64::NAN;
    let err = unified_rows(&[nan]).unwrap_err().to_string();
    assert!(err.contains("column 21 (right.gripper)"), "{err}");
}

#[test]
fn registry_rejects_unmapped_joints_and_bad_entries() {
    let dir = tempfile::tempdir().expect("tempdir");
    let robot_dir = dir.path().join("two_link");
    std::fs::create_dir_all(&robot_dir).expect("mkdir");
    std::fs::write(
        robot_dir.join("robot.urdf"),
        r#"<robot name="two_link"><link name="a"/><link name="b"/><link name="c">
           <visual><geometry><mesh filename="package://two_link/meshes/c.stl"/></geometry></visual></link>
           <joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
             <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
           <joint name="j2" type="continuous"><parent link="b"/><child link="c"/><origin xyz="0.5 0 0"/>
             <axis xyz="0 0 1"/></joint></robot>"#,
    )
    .expect("write urdf");
    let entry = |arm: &str| {
        format!(
            "name = \"two_link\"\ndescription = \"test\"\nurdf = \"robot.urdf\"\n[[sides]]\nside = \"right\"\narm = [{arm}]\n"
        )
    };
    std::fs::write(robot_dir.join("robot.toml"), entry("\"j1\"")).expect("write");
    let err = Registry::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("\"j2\" is not mapped"), "{err}");
    std::fs::write(robot_dir.join("robot.toml"), entry("\"j1\", \"j9\"")).expect("write");
    let err = Registry::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("j9") && err.contains("right.arm[1]"), "{err}");
    std::fs::write(
        robot_dir.join("robot.toml"),
        entry("\"j1\", \"j2\"") + "colour = 1\n",
    )
    .expect("write");
    let err = Registry::load(dir.path()).unwrap_err().to_string();
    assert!(err.contains("colour"), "{err}");
    let mut mask = vec![0u8; 28];
    mask[14] = 1;
    let with_mask = |mask: &[u8]| {
        entry("\"j1\", \"j2\"").replacen(
            "[[sides]]",
            &format!("slot_mask = {mask:?}\n[[sides]]"),
            1,
        )
    };
    std::fs::write(robot_dir.join("robot.toml"), with_mask(&mask)).expect("write");
    let err = Registry::load(dir.path()).unwrap_err().to_string();
    assert!(
        err.contains("slot 15 (right.arm[1]) says 0 but the sides use it"),
        "{err}"
    );
    mask[15] = 1;
    std::fs::write(robot_dir.join("robot.toml"), with_mask(&mask)).expect("write");
    assert!(
        Registry::load(dir.path()).is_ok(),
        "a matching slot_mask is accepted"
    );
    std::fs::write(robot_dir.join("robot.toml"), entry("\"j1\", \"j2\"")).expect("write");
    let reg = Registry::load(dir.path()).expect("mesh-naming URDF loads as a skeleton");
    let robot = reg.get("two_link").expect("robot");
    let mask = robot.mapping().slot_mask();
    assert!(mask[14] && mask[15] && mask.iter().filter(|&&m| m).count() == 2);
    // continuous joints have no limit
    let row = robot
        .mapping()
        .pack_row(robot.model(), 0, &[0.5, 40.0], Clamp::Reject)
        .expect("pack");
    assert_eq!(row[15], 40.0);
}
