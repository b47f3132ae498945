//! `pelican train world-model`: the world-model training recipe of report Sec. 3.1 / 3.4
//! (flow matching, teacher forcing, 4-step ODE distillation) on pre-encoded latent clips, with
//! a progress bar; finished stages are skipped, so rerunning the same command resumes.

use candle_core::Device;
use pelican_models::train::{LatentDataset, WorldModelTrainSpec, train_world_model};
use pelican_models::world_model::{DitConfig, TextSource};

use super::world_model_data;
use crate::cli::{TrainCommand, TrainWorldModelArgs};
use crate::error::CliError;

pub fn run(command: TrainCommand) -> Result<(), CliError> {
    match command {
        TrainCommand::WorldModel(args) => world_model(args),
    }
}

fn world_model(args: TrainWorldModelArgs) -> Result<(), CliError> {
    let text = std::fs::read_to_string(&args.config).map_err(|source| CliError::Read {
        path: args.config.clone(),
        source,
    })?;
    let mut spec = parse_spec(&text).map_err(|reason| CliError::Input {
        path: args.config.clone(),
        reason: format!("expected a training spec {{\"model\":..,\"stages\":[..]}}: {reason}"),
    })?;
    let device = Device::Cpu;
    let (data_path, prepared) = match &args.data {
        Some(path) => (path.clone(), None),
        None => {
            let prepared =
                world_model_data::prepare(&args.episodes, &args.out, spec.model.latent_channels)?;
            if let TextSource::TaskTable { num_tasks, .. } = &mut spec.model.text {
                *num_tasks = prepared.tasks.len();
            }
            (prepared.latents.clone(), Some(prepared))
        }
    };
    let data = LatentDataset::load(&data_path, &device).map_err(|e| CliError::Input {
        path: data_path.clone(),
        reason: e.to_string(),
    })?;
    let total: u64 = spec.stages.iter().map(|s| s.steps).sum();
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut done_before = 0u64;
    let mut current_stage = "";
    let mut last_loss = None;
    let last = train_world_model(&spec, &data, &args.out, &device, &mut |p| {
        if p.stage != current_stage {
            if !current_stage.is_empty() {
                done_before = bar.position();
            }
            current_stage = p.stage;
        }
        bar.set_position(done_before + p.step);
        bar.set_message(format!("{} loss {:.4} lr {:.2e}", p.stage, p.loss, p.lr));
        last_loss = Some(p.loss);
        true
    })
    .map_err(|e| CliError::Model(e.to_string()))?;
    bar.finish_and_clear();
    if let Some(prepared) = &prepared {
        for (i, stage) in spec.stages.iter().enumerate() {
            let dir = args.out.join(format!("{i}_{}", stage.stage.name()));
            if dir.join("config.json").exists() {
                world_model_data::complete_checkpoint(&dir, prepared)?;
            }
        }
    }
    println!(
        "{}",
        serde_json::json!({
            "checkpoint": last.display().to_string(),
            "last_loss": last_loss,
            "total_steps": total,
        })
    );
    Ok(())
}

/// Parses a training spec; `"model": {"preset": "cpu_small" | "tiny", ..}` starts from a preset
/// and overrides its top-level keys with the others given.
fn parse_spec(text: &str) -> Result<WorldModelTrainSpec, String> {
    let mut value: serde_json::Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
    if let Some(model) = value.get_mut("model")
        && let Some(preset) = model.get("preset").and_then(|p| p.as_str())
    {
        let base = match preset {
            "cpu_small" => DitConfig::cpu_small(),
            "tiny" => DitConfig::tiny(),
            other => {
                return Err(format!(
                    "model.preset must be cpu_small or tiny, got {other:?}"
                ));
            }
        };
        let mut merged = serde_json::to_value(base).map_err(|e| e.to_string())?;
        if let (Some(target), Some(overrides)) = (merged.as_object_mut(), model.as_object()) {
            for (key, v) in overrides.iter().filter(|(k, _)| k.as_str() != "preset") {
                target.insert(key.clone(), v.clone());
            }
        }
        *model = merged;
    }
    serde_json::from_value(value).map_err(|e| e.to_string())
}
