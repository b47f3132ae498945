//! Parameter store: deterministic, name-seeded initialisation into a `VarMap`, plus a counting
//! mode that records shapes without allocating (used for the report-size parameter counts).
//!
//! candle's `Init::Randn` draws from an unseeded global generator; the world model must be
//! reproducible from a seed, so every tensor is drawn from a ChaCha stream seeded by
//! `(seed, full parameter name)`. The order of construction therefore does not matter.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::error::Result;

/// How a fresh parameter is initialised.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    Zeros,
    Ones,
    /// Truncated normal (at +-2 std) with std `1/sqrt(fan_in)`, fan_in = last dimension
    /// (Cosmos' default for linear layers).
    TruncNormalFanIn,
    /// Truncated normal (at +-2 std) with an explicit std.
    TruncNormal(f64),
}

struct Inner {
    varmap: VarMap,
    buffers: VarMap,
    seed: u64,
    device: Device,
    /// `Some` in counting mode: name -> element count, nothing is allocated.
    counts: Option<Mutex<BTreeMap<String, usize>>>,
}

/// A prefix-scoped handle on the parameter store.
#[derive(Clone)]
pub struct Params {
    inner: Arc<Inner>,
    prefix: String,
}

impl std::fmt::Debug for Params {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Params")
            .field("prefix", &self.prefix)
            .finish()
    }
}

fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Standard normal via Box-Muller (keeps the dependency set to `rand` + `rand_chacha`).
pub(crate) fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

impl Params {
    /// A store that allocates real parameters on `device`.
    pub fn new(seed: u64, device: &Device) -> Self {
        Self {
            inner: Arc::new(Inner {
                varmap: VarMap::new(),
                buffers: VarMap::new(),
                seed,
                device: device.clone(),
                counts: None,
            }),
            prefix: String::new(),
        }
    }

    /// A store that only records shapes; tensors it hands out are stride-0 broadcasts of one
    /// element, so building even the report-size model allocates nothing.
    pub fn counting() -> Self {
        Self {
            inner: Arc::new(Inner {
                varmap: VarMap::new(),
                buffers: VarMap::new(),
                seed: 0,
                device: Device::Cpu,
                counts: Some(Mutex::new(BTreeMap::new())),
            }),
            prefix: String::new(),
        }
    }

    pub fn pp(&self, name: impl std::fmt::Display) -> Self {
        let prefix = if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{}", self.prefix, name)
        };
        Self {
            inner: self.inner.clone(),
            prefix,
        }
    }

    fn full(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{}", self.prefix, name)
        }
    }

    pub fn device(&self) -> &Device {
        &self.inner.device
    }

    /// Trainable parameters.
    pub fn varmap(&self) -> &VarMap {
        &self.inner.varmap
    }

    /// Non-trainable state saved with checkpoints (MoE selection biases).
    pub fn buffers(&self) -> &VarMap {
        &self.inner.buffers
    }

    /// Recorded element counts per parameter name (counting mode only).
    pub fn recorded_counts(&self) -> Option<BTreeMap<String, usize>> {
        self.inner
            .counts
            .as_ref()
            .map(|m| m.lock().map(|g| g.clone()).unwrap_or_default())
    }

    fn fresh(&self, name: &str, shape: &[usize], init: Init) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let data: Vec<f32> = match init {
            Init::Zeros => vec![0.0; n],
            Init::Ones => vec![1.0; n],
            Init::TruncNormalFanIn | Init::TruncNormal(_) => {
                let std = match init {
                    Init::TruncNormal(s) => s,
                    Init::Zeros | Init::Ones | Init::TruncNormalFanIn => {
                        1.0 / (*shape.last().unwrap_or(&1) as f64).sqrt()
                    }
                };
                let mut rng = ChaCha8Rng::seed_from_u64(self.inner.seed ^ fnv1a(name));
                (0..n)
                    .map(|_| {
                        loop {
                            let z = normal(&mut rng);
                            if z.abs() <= 2.0 {
                                break (z * std) as f32;
                            }
                        }
                    })
                    .collect()
            }
        };
        Ok(Tensor::from_vec(data, shape, &self.inner.device)?)
    }

    fn get_in(&self, map: &VarMap, name: &str, shape: &[usize], init: Init) -> Result<Tensor> {
        let full = self.full(name);
        if let Some(counts) = &self.inner.counts {
            if let Ok(mut c) = counts.lock() {
                c.insert(full, shape.iter().product());
            }
            return Ok(Tensor::zeros(1, DType::F32, &Device::Cpu)?.broadcast_as(shape)?);
        }
        let mut data = map
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
        if let Some(v) = data.get(&full) {
            if v.dims() != shape {
                return Err(candle_core::Error::Msg(format!(
                    "parameter {full}: shape {:?} requested, store has {:?}",
                    shape,
                    v.dims()
                ))
                .into());
            }
            return Ok(v.as_tensor().clone());
        }
        let var = Var::from_tensor(&self.fresh(&full, shape, init)?)?;
        let t = var.as_tensor().clone();
        data.insert(full, var);
        Ok(t)
    }

    /// Get or create the trainable parameter `prefix.name`.
    pub fn get(&self, name: &str, shape: &[usize], init: Init) -> Result<Tensor> {
        self.get_in(&self.inner.varmap, name, shape, init)
    }

    /// Get or create the non-trainable buffer `prefix.name`.
    pub fn buffer(&self, name: &str, shape: &[usize], init: Init) -> Result<Tensor> {
        self.get_in(&self.inner.buffers, name, shape, init)
    }

    /// Get or create a zero-initialised non-trainable buffer, returned as its `Var` so that it
    /// can be updated in place.
    pub fn buffer_var(&self, name: &str, shape: &[usize]) -> Result<Var> {
        if self.inner.counts.is_some() {
            return Ok(Var::zeros(shape, DType::F32, &Device::Cpu)?);
        }
        let _ = self.get_in(&self.inner.buffers, name, shape, Init::Zeros)?;
        let full = self.full(name);
        find_var(&self.inner.buffers, &full)
            .ok_or_else(|| candle_core::Error::Msg(format!("buffer {full} missing")).into())
    }

    /// A linear layer `in -> out` named `prefix.name.{weight,bias}`.
    pub fn linear(
        &self,
        name: &str,
        in_dim: usize,
        out_dim: usize,
        bias: bool,
        init: Init,
    ) -> Result<crate::ops::Linear> {
        let p = self.pp(name);
        let w = p.get("weight", &[out_dim, in_dim], init)?;
        let b = if bias {
            let binit = if init == Init::TruncNormalFanIn {
                Init::Zeros
            } else {
                init
            };
            let binit = if matches!(binit, Init::TruncNormal(_)) {
                Init::Zeros
            } else {
                binit
            };
            Some(p.get("bias", &[out_dim], binit)?)
        } else {
            None
        };
        Ok(crate::ops::Linear::new(w, b))
    }
}

/// Find the `Var` backing a named trainable parameter.
pub fn find_var(varmap: &VarMap, name: &str) -> Option<Var> {
    varmap.data().lock().ok().and_then(|d| d.get(name).cloned())
}
