//! `pelican train world-model` for the pixel-space backbone: a config whose `model.backbone`
//! is `"pixel_unet"` trains `pelican_train::pixel` on simulator episode folders and writes a
//! folder that `pelican serve --world-model` loads as it is (`config.json`,
//! `model.safetensors`, `tasks.json`). Rerunning the same command resumes from the last
//! checkpoint. Progress goes to stderr: a line at least every 15 s (CI logs are not terminals).

use std::path::Path;
use std::time::{Duration, Instant};

use candle_core::Device;
use pelican_models::pixel::PixelConfig;
use pelican_sim::dataset::EpisodeDataset;
use pelican_train::pixel::{PixelEpisodes, PixelTrainConfig, train_pixel_world_model_on};

use crate::cli::TrainWorldModelArgs;
use crate::error::CliError;

/// Seconds between progress lines on stderr.
const PROGRESS_EVERY: Duration = Duration::from_secs(15);

/// Whether a training config names the pixel-space backbone.
pub fn is_pixel_config(value: &serde_json::Value) -> bool {
    value["model"]["backbone"] == pelican_models::pixel::BACKBONE_TAG
}

/// Parses the config: `model` keys lie over the `cpu_small` preset, the other keys over the
/// trainer's defaults.
fn parse(value: &serde_json::Value, num_tasks: usize) -> Result<PixelTrainConfig, String> {
    let mut model =
        serde_json::to_value(PixelConfig::cpu_small(num_tasks)).map_err(|e| e.to_string())?;
    if let (Some(target), Some(given)) = (model.as_object_mut(), value["model"].as_object()) {
        for (k, v) in given {
            target.insert(k.clone(), v.clone());
        }
    }
    let mut cfg = value.clone();
    if let Some(obj) = cfg.as_object_mut() {
        obj.insert("model".into(), model);
    }
    let cfg: PixelTrainConfig = serde_json::from_value(cfg).map_err(|e| e.to_string())?;
    if cfg.model.num_tasks != num_tasks {
        return Err(format!(
            "model.num_tasks is {}, the episodes hold {num_tasks} task(s)",
            cfg.model.num_tasks
        ));
    }
    Ok(cfg)
}

fn input(path: &Path, reason: impl std::fmt::Display) -> CliError {
    CliError::Input {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

pub fn run(
    args: &TrainWorldModelArgs,
    value: &serde_json::Value,
    device: &Device,
) -> Result<(), CliError> {
    if args.episodes.is_empty() {
        return Err(input(
            &args.config,
            "the pixel backbone trains on simulator episodes: pass --episodes DIR",
        ));
    }
    // The task table: one entry per distinct instruction, in first-seen order.
    let mut tasks: Vec<String> = Vec::new();
    let mut sets = Vec::new();
    for dir in &args.episodes {
        let set = EpisodeDataset::load(dir).map_err(|e| input(dir, e))?;
        let instruction = set.manifest.task.instruction.clone();
        if !tasks.contains(&instruction) {
            tasks.push(instruction.clone());
        }
        let task = tasks.iter().position(|t| *t == instruction).unwrap_or(0) as u32;
        sets.push((dir.clone(), set, task));
    }
    let mut cfg = parse(value, tasks.len()).map_err(|reason| input(&args.config, reason))?;
    if let Some(dir) = &args.init_from {
        cfg.init_from = Some(dir.clone());
    }
    let frames = sets[0].1.frames;
    let mut data = PixelEpisodes::new(&cfg.model, frames);
    for (dir, set, task) in &sets {
        let s = cfg.model.frame_size;
        if set.width != s || set.height != s || set.frames != frames {
            return Err(input(
                dir,
                format!(
                    "episodes are {}x{} with {} frames; the model takes {s}x{s} with {frames}",
                    set.width, set.height, set.frames
                ),
            ));
        }
        // Per episode: frames of RGB (and of action video), and the unified rows.
        let (fb, jb) = (frames * s * s * 3, set.unified.len() / set.episodes.max(1));
        for e in 0..set.episodes {
            data.push(
                &cfg.model,
                &set.rgb[e * fb..(e + 1) * fb],
                &set.action_video[e * fb..(e + 1) * fb],
                &set.unified[e * jb..(e + 1) * jb],
                *task,
            )
            .map_err(|err| input(dir, format!("episode {e}: {err}")))?;
        }
    }
    drop(sets);
    std::fs::create_dir_all(&args.out).map_err(|source| CliError::Write {
        path: args.out.clone(),
        source,
    })?;
    let tasks_path = args.out.join("tasks.json");
    let tasks_text = serde_json::to_string_pretty(&tasks).map_err(|e| input(&tasks_path, e))?;
    std::fs::write(&tasks_path, tasks_text).map_err(|source| CliError::Write {
        path: tasks_path.clone(),
        source,
    })?;
    eprintln!(
        "pelican train world-model (pixel_unet): {} episodes, {} steps of batch {} into {}",
        data.len(),
        cfg.steps,
        cfg.batch,
        args.out.display()
    );
    let mut last_line = Instant::now();
    let summary = train_pixel_world_model_on(&cfg, &data, &args.out, device, &mut |p| {
        if last_line.elapsed() >= PROGRESS_EVERY || p.step == p.steps {
            eprintln!(
                "step {}/{} loss {:.5} lr {:.2e} grad norm {:.3} ({:.0} s)",
                p.step, p.steps, p.loss, p.lr, p.grad_norm, p.seconds
            );
            last_line = Instant::now();
        }
        true
    })
    .map_err(|e| CliError::Model(e.to_string()))?;
    println!(
        "{}",
        serde_json::json!({
            "checkpoint": args.out.display().to_string(),
            "backbone": pelican_models::pixel::BACKBONE_TAG,
            "steps": summary.steps,
            "last_loss": summary.final_loss,
            "parameters": summary.parameters,
            "seconds": summary.seconds,
        })
    );
    Ok(())
}
