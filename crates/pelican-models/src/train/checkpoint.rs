//! Checkpoint layout: a folder with `config.json` (the `DitConfig`), `model.safetensors`
//! (trainable parameters), `buffers.safetensors` (MoE selection biases), and, while training,
//! `optimizer.safetensors`, `ema.safetensors` and `train_state.json`.

use std::path::Path;

use candle_core::Device;

use crate::world_model::error::{Result, WorldModelError};
use crate::world_model::{DitConfig, Params, WorldModel};

pub const CONFIG_FILE: &str = "config.json";
pub const MODEL_FILE: &str = "model.safetensors";
pub const BUFFERS_FILE: &str = "buffers.safetensors";
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
pub const EMA_FILE: &str = "ema.safetensors";
pub const STATE_FILE: &str = "train_state.json";

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> WorldModelError + '_ {
    move |source| WorldModelError::Io {
        path: path.into(),
        source,
    }
}

/// Write `config.json`, `model.safetensors` and `buffers.safetensors`.
pub fn save_model(dir: &Path, model: &WorldModel) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let cfg_path = dir.join(CONFIG_FILE);
    let json =
        serde_json::to_string_pretty(model.config()).map_err(|source| WorldModelError::Json {
            path: cfg_path.clone(),
            source,
        })?;
    std::fs::write(&cfg_path, json).map_err(io(&cfg_path))?;
    model.params().varmap().save(dir.join(MODEL_FILE))?;
    model.params().buffers().save(dir.join(BUFFERS_FILE))?;
    Ok(())
}

pub fn read_config(dir: &Path) -> Result<DitConfig> {
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let cfg: DitConfig =
        serde_json::from_str(&text).map_err(|source| WorldModelError::Json { path, source })?;
    cfg.validate()?;
    Ok(cfg)
}

/// Load a checkpoint folder; `use_ema` takes `ema.safetensors` instead of `model.safetensors`.
pub fn load_model(dir: &Path, device: &Device, use_ema: bool) -> Result<WorldModel> {
    let cfg = read_config(dir)?;
    let params = Params::new(0, device);
    let model = WorldModel::new(&cfg, &params)?;
    let weights = dir.join(if use_ema { EMA_FILE } else { MODEL_FILE });
    let mut vm = params.varmap().clone();
    vm.load(&weights).map_err(|e| WorldModelError::Checkpoint {
        path: weights.clone(),
        reason: e.to_string(),
    })?;
    let buffers = dir.join(BUFFERS_FILE);
    let mut bm = params.buffers().clone();
    bm.load(&buffers).map_err(|e| WorldModelError::Checkpoint {
        path: buffers.clone(),
        reason: e.to_string(),
    })?;
    Ok(model)
}
