//! `pelican train world-model`: the world-model training recipe of report Sec. 3.1 / 3.4
//! (flow matching, teacher forcing, 4-step ODE distillation) on pre-encoded latent clips, with
//! a progress bar; finished stages are skipped, so rerunning the same command resumes.
//!
//! `pelican train evaluator`: the Qwen3-VL evaluator of report Sec. 4.1 (stage full from
//! scratch, stage lora on a frozen base) on episode folders, with a progress bar, resumable,
//! ending with a JSON summary whose validation metrics come from `pelican_stats`.

use pelican_engine::components::Component;
use pelican_models::world_model::{DitConfig, TextSource};
use pelican_train::evaluator::{
    EpisodeSet, EvaluatorStage, EvaluatorTrainConfig, EvaluatorTrainer, TrainError,
    ValidationReport,
};
use pelican_train::world_model::{LatentDataset, WorldModelTrainSpec, train_world_model};

use super::world_model_data;
use crate::cli::{EvaluatorStageArg, TrainCommand, TrainEvaluatorArgs, TrainWorldModelArgs};
use crate::error::CliError;

pub fn run(command: TrainCommand) -> Result<(), CliError> {
    match command {
        TrainCommand::WorldModel(args) => world_model(args),
        TrainCommand::Evaluator(args) => evaluator(args),
    }
}

fn world_model(mut args: TrainWorldModelArgs) -> Result<(), CliError> {
    let text = std::fs::read_to_string(&args.config).map_err(|source| CliError::Read {
        path: args.config.clone(),
        source,
    })?;
    let mut value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| CliError::Input {
            path: args.config.clone(),
            reason: format!("malformed JSON: {e}"),
        })?;
    let keys = super::backend::take_config_keys(&mut value).map_err(|reason| CliError::Input {
        path: args.config.clone(),
        reason,
    })?;
    // Before the episodes are read or encoded: a device this build lacks fails at once.
    let device = super::backend::training_device(&args.backend.over(&keys), Component::WorldModel)?;
    // LeRobot datasets become episode folders beside --episodes (imported once, reused).
    let imported = super::lerobot_import::import_all(
        &args.lerobot.lerobot,
        &args.lerobot.mapping,
        &args.out.join("lerobot"),
        args.lerobot.lerobot_size,
    )?;
    args.episodes.extend(imported);
    if super::train_pixel::is_pixel_config(&value) {
        return super::train_pixel::run(&args, &value, &device);
    }
    if let Some(dir) = &args.init_from {
        return Err(CliError::Input {
            path: dir.clone(),
            reason: "--init-from applies to the pixel backbone only; the latent DiT's stages \
                     each start from the previous stage's folder"
                .into(),
        });
    }
    let mut spec = parse_spec(&value.to_string()).map_err(|reason| CliError::Input {
        path: args.config.clone(),
        reason: format!("expected a training spec {{\"model\":..,\"stages\":[..]}}: {reason}"),
    })?;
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
    // A line on stderr every few seconds when no terminal shows the bar (CI logs).
    let _heartbeat = crate::progress::heartbeat(&bar, "pelican train world-model");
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

/// Default steps / learning rate per stage, sized on the 2-core machine (see the README).
fn stage_defaults(stage: EvaluatorStage) -> (u64, f64) {
    match stage {
        EvaluatorStage::Full => (500, 1e-3),
        EvaluatorStage::Lora => (300, 2e-3),
    }
}

/// The stage's defaults ([`stage_defaults`]) with the fields a `--config` file gives laid over
/// them (objects merged key by key), so a file naming only `invalid_rate` keeps the stage's
/// step count and learning rate.
fn evaluator_settings(
    stage: EvaluatorStage,
    file: Option<&str>,
) -> Result<EvaluatorTrainConfig, String> {
    fn overlay(target: &mut serde_json::Value, over: serde_json::Value) {
        match (target, over) {
            (serde_json::Value::Object(t), serde_json::Value::Object(o)) => {
                for (key, v) in o {
                    overlay(t.entry(key).or_insert(serde_json::Value::Null), v);
                }
            }
            (t, o) => *t = o,
        }
    }
    let (steps, lr) = stage_defaults(stage);
    let mut base = EvaluatorTrainConfig {
        steps,
        ..EvaluatorTrainConfig::default()
    };
    base.optimizer.lr = lr;
    let mut value = serde_json::to_value(&base).map_err(|e| e.to_string())?;
    if let Some(text) = file {
        overlay(
            &mut value,
            serde_json::from_str(text).map_err(|e| e.to_string())?,
        );
    }
    serde_json::from_value(value).map_err(|e| e.to_string())
}

fn evaluator(args: TrainEvaluatorArgs) -> Result<(), CliError> {
    let stage = match args.stage {
        EvaluatorStageArg::Full => EvaluatorStage::Full,
        EvaluatorStageArg::Lora => EvaluatorStage::Lora,
    };
    let (mut cfg, keys) = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|source| CliError::Read {
                path: path.clone(),
                source,
            })?;
            let input = |reason: String| CliError::Input {
                path: path.clone(),
                reason: format!("expected evaluator training settings: {reason}"),
            };
            let mut value: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| input(e.to_string()))?;
            let keys = super::backend::take_config_keys(&mut value).map_err(input)?;
            (
                evaluator_settings(stage, Some(&value.to_string())).map_err(input)?,
                keys,
            )
        }
        None => (
            evaluator_settings(stage, None).map_err(CliError::Model)?,
            crate::cli::BackendArgs::default(),
        ),
    };
    // Before the episodes are read: a device this build lacks fails at once.
    let device = super::backend::training_device(&args.backend.over(&keys), Component::Evaluator)?;
    cfg.stage = stage;
    cfg.seed = args.seed;
    if let Some(steps) = args.steps {
        cfg.steps = steps;
    }
    if let Some(batch) = args.batch {
        cfg.batch_size = batch;
    }
    if let Some(lr) = args.lr {
        cfg.optimizer.lr = lr;
    }
    let load = |dirs: &[std::path::PathBuf]| -> Result<Vec<EpisodeSet>, CliError> {
        dirs.iter()
            .map(|d| {
                EpisodeSet::load(d).map_err(|e| CliError::Input {
                    path: d.clone(),
                    reason: e.to_string(),
                })
            })
            .collect()
    };
    // LeRobot datasets become episode folders beside --data (imported once, reused).
    let mut data = args.data.clone();
    data.extend(super::lerobot_import::import_all(
        &args.lerobot.lerobot,
        &args.lerobot.mapping,
        &args.out.join("lerobot"),
        args.lerobot.lerobot_size,
    )?);
    let train = load(&data)?;
    let val = load(&args.val_data)?;
    let model_err = |e: TrainError| CliError::Model(e.to_string());
    let mut trainer =
        EvaluatorTrainer::new_on(cfg, &args.out, args.base.as_deref(), train, val, &device)
            .map_err(model_err)?;
    let start_step = trainer.step_count();
    let total = trainer.config().steps;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps (eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(start_step);
    // A line on stderr every few seconds when no terminal shows the bar (CI logs).
    let _heartbeat = crate::progress::heartbeat(&bar, "pelican train evaluator");
    let mut recent: std::collections::VecDeque<f64> = std::collections::VecDeque::new();
    let mut step_seconds = Vec::new();
    trainer
        .run(&mut |p| {
            bar.set_position(p.step);
            recent.push_back(p.loss);
            if recent.len() > 20 {
                recent.pop_front();
            }
            step_seconds.push(p.step_s);
            let mean = recent.iter().sum::<f64>() / recent.len() as f64;
            bar.set_message(format!(
                "loss {:.3} (q {:.3} p {:.3} a {:.3}, aux {:.3}) avg20 {mean:.3} lr {:.1e} {:.2}s/step",
                p.loss, p.loss_success, p.loss_progress, p.loss_validity, p.loss_aux, p.lr, p.step_s
            ));
            true
        })
        .map_err(model_err)?;
    bar.finish_and_clear();
    let validation = trainer.validate().map_err(model_err)?;
    let metrics = validation.as_ref().map(validation_metrics).transpose()?;
    if let Some(m) = &metrics {
        let path = args.out.join("validation.json");
        let text = serde_json::to_string_pretty(m).unwrap_or_default();
        std::fs::write(&path, text).map_err(|source| CliError::Read {
            path: path.clone(),
            source,
        })?;
    }
    let (train_episodes, val_episodes) = trainer.split_sizes();
    let seconds_per_step = if step_seconds.is_empty() {
        None
    } else {
        // the first step also warms caches: report the median
        let mut s = step_seconds.clone();
        s.sort_by(f64::total_cmp);
        Some(s[s.len() / 2])
    };
    let batch = trainer.config().batch_size as f64;
    let summary = serde_json::json!({
        "stage": stage.name(),
        "out": args.out.display().to_string(),
        "steps": trainer.step_count(),
        "steps_this_run": trainer.step_count() - start_step,
        "batch": trainer.config().batch_size,
        "final_loss": recent.back(),
        "mean_loss_last_20": (!recent.is_empty()).then(|| recent.iter().sum::<f64>() / recent.len() as f64),
        "seconds_per_step": seconds_per_step,
        "clips_per_second": seconds_per_step.map(|s| batch / s),
        "train_episodes": train_episodes,
        "val_episodes": val_episodes,
        "trainable_parameters": trainer.trainable_parameters(),
        "validation": metrics,
    });
    println!("{summary}");
    Ok(())
}

/// Success accuracy / AUROC / calibration, progress MAE and validity accuracy / AUROC of the
/// held-out predictions.
fn validation_metrics(v: &ValidationReport) -> Result<serde_json::Value, CliError> {
    let stats = |e: pelican_stats::StatsError| CliError::Model(format!("validation metrics: {e}"));
    let success =
        pelican_stats::calibration::calibration(&v.success_labels, &v.q, 0.5).map_err(stats)?;
    let validity =
        pelican_stats::calibration::calibration(&v.valid_labels, &v.a, 0.5).map_err(stats)?;
    Ok(serde_json::json!({
        "episodes": v.episodes,
        "clips": v.clips,
        "success": success,
        "success_rate_true": v.success_labels.iter().filter(|&&s| s).count() as f64 / v.episodes.max(1) as f64,
        "success_rate_estimated": v.q.iter().sum::<f64>() / v.episodes.max(1) as f64,
        "progress_mae_levels": v.progress_mae_levels,
        "validity": validity,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_file_overrides_only_the_fields_it_names() {
        let lora =
            evaluator_settings(EvaluatorStage::Lora, Some(r#"{"invalid_rate": 0.0}"#)).unwrap();
        assert_eq!((lora.steps, lora.optimizer.lr), (300, 2e-3));
        assert_eq!(lora.invalid_rate, 0.0);
        let full = evaluator_settings(
            EvaluatorStage::Full,
            Some(r#"{"steps": 40, "model": {"initializer_range": 0.05}}"#),
        )
        .unwrap();
        assert_eq!((full.steps, full.optimizer.lr), (40, 1e-3));
        assert_eq!(full.model.initializer_range, 0.05);
        // Fields of the nested model spec the file does not name keep their defaults.
        assert_eq!(
            full.model.frame_side,
            EvaluatorTrainConfig::default().model.frame_side
        );
        assert_eq!(
            full.invalid_rate,
            EvaluatorTrainConfig::default().invalid_rate
        );
        let plain = evaluator_settings(EvaluatorStage::Full, None).unwrap();
        assert_eq!((plain.steps, plain.optimizer.lr), (500, 1e-3));
        let err =
            evaluator_settings(EvaluatorStage::Full, Some(r#"{"steps": "many"}"#)).unwrap_err();
        assert!(err.contains("invalid type"), "{err}");
    }
}
