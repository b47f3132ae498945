//! AdamW with linear warmup and cosine decay for evaluator training.
//!
//! The world model's [`crate::world_model::AdamW`] keeps a warmup-then-constant rate (its recipe);
//! the evaluator follows the usual fine-tuning schedule instead, so it has its own small
//! optimizer. Moments are kept by parameter name and saved next to the checkpoint, so a
//! resumed run continues exactly. Weight decay applies to matrices only (not to norm scales
//! and biases).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};

use super::error::{Result, ckpt_err};
use super::io;

/// Optimizer settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScheduleConfig {
    /// Peak learning rate.
    pub lr: f64,
    /// Learning rate at the last step, as a fraction of `lr`.
    pub min_lr_ratio: f64,
    /// Linear warmup over this fraction of the steps.
    pub warmup_fraction: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    /// Clip the global gradient norm to this (none when 0).
    pub max_grad_norm: f64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            min_lr_ratio: 0.1,
            warmup_fraction: 0.05,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.01,
            max_grad_norm: 1.0,
        }
    }
}

impl ScheduleConfig {
    /// Learning rate of (1-based) step `step` out of `total`: linear warmup to `lr`, then a
    /// cosine down to `min_lr_ratio * lr` at `total`.
    pub fn lr_at(&self, step: u64, total: u64) -> f64 {
        let total = total.max(1) as f64;
        let s = step as f64;
        let warmup = (self.warmup_fraction * total).round().max(1.0);
        if s <= warmup {
            return self.lr * s / warmup;
        }
        let t = ((s - warmup) / (total - warmup).max(1.0)).min(1.0);
        let floor = self.lr * self.min_lr_ratio;
        floor + (self.lr - floor) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

struct Slot {
    var: Var,
    m: Tensor,
    v: Tensor,
    decay: bool,
}

/// AdamW over named variables.
pub struct AdamW {
    cfg: ScheduleConfig,
    slots: BTreeMap<String, Slot>,
    step: u64,
}

impl std::fmt::Debug for AdamW {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AdamW")
            .field("cfg", &self.cfg)
            .field("params", &self.slots.len())
            .field("step", &self.step)
            .finish()
    }
}

impl AdamW {
    /// Optimises `vars` (by name; updated in name order, so runs are reproducible).
    pub fn new(vars: &BTreeMap<String, Var>, cfg: ScheduleConfig) -> Result<Self> {
        let slots = vars
            .iter()
            .map(|(n, var)| {
                let t = var.as_tensor();
                Ok((
                    n.clone(),
                    Slot {
                        var: var.clone(),
                        m: t.zeros_like()?,
                        v: t.zeros_like()?,
                        decay: t.rank() >= 2,
                    },
                ))
            })
            .collect::<Result<BTreeMap<_, _>>>()?;
        Ok(Self {
            cfg,
            slots,
            step: 0,
        })
    }

    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// Global L2 norm of the gradients of the optimised variables.
    pub fn grad_norm(&self, grads: &GradStore) -> Result<f64> {
        let mut total = 0f64;
        for s in self.slots.values() {
            if let Some(g) = grads.get(s.var.as_tensor()) {
                total += f64::from(g.sqr()?.sum_all()?.to_scalar::<f32>()?);
            }
        }
        Ok(total.sqrt())
    }

    /// One update at learning rate `lr`; returns the gradient norm before clipping.
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<f64> {
        self.step += 1;
        let norm = self.grad_norm(grads)?;
        let clip = if self.cfg.max_grad_norm > 0.0 && norm > self.cfg.max_grad_norm {
            self.cfg.max_grad_norm / norm
        } else {
            1.0
        };
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let bc1 = 1.0 - b1.powi(self.step as i32);
        let bc2 = 1.0 - b2.powi(self.step as i32);
        for s in self.slots.values_mut() {
            let Some(g) = grads.get(s.var.as_tensor()) else {
                continue;
            };
            // Detached: the gradient's graph references the forward pass.
            let g = g.detach().affine(clip, 0.0)?;
            s.m = (s.m.affine(b1, 0.0)? + g.affine(1.0 - b1, 0.0)?)?;
            s.v = (s.v.affine(b2, 0.0)? + g.sqr()?.affine(1.0 - b2, 0.0)?)?;
            let update = (s.m.affine(1.0 / bc1, 0.0)?
                / (s.v.affine(1.0 / bc2, 0.0)?.sqrt()? + self.cfg.eps)?)?;
            let decay = if s.decay {
                1.0 - lr * self.cfg.weight_decay
            } else {
                1.0
            };
            let theta = s.var.as_tensor().detach().affine(decay, 0.0)?;
            s.var.set(&(theta - update.affine(lr, 0.0)?)?)?;
        }
        Ok(norm)
    }

    /// Saves the moments (`m.<name>`, `v.<name>`) and the step counter.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut t = BTreeMap::new();
        for (n, s) in &self.slots {
            t.insert(format!("m.{n}"), s.m.clone());
            t.insert(format!("v.{n}"), s.v.clone());
        }
        t.insert(
            "step".to_string(),
            Tensor::new(&[self.step as f32], &candle_core::Device::Cpu)?,
        );
        io::write_f32(&t, path)
    }

    /// Restores what [`AdamW::save`] wrote; every optimised variable must be present.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let mut t: HashMap<String, Tensor> = io::read(path)?;
        for (n, s) in &mut self.slots {
            let mut take = |key: String| -> Result<Tensor> {
                let x = t
                    .remove(&key)
                    .ok_or_else(|| ckpt_err(path, format!("missing {key}")))?;
                if x.dims() != s.var.dims() {
                    return Err(ckpt_err(
                        path,
                        format!(
                            "{key} has shape {:?}, expected {:?}",
                            x.dims(),
                            s.var.dims()
                        ),
                    ));
                }
                Ok(x.to_device(s.var.device())?)
            };
            s.m = take(format!("m.{n}"))?;
            s.v = take(format!("v.{n}"))?;
        }
        let step = t
            .remove("step")
            .ok_or_else(|| ckpt_err(path, "missing step"))?;
        self.step = step
            .flatten_all()?
            .to_vec1::<f32>()?
            .first()
            .copied()
            .unwrap_or(0.0) as u64;
        Ok(())
    }
}
