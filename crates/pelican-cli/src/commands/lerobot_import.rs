//! A LeRobot dataset and its mapping file as an `episodes-v1` folder, the input of `pelican
//! train world-model` and `pelican train evaluator` (`--lerobot DIR --mapping FILE`;
//! docs/lerobot.md, "Training on a LeRobot dataset"), and `pelican lerobot import`. The clips
//! themselves are `pelican_engine::lerobot`'s, which evaluation suites read too; this module
//! holds the command-line ends: one import, and the several `--lerobot` datasets of a training
//! run, each error naming the dataset it came from.

use std::path::{Path, PathBuf};

use pelican_engine::lerobot::{Clips, Robots, import};

use crate::cli::{LerobotCommand, LerobotImportArgs};
use crate::error::CliError;

fn input(path: &Path, reason: impl std::fmt::Display) -> CliError {
    CliError::Input {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

/// Imports every `--lerobot` dataset with its `--mapping` (one mapping for all, or one each)
/// into `<work>/lerobot-<i>/` (kept: a rerun reuses a complete import) and returns the
/// episodes-v1 folders. A refusal names the dataset (`--lerobot` number and folder) and its
/// mapping, since the error itself may only name a file inside either.
pub fn import_all(
    datasets: &[PathBuf],
    mappings: &[PathBuf],
    work: &Path,
    size: (u32, u32),
) -> Result<Vec<PathBuf>, CliError> {
    if datasets.is_empty() {
        return Ok(Vec::new());
    }
    if !(mappings.len() == 1 || mappings.len() == datasets.len()) {
        return Err(input(
            Path::new("--mapping"),
            format!(
                "{} mapping files for {} --lerobot datasets (give one, or one each)",
                mappings.len(),
                datasets.len()
            ),
        ));
    }
    let robots = super::embodiment::robots_dir(None);
    let mut out = Vec::new();
    for (i, dir) in datasets.iter().enumerate() {
        let mapping = &mappings[if mappings.len() == 1 { 0 } else { i }];
        let target = work.join(format!("lerobot-{i}"));
        if !target.join(pelican_data::episodes::MANIFEST_FILE).is_file() {
            if target.exists() {
                std::fs::remove_dir_all(&target).map_err(|source| CliError::Write {
                    path: target.clone(),
                    source,
                })?;
            }
            let summary = import(
                dir,
                mapping,
                Robots::Dir(&robots),
                &target,
                size,
                Clips::Strided(None),
            )
            .map_err(|e| {
                input(
                    dir,
                    format!(
                        "--lerobot dataset {} of {} (mapping {}): {e}",
                        i + 1,
                        datasets.len(),
                        mapping.display()
                    ),
                )
            })?;
            tracing::info!(
                dataset = %dir.display(),
                clips = summary.clips,
                episodes = summary.episodes,
                skipped = summary.skipped,
                stride = summary.stride,
                "LeRobot dataset imported"
            );
        }
        out.push(target);
    }
    Ok(out)
}

/// `pelican lerobot ...`.
pub fn run(command: LerobotCommand) -> Result<(), CliError> {
    match command {
        LerobotCommand::Import(args) => import_cmd(args),
    }
}

fn import_cmd(args: LerobotImportArgs) -> Result<(), CliError> {
    let clips = if args.whole_episodes {
        Clips::WholeEpisodes
    } else {
        Clips::Strided(args.stride)
    };
    if args.stride == Some(0) {
        return Err(input(Path::new("--stride"), "must be >= 1"));
    }
    let robots = super::embodiment::robots_dir(args.robots.as_deref());
    let started = std::time::Instant::now();
    let summary = import(
        &args.lerobot,
        &args.mapping,
        Robots::Dir(&robots),
        &args.out,
        args.size,
        clips,
    )?;
    println!(
        "{}",
        serde_json::json!({
            "out": args.out.display().to_string(),
            "format": pelican_data::episodes::FORMAT,
            "episodes": summary.episodes,
            "clips": summary.clips,
            "skipped_episodes": summary.skipped,
            "stride": summary.stride,
            "seconds": started.elapsed().as_secs_f64(),
        })
    );
    Ok(())
}
