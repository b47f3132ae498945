//! `pelican train world-model`: the world-model training recipe of report Sec. 3.1 / 3.4
//! (flow matching, teacher forcing, 4-step ODE distillation) on pre-encoded latent clips, with
//! a progress bar; finished stages are skipped, so rerunning the same command resumes.

use candle_core::Device;
use pelican_models::train::{LatentDataset, WorldModelTrainSpec, train_world_model};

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
    let spec: WorldModelTrainSpec = serde_json::from_str(&text).map_err(|e| CliError::Input {
        path: args.config.clone(),
        reason: format!("expected a training spec {{\"model\":..,\"stages\":[..]}}: {e}"),
    })?;
    let device = Device::Cpu;
    let data = LatentDataset::load(&args.data, &device).map_err(|e| CliError::Input {
        path: args.data.clone(),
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
