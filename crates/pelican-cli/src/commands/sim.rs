//! `pelican sim`: the built-in reference world (crates/pelican-sim).
//!
//! - `pelican sim generate` writes an episode dataset (the format documented in
//!   `pelican_data::episodes`) with a progress bar and prints a JSON summary.
//!   With `--format lerobot` the same episodes are written as a LeRobot v3.0 dataset
//!   ([`write_dataset`], shared with `pelican imagine`).
//! - `pelican sim policies` measures every named policy's true success rate on a split and
//!   prints it as JSON (the ground truth the demo's estimates are compared with).

use std::path::{Path, PathBuf};

use pelican_sim::dataset::{GenerateOptions, generate, run_policies};
use pelican_sim::{Split, Task, TaskKind, execute};

use crate::cli::{
    DatasetFormat, DatasetOutputArgs, SimCommand, SimGenerateArgs, SimPoliciesArgs, VideoCodecArg,
};
use crate::error::CliError;

pub fn run(command: SimCommand) -> Result<(), CliError> {
    match command {
        SimCommand::Generate(args) => generate_cmd(args),
        SimCommand::Policies(args) => policies_cmd(args),
    }
}

fn flag(name: &str) -> impl Fn(pelican_sim::SimError) -> CliError + '_ {
    move |e| CliError::Input {
        path: PathBuf::from(name),
        reason: e.to_string(),
    }
}

fn sim(e: pelican_sim::SimError) -> CliError {
    CliError::Model(format!("reference world: {e}"))
}

fn task_for(name: &str, width: Option<u32>, height: Option<u32>) -> Result<Task, CliError> {
    let kind = TaskKind::parse(name).map_err(flag("--task"))?;
    let task = Task::bundled(kind).map_err(sim)?;
    match (width, height) {
        (None, None) => Ok(task),
        (w, h) => {
            let w = w.unwrap_or(task.camera().width());
            let h = h.unwrap_or(task.camera().height());
            task.with_resolution(w, h).map_err(flag("--width/--height"))
        }
    }
}

/// Writes a dataset at `out` in the format of `output`: `write` produces an episodes-v1 folder
/// at the path it is given (`out` itself, or for `--format lerobot` a hidden sibling that is
/// exported with `pelican_data::lerobot::episodes_to_lerobot` and then removed, on success
/// and on failure alike). Returns what `write` returned.
pub(crate) fn write_dataset<T>(
    out: &Path,
    output: DatasetOutputArgs,
    write: impl FnOnce(&Path) -> Result<T, CliError>,
) -> Result<T, CliError> {
    match output.format {
        DatasetFormat::Episodes => write(out),
        DatasetFormat::Lerobot => {
            if out.exists() {
                return Err(CliError::Input {
                    path: out.to_path_buf(),
                    reason: "already exists; a LeRobot export needs a new folder".into(),
                });
            }
            let name = out
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_else(|| "dataset".into());
            let parent = out
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            let staging = parent.join(format!(".{name}.episodes-v1"));
            if staging.exists() {
                std::fs::remove_dir_all(&staging).map_err(|source| CliError::Write {
                    path: staging.clone(),
                    source,
                })?;
            }
            let result = write(&staging).and_then(|value| {
                let encode = pelican_data::lerobot::EncodeOptions {
                    codec: match output.video_codec {
                        VideoCodecArg::H264 => pelican_data::lerobot::VideoCodec::H264,
                        VideoCodecArg::Av1 => pelican_data::lerobot::VideoCodec::Av1,
                    },
                    ..pelican_data::lerobot::EncodeOptions::default()
                };
                pelican_data::lerobot::episodes_to_lerobot(&staging, out, encode, None)?;
                Ok(value)
            });
            let _ = std::fs::remove_dir_all(&staging);
            result
        }
    }
}

fn generate_cmd(args: SimGenerateArgs) -> Result<(), CliError> {
    let task = task_for(&args.task, args.width, args.height)?;
    let split = Split::parse(&args.split).map_err(flag("--split"))?;
    let policy = (args.policy != "all").then(|| args.policy.clone());
    run_policies(policy.as_deref()).map_err(flag("--policy"))?;
    let lerobot = args.output.format == DatasetFormat::Lerobot;
    let mut opts = GenerateOptions {
        episodes: args.episodes,
        split,
        seed_offset: args.seed_offset,
        policy,
        out: args.out.clone(),
        // the per-episode folders for people are not part of a LeRobot export
        episode_folders: !lerobot,
    };
    let bar = indicatif::ProgressBar::new(args.episodes as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} episodes ({per_sec}, eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let heartbeat = crate::progress::heartbeat(&bar, "pelican sim");
    let started = std::time::Instant::now();
    let manifest = write_dataset(&args.out, args.output, |dir| {
        opts.out = dir.to_path_buf();
        generate(&task, &opts, &mut |done, _, successes| {
            bar.set_position(done as u64);
            bar.set_message(format!(
                "{:.0} % success",
                100.0 * successes as f64 / done.max(1) as f64
            ));
        })
        .map_err(|e| CliError::Input {
            path: args.out.clone(),
            reason: e.to_string(),
        })
    })?;
    drop(heartbeat);
    bar.finish_and_clear();
    println!(
        "{}",
        serde_json::json!({
            "out": args.out.display().to_string(),
            "format": if lerobot { "lerobot-v3.0" } else { pelican_data::episodes::FORMAT },
            "task": manifest.task.name,
            "split": manifest.split,
            "seeds": manifest.seeds,
            "episodes": manifest.episodes,
            "successes": manifest.successes,
            "success_rate": manifest.successes as f64 / manifest.episodes.max(1) as f64,
            "policies": manifest.policies,
            "width": manifest.width,
            "height": manifest.height,
            "seconds": started.elapsed().as_secs_f64(),
        })
    );
    Ok(())
}

fn policies_cmd(args: SimPoliciesArgs) -> Result<(), CliError> {
    let task = task_for(&args.task, None, None)?;
    let split = Split::parse(&args.split).map_err(flag("--split"))?;
    if args.episodes == 0 {
        return Err(CliError::Input {
            path: PathBuf::from("--episodes"),
            reason: "must be >= 1".into(),
        });
    }
    let mut rates = serde_json::Map::new();
    for policy in run_policies(None).map_err(sim)? {
        let mut successes = 0usize;
        let mut progress = [0usize; 5];
        for i in 0..args.episodes {
            let seed = split
                .seed(args.seed_offset + i as u64)
                .map_err(flag("--seed-offset"))?;
            let state = task.initial_state(seed).map_err(sim)?;
            let chunk = policy.act(&task, &state, seed).map_err(sim)?;
            let outcome = execute(&task, &state, &chunk).map_err(sim)?.outcome;
            successes += usize::from(outcome.success);
            progress[usize::from(outcome.progress.min(4))] += 1;
        }
        rates.insert(
            policy.name.clone(),
            serde_json::json!({
                "success_rate": successes as f64 / args.episodes as f64,
                "successes": successes,
                "progress_histogram": progress,
            }),
        );
    }
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "task": task.name(),
            "split": split,
            "episodes": args.episodes,
            "seed_offset": args.seed_offset,
            "policies": rates,
        }))
        .unwrap_or_default()
    );
    Ok(())
}
