//! Reading a world-model checkpoint folder (the layout names are `pelican_data::checkpoint`):
//! `config.json` (the [`DitConfig`]), `model.safetensors` (trainable parameters) or
//! `ema.safetensors`, and `buffers.safetensors` (MoE selection biases). Loading is inference;
//! saving and the training-only files belong to `pelican-train`.

use std::path::Path;

use candle_core::Device;
use pelican_data::checkpoint::{BUFFERS_FILE, CONFIG_FILE, EMA_FILE, MODEL_FILE};

use crate::world_model::error::{Result, WorldModelError};
use crate::world_model::{DitConfig, Params, WorldModel};

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> WorldModelError + '_ {
    move |source| WorldModelError::Io {
        path: path.into(),
        source,
    }
}

/// Reads and validates `dir/config.json`.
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
