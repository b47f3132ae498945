//! Chunk interpolation, action-value encoder inputs, IK and retargeting.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use pelican_embodiment::chunk::{
    REPORT_CLIP_FRAMES, TEMPORAL_FACTOR, action_value_inputs, eta_from_delta_std, interpolate_chunk,
};
use pelican_embodiment::ik::{IkOptions, RetargetSpec, retarget, solve_ik};
use pelican_embodiment::motions::{PANDA_HOME, panda_pick};
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_embodiment::{Clamp, Registry, Side, UNIFIED_DIM, UnifiedRow};

#[test]
fn chunk_interpolation_keeps_knots_and_endpoints() {
    let current = vec![0.0, 10.0];
    let chunk: Vec<Vec<f64>> = (1..=5)
        .map(|i| vec![i as f64, 10.0 - 2.0 * i as f64])
        .collect();
    let out = interpolate_chunk(&current, &chunk, REPORT_CLIP_FRAMES).expect("interpolate");
    assert_eq!(out.len(), 21);
    assert_eq!(out[0], current, "frame 0 is the current configuration");
    assert_eq!(
        out[20], chunk[4],
        "the last frame is the chunk's last configuration"
    );
    // 5 segments over 20 steps: every 4th output is a knot, the rest are linear in between
    assert_eq!(out[8], chunk[1]);
    assert_eq!(out[10], vec![2.5, 5.0]);
    assert_eq!(out[1], vec![0.25, 9.5]);
    let err = interpolate_chunk(&current, &chunk, 1)
        .unwrap_err()
        .to_string();
    assert!(err.contains("k:"), "{err}");
    let err = interpolate_chunk(&current, &[vec![1.0]], 5)
        .unwrap_err()
        .to_string();
    assert!(err.contains("row 0 has 1 values, expected 2"), "{err}");
    let err = interpolate_chunk(&current, &[vec![1.0, f64::NAN]], 5)
        .unwrap_err()
        .to_string();
    assert!(err.contains("column 1 is not finite"), "{err}");
    assert!(interpolate_chunk(&current, &Vec::<Vec<f64>>::new(), 5).is_err());
}

fn ramp_rows(n: usize) -> Vec<UnifiedRow> {
    (0..n)
        .map(|t| {
            std::array::from_fn(|d| {
                if d < 8 {
                    (t * t) as f64 * 0.01 * (d + 1) as f64
                } else {
                    0.0
                }
            })
        })
        .collect()
}

#[test]
fn action_value_inputs_group_scaled_deltas() {
    let rows = ramp_rows(21); // T = 20
    let mut eta = [1.0; UNIFIED_DIM];
    eta[0] = 20.0;
    let inputs = action_value_inputs(&rows, &eta, TEMPORAL_FACTOR).expect("inputs");
    assert_eq!(inputs.state, rows[0]);
    assert_eq!(inputs.delta_chunks.len(), 5);
    assert_eq!(inputs.tokens(), 6, "T_a = 1 + ceil(20 / 4)");
    assert_eq!(inputs.padded, 0);
    assert!(
        inputs
            .delta_chunks
            .iter()
            .all(|c| c.len() == 4 * UNIFIED_DIM)
    );
    // chunk 1, delta index 2 is delta_7 = (a_7 - a_6) * eta
    let d7_0 = (rows[7][0] - rows[6][0]) * 20.0;
    let d7_3 = rows[7][3] - rows[6][3];
    assert!((inputs.delta_chunks[1][2 * UNIFIED_DIM] - d7_0).abs() < 1e-12);
    assert!((inputs.delta_chunks[1][2 * UNIFIED_DIM + 3] - d7_3).abs() < 1e-12);

    let short = action_value_inputs(&rows[..7], &eta, 4).expect("T = 6");
    assert_eq!((short.delta_chunks.len(), short.padded), (2, 2));
    assert!(
        short.delta_chunks[1][2 * UNIFIED_DIM..]
            .iter()
            .all(|&v| v == 0.0),
        "zero padding"
    );
    assert!(
        short.delta_chunks[1][..2 * UNIFIED_DIM]
            .iter()
            .any(|&v| v != 0.0)
    );
    let only_state = action_value_inputs(&rows[..1], &eta, 4).expect("T = 0");
    assert_eq!(only_state.tokens(), 1);
    assert!(action_value_inputs(&rows, &eta, 0).is_err());
    assert!(action_value_inputs(&[], &eta, 4).is_err());
}

#[test]
fn eta_is_one_over_delta_std() {
    let clips = vec![ramp_rows(9), ramp_rows(5)];
    let eta = eta_from_delta_std(&clips, 1e-9).expect("eta");
    assert_eq!(eta[10], 1.0, "unused slot");
    let deltas: Vec<f64> = clips
        .iter()
        .flat_map(|c| c.windows(2).map(|w| w[1][2] - w[0][2]).collect::<Vec<_>>())
        .collect();
    let n = deltas.len() as f64;
    let mean = deltas.iter().sum::<f64>() / n;
    let std = (deltas.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!((eta[2] - 1.0 / std).abs() < 1e-9 * eta[2]);
}

fn registry() -> Registry {
    Registry::load(&bundled_robots_dir()).expect("registry")
}

#[test]
fn ik_reaches_a_reachable_pose_and_reports_an_unreachable_one() {
    let reg = registry();
    let panda = reg.get("franka_panda").expect("panda");
    let model = panda.model();
    let tcp = model.link_index("panda_tcp").expect("tcp");
    let goal_q = vec![0.4, -0.3, 0.2, -2.0, 0.1, 1.9, 0.5, 0.04];
    let goal = model.forward(&goal_q).expect("fk")[tcp];
    let options = IkOptions::default();
    let solution = solve_ik(model, tcp, &goal, &PANDA_HOME, &options).expect("ik");
    assert!(solution.converged, "{solution:?}");
    assert!(solution.position_error < options.position_tolerance);
    let reached = model.forward(&solution.joints).expect("fk")[tcp];
    assert!((reached.translation.vector - goal.translation.vector).norm() < 1e-4);
    let mut q = solution.joints.clone();
    model
        .check_row(0, &mut q, Clamp::Reject)
        .expect("solution within the URDF limits");

    let far = Isometry3::from_parts(Translation3::new(3.0, 0.0, 0.5), UnitQuaternion::identity());
    let miss = solve_ik(model, tcp, &far, &PANDA_HOME, &options).expect("ik runs");
    assert!(!miss.converged && miss.position_error > 1.5, "{miss:?}");
    let mut bad_seed = PANDA_HOME.to_vec();
    bad_seed[3] = 1.0;
    assert!(
        solve_ik(model, tcp, &goal, &bad_seed, &options).is_err(),
        "seed outside limits"
    );
}

#[test]
fn panda_pick_retargets_to_ur5e_with_per_frame_errors() {
    let reg = registry();
    let panda = reg.get("franka_panda").expect("panda");
    let ur5e = reg.get("ur5e").expect("ur5e");
    let pick = panda_pick(panda).expect("pick");
    assert!(pick.worst_position_error < 1e-4);
    let mut seed_row = [0.0; UNIFIED_DIM];
    seed_row[..6].copy_from_slice(&[0.0, -1.9, 1.9, -1.57, -1.57, 0.0]);
    seed_row[7] = 1.0;
    let seed = ur5e
        .mapping()
        .unpack_row(ur5e.model(), 0, &seed_row, Clamp::Reject)
        .expect("seed");
    let spec = RetargetSpec {
        source_link: "panda_tcp",
        target_link: "ur5e_tcp",
        target_from_source: Isometry3::identity(),
        gripper_side: Some(Side::Left),
        seed,
    };
    let out = retarget(panda, &pick.rows, ur5e, &spec, &IkOptions::default()).expect("retarget");
    assert_eq!(out.rows.len(), pick.rows.len());
    assert_eq!(out.frames.len(), pick.rows.len());
    assert!(out.frames.iter().all(|f| f.converged), "{:?}", out.frames);
    let src_tcp = panda.model().link_index("panda_tcp").expect("tcp");
    let dst_tcp = ur5e.model().link_index("ur5e_tcp").expect("tcp");
    for (src, dst) in pick.rows.iter().zip(&out.rows) {
        let a = panda.model().forward(src).expect("fk")[src_tcp];
        let b = ur5e.model().forward(dst).expect("fk")[dst_tcp];
        assert!((a.translation.vector - b.translation.vector).norm() < 2e-4);
        let ga = panda
            .mapping()
            .opening_from_native(Side::Left, src)
            .expect("panda gripper");
        let gb = ur5e
            .mapping()
            .opening_from_native(Side::Left, dst)
            .expect("ur5e gripper");
        assert!((ga - gb).abs() < 1e-12, "gripper opening copied");
    }
    let packed = ur5e
        .mapping()
        .pack(ur5e.model(), &out.rows, Clamp::Reject)
        .expect("packs");
    assert!(packed.iter().all(|r| r[6] == 0.0));
    let bad = RetargetSpec {
        target_link: "nope",
        ..spec
    };
    assert!(retarget(panda, &pick.rows, ur5e, &bad, &IkOptions::default()).is_err());
}
