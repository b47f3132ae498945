//! Exponential moving average of the trainable parameters, kept by name; the EMA weights are
//! what a checkpoint's `ema.safetensors` holds and what inference should load.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Tensor, Var};

use pelican_models::world_model::error::{Result, WorldModelError};

#[derive(Debug)]
pub struct Ema {
    decay: f64,
    shadow: Vec<(String, Var, Tensor)>,
}

impl Ema {
    pub fn new(mut vars: Vec<(String, Var)>, decay: f64) -> Result<Self> {
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let shadow = vars
            .into_iter()
            .map(|(n, v)| Ok((n, v.clone(), v.as_tensor().detach().copy()?)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { decay, shadow })
    }

    /// `shadow = decay * shadow + (1 - decay) * param`; the decay warms up as
    /// `min(decay, (1 + step) / (10 + step))` so early averages are not dominated by init.
    pub fn update(&mut self, step: u64) -> Result<()> {
        let d = self.decay.min((1.0 + step as f64) / (10.0 + step as f64));
        for (_, var, sh) in &mut self.shadow {
            *sh = (sh.affine(d, 0.0)? + var.as_tensor().detach().affine(1.0 - d, 0.0)?)?;
        }
        Ok(())
    }

    pub fn tensors(&self) -> HashMap<String, Tensor> {
        self.shadow
            .iter()
            .map(|(n, _, t)| (n.clone(), t.clone()))
            .collect()
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        candle_core::safetensors::save(&self.tensors(), path)?;
        Ok(())
    }

    pub fn load(&mut self, path: &Path) -> Result<()> {
        let dev = self
            .shadow
            .first()
            .map(|(_, v, _)| v.device().clone())
            .unwrap_or(candle_core::Device::Cpu);
        let mut t = candle_core::safetensors::load(path, &dev)?;
        for (n, _, sh) in &mut self.shadow {
            *sh = t
                .remove(n.as_str())
                .ok_or_else(|| WorldModelError::Checkpoint {
                    path: path.into(),
                    reason: format!("missing EMA tensor {n}"),
                })?;
        }
        Ok(())
    }
}
