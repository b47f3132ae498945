//! Renders example action videos into `crates/pelican-embodiment/examples_out/` (or the folder
//! given as the first argument): a Panda pick motion planned with IK, the same motion
//! retargeted to UR5e, iiwa14 and Sawyer (report Sec. 4.9), and a bimanual Piper motion.
//!
//! `cargo run --release -p pelican-embodiment --example action_videos [OUT_DIR]`

use std::path::PathBuf;

use pelican_embodiment::ik::{IkOptions, RetargetSpec, retarget};
use pelican_embodiment::motions::{bimanual_wave, panda_pick};
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_embodiment::{ActionRows, Clamp, Registry, Result, Side, render_to_dir};

fn main() -> Result<()> {
    let out = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/examples_out")));
    let registry = Registry::load(&bundled_robots_dir())?;
    let panda = registry.get("franka_panda")?;
    let pick = panda_pick(panda)?;
    let camera = panda.camera("front")?;
    let written = render_to_dir(
        panda,
        camera,
        ActionRows::Native(&pick.rows),
        Clamp::Reject,
        &out.join("franka_panda_pick"),
        10.0,
    )?;
    println!(
        "franka_panda pick: {} frames, worst IK error {:.2e} m",
        written.frames.len(),
        pick.worst_position_error
    );

    for (name, tcp) in [
        ("ur5e", "ur5e_tcp"),
        ("kuka_iiwa14", "iiwa_tcp"),
        ("sawyer", "right_gripper_tcp"),
    ] {
        let robot = registry.get(name)?;
        let seed =
            robot
                .mapping()
                .unpack_row(robot.model(), 0, &robot_home(name), Clamp::Reject)?;
        let spec = RetargetSpec {
            source_link: "panda_tcp",
            target_link: tcp,
            target_from_source: nalgebra::Isometry3::identity(),
            gripper_side: Some(Side::Left),
            seed,
        };
        let result = retarget(panda, &pick.rows, robot, &spec, &IkOptions::default())?;
        let worst = result
            .frames
            .iter()
            .map(|f| f.position_error)
            .fold(0.0, f64::max);
        let converged = result.frames.iter().filter(|f| f.converged).count();
        let camera = robot.camera("front")?;
        render_to_dir(
            robot,
            camera,
            ActionRows::Native(&result.rows),
            Clamp::Reject,
            &out.join(format!("{name}_retargeted_pick")),
            10.0,
        )?;
        println!(
            "{name}: retargeted {converged}/{} frames converged, worst position error {worst:.2e} m",
            result.frames.len()
        );
    }

    let piper = registry.get("piper_bimanual")?;
    let rows = bimanual_wave(piper, 30)?;
    let camera = piper.camera("front")?;
    let written = render_to_dir(
        piper,
        camera,
        ActionRows::Unified(&rows),
        Clamp::Reject,
        &out.join("piper_bimanual"),
        10.0,
    )?;
    println!("piper_bimanual: {} frames", written.frames.len());
    Ok(())
}

/// A comfortable starting configuration (unified row) for each retargeting target.
fn robot_home(name: &str) -> [f64; 28] {
    let mut row = [0.0; 28];
    let arm: &[f64] = match name {
        "ur5e" => &[0.0, -1.9, 1.9, -1.57, -1.57, 0.0],
        "kuka_iiwa14" => &[0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0],
        _ => &[0.0, -0.8, 0.0, 1.9, 0.0, 0.5, 1.57],
    };
    row[..arm.len()].copy_from_slice(arm);
    row[7] = 1.0;
    row
}
