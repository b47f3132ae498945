//! Writing world-model checkpoint folders (layout names in `pelican_data::checkpoint`; reading
//! them back is inference, `pelican_models::world_model::checkpoint`). While training, a folder
//! also holds `optimizer.safetensors`, `ema.safetensors` and `train_state.json`.

use std::path::Path;

use pelican_models::world_model::WorldModel;
use pelican_models::world_model::error::{Result, WorldModelError};

pub use pelican_data::checkpoint::{
    BUFFERS_FILE, CONFIG_FILE, EMA_FILE, MODEL_FILE, OPTIMIZER_FILE, STATE_FILE,
};
pub use pelican_models::world_model::checkpoint::{load_model, read_config};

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
