//! Renders example action videos into `crates/pelican-embodiment/examples_out/` (or the folder
//! given as the first argument): a Panda pick motion planned with IK, the same motion
//! retargeted to UR5e, iiwa14 and Sawyer (report Sec. 4.9), and a bimanual Piper motion.
//! Each video is written as `<name>.gif` plus its middle frame as `<name>_middle.png`.
//!
//! `cargo run --release -p pelican-embodiment --example action_videos [OUT_DIR]`

use std::path::{Path, PathBuf};

use pelican_embodiment::ik::{IkOptions, RetargetSpec, retarget};
use pelican_embodiment::motions::{bimanual_wave, panda_pick};
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_embodiment::{
    ActionRows, Camera, Clamp, EmbodimentError, Registry, Result, Robot, Side, render_action_video,
    write_gif, write_png,
};

fn main() -> Result<()> {
    let out = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/examples_out")));
    std::fs::create_dir_all(&out).map_err(|source| EmbodimentError::Io {
        path: out.clone(),
        source,
    })?;
    let registry = Registry::load(&bundled_robots_dir())?;
    let panda = registry.get("franka_panda")?;
    let pick = panda_pick(panda)?;
    let n = write_video(
        panda,
        panda.camera("front")?,
        ActionRows::Native(&pick.rows),
        &out,
        "franka_panda_pick",
    )?;
    println!(
        "franka_panda pick: {n} frames, worst IK error {:.2e} m",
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
        let video = format!("{name}_retargeted_pick");
        write_video(
            robot,
            robot.camera("front")?,
            ActionRows::Native(&result.rows),
            &out,
            &video,
        )?;
        println!(
            "{name}: retargeted {converged}/{} frames converged, worst position error {worst:.2e} m",
            result.frames.len()
        );
    }

    let piper = registry.get("piper_bimanual")?;
    let rows = bimanual_wave(piper, 30)?;
    let n = write_video(
        piper,
        piper.camera("front")?,
        ActionRows::Unified(&rows),
        &out,
        "piper_bimanual_wave",
    )?;
    println!("piper_bimanual: {n} frames");
    Ok(())
}

/// Renders `rows`, writes `<name>.gif` (10 fps) and `<name>_middle.png`; returns the frame count.
fn write_video(
    robot: &Robot,
    camera: &Camera,
    rows: ActionRows<'_>,
    out: &Path,
    name: &str,
) -> Result<usize> {
    let frames = render_action_video(robot, camera, rows, Clamp::Reject)?;
    write_gif(&out.join(format!("{name}.gif")), &frames, 10.0)?;
    write_png(
        &out.join(format!("{name}_middle.png")),
        &frames[frames.len() / 2],
    )?;
    Ok(frames.len())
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
