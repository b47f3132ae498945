//! Measures the success rate of every named policy on test seeds (development aid).
use pelican_sim::{Split, Task, TaskKind, all_policies, execute};

fn main() -> pelican_sim::Result<()> {
    let task_name = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "pick_place".into());
    let n: u64 = std::env::args()
        .nth(2)
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let task = Task::bundled(TaskKind::parse(&task_name)?)?;
    let t0 = std::time::Instant::now();
    for p in all_policies() {
        let mut ok = 0;
        let mut prog = [0usize; 5];
        for i in 0..n {
            let seed = Split::Test.seed(i)?;
            let state = task.initial_state(seed)?;
            let chunk = p.act(&task, &state, seed)?;
            let out = execute(&task, &state, &chunk)?.outcome;
            ok += usize::from(out.success);
            prog[out.progress as usize] += 1;
        }
        println!(
            "{:18} {:5.1} %  progress {:?}",
            p.name,
            100.0 * ok as f64 / n as f64,
            prog
        );
    }
    println!(
        "{:.2} ms per episode (plan + execute)",
        t0.elapsed().as_secs_f64() * 1e3 / (n as f64 * 7.0)
    );
    Ok(())
}
