//! AdamW with linear warmup (report Sec. 4.1 "Implementation details": 1000-step linear
//! warmup, then constant), with its moments kept by parameter name so that training resumes
//! exactly from a checkpoint (candle's `AdamW` keeps them private).

use std::collections::HashMap;
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};

use pelican_models::world_model::error::{Result, WorldModelError};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamWConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    pub warmup_steps: u64,
    /// Clip the global gradient norm to this value (none when 0).
    pub max_grad_norm: f64,
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self {
            lr: 5e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 1e-3,
            warmup_steps: 50,
            max_grad_norm: 1.0,
        }
    }
}

impl AdamWConfig {
    /// Learning rate at (1-based) step `step`.
    pub fn lr_at(&self, step: u64) -> f64 {
        if self.warmup_steps == 0 {
            self.lr
        } else {
            self.lr * (step as f64 / self.warmup_steps as f64).min(1.0)
        }
    }
}

struct Slot {
    var: Var,
    m: Tensor,
    v: Tensor,
}

pub struct AdamW {
    cfg: AdamWConfig,
    slots: Vec<(String, Slot)>,
    step: u64,
}

impl std::fmt::Debug for AdamW {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AdamW")
            .field("cfg", &self.cfg)
            .field("step", &self.step)
            .finish()
    }
}

impl AdamW {
    /// Optimise the named variables (sorted by name for a reproducible update order).
    pub fn new(mut vars: Vec<(String, Var)>, cfg: AdamWConfig) -> Result<Self> {
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let slots = vars
            .into_iter()
            .map(|(n, var)| {
                let m = var.as_tensor().zeros_like()?;
                let v = var.as_tensor().zeros_like()?;
                Ok((n, Slot { var, m, v }))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            cfg,
            slots,
            step: 0,
        })
    }

    pub fn step_count(&self) -> u64 {
        self.step
    }

    pub fn config(&self) -> &AdamWConfig {
        &self.cfg
    }

    /// Sets the peak learning rate (what warm-up ramps to) for the coming steps: schedules
    /// beyond warm-up-then-constant (e.g. cosine decay) are computed by the caller.
    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// Global gradient L2 norm.
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f64> {
        let mut total = 0f64;
        for (_, s) in &self.slots {
            if let Some(g) = grads.get(s.var.as_tensor()) {
                total += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        Ok(total.sqrt())
    }

    /// One update; returns the learning rate used.
    pub fn step(&mut self, grads: &GradStore) -> Result<f64> {
        self.step += 1;
        let lr = self.cfg.lr_at(self.step);
        let clip = if self.cfg.max_grad_norm > 0.0 {
            let n = self.grad_norm(grads)?;
            if n > self.cfg.max_grad_norm {
                self.cfg.max_grad_norm / n
            } else {
                1.0
            }
        } else {
            1.0
        };
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let bc1 = 1.0 - b1.powi(self.step as i32);
        let bc2 = 1.0 - b2.powi(self.step as i32);
        for (_, s) in &mut self.slots {
            let Some(g) = grads.get(s.var.as_tensor()) else {
                continue;
            };
            // Detach: the gradient's own op graph references the forward pass; keeping it in
            // the moments would retain every step's activations.
            let g = g.detach().affine(clip, 0.0)?;
            s.m = ((s.m.affine(b1, 0.0))? + g.affine(1.0 - b1, 0.0)?)?;
            s.v = ((s.v.affine(b2, 0.0))? + g.sqr()?.affine(1.0 - b2, 0.0)?)?;
            let m_hat = s.m.affine(1.0 / bc1, 0.0)?;
            let v_hat = s.v.affine(1.0 / bc2, 0.0)?;
            let update = (m_hat / (v_hat.sqrt()? + self.cfg.eps)?)?;
            let theta = s
                .var
                .as_tensor()
                .affine(1.0 - lr * self.cfg.weight_decay, 0.0)?;
            s.var.set(&(theta - update.affine(lr, 0.0)?)?)?;
        }
        Ok(lr)
    }

    /// Save moments (`m.<name>`, `v.<name>`) and the step counter.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut t = HashMap::new();
        for (n, s) in &self.slots {
            t.insert(format!("m.{n}"), s.m.clone());
            t.insert(format!("v.{n}"), s.v.clone());
        }
        t.insert(
            "step".to_string(),
            Tensor::new(&[self.step as u32], &candle_core::Device::Cpu)?,
        );
        candle_core::safetensors::save(&t, path)?;
        Ok(())
    }

    /// Restore what [`AdamW::save`] wrote.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let dev = self
            .slots
            .first()
            .map(|(_, s)| s.var.device().clone())
            .unwrap_or(candle_core::Device::Cpu);
        let mut t = candle_core::safetensors::load(path, &dev)?;
        let missing = |name: &str| WorldModelError::Checkpoint {
            path: path.into(),
            reason: format!("missing {name}"),
        };
        for (n, s) in &mut self.slots {
            s.m = t.remove(&format!("m.{n}")).ok_or_else(|| missing(n))?;
            s.v = t.remove(&format!("v.{n}")).ok_or_else(|| missing(n))?;
        }
        let step = t.remove("step").ok_or_else(|| missing("step"))?;
        self.step = u64::from(step.to_vec1::<u32>()?[0]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn adamw_follows_the_reference_update_and_keeps_no_graph() -> Result<()> {
        let var = Var::from_vec(vec![1.0f32, -2.0], 2, &Device::Cpu)?;
        let cfg = AdamWConfig {
            lr: 0.1,
            weight_decay: 0.5,
            warmup_steps: 0,
            max_grad_norm: 0.0,
            ..Default::default()
        };
        let mut opt = AdamW::new(vec![("w".to_string(), var.clone())], cfg)?;
        // loss = sum(w^2): g = 2w; first Adam step moves each weight by lr * sign(g) after decay.
        let grads = var.as_tensor().sqr()?.sum_all()?.backward()?;
        opt.step(&grads)?;
        let w = var.as_tensor().to_vec1::<f32>()?;
        let want = [1.0 * (1.0 - 0.05) - 0.1, -2.0 * (1.0 - 0.05) + 0.1];
        for (a, b) in w.iter().zip(want) {
            assert!((a - b).abs() < 1e-5, "{w:?} vs {want:?}");
        }
        for (_, s) in &opt.slots {
            assert!(
                !s.m.track_op() && !s.v.track_op(),
                "moments must not hold the forward graph"
            );
        }
        Ok(())
    }
}
