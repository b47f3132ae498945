//! Renders one episode as a strip (development aid): strip TASK SEED POLICY SIZE OUT.png
use pelican_sim::{Task, TaskKind, policy::policy_by_name, run_episode};
fn main() -> pelican_sim::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let size: u32 = a[4].parse().unwrap_or(64);
    let task = Task::bundled(TaskKind::parse(&a[1])?)?.with_resolution(size, size)?;
    let seed: u64 = a[2].parse().unwrap_or(0);
    let state = task.initial_state(seed)?;
    let chunk = policy_by_name(&a[3])?.act(&task, &state, seed)?;
    let ep = run_episode(&task, seed, &chunk)?;
    println!("success {} progress {}", ep.success, ep.progress);
    let mut out = image::RgbImage::new(size * 9, size * 2);
    for (k, f) in ep.rgb.iter().enumerate().step_by(2) {
        image::imageops::replace(&mut out, f, i64::from(size) * (k / 2) as i64, 0);
    }
    for (k, f) in ep.action_video.iter().enumerate().step_by(2) {
        image::imageops::replace(
            &mut out,
            f,
            i64::from(size) * (k / 2) as i64,
            i64::from(size),
        );
    }
    out.save(&a[5]).unwrap();
    Ok(())
}
