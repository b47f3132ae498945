//! What evaluator training optimises: the whole model (stage `full`) or a PEFT LoRA adapter on
//! the frozen text tower (stage `lora`), plus the three heads; and how each is saved in the
//! layout the serving side loads (`Evaluator::load`, `LoraAdapter::load`,
//! `EvaluatorHeads::load`).
//!
//! The model itself is rebuilt from these tensors at every step
//! ([`pelican_models::evaluator::Qwen3VlModel::from_weights`]): its linear layers keep transposed
//! copies of their weights, so a model built before an update would not see it. With `Var`s
//! in the weight map gradients flow into them; LoRA weights enter as `W + s B A`, the very
//! expression `LoraAdapter::merge_into` evaluates at load time, so training and serving run
//! one computation.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{D, DType, Device, Tensor, Var};
use rand::Rng;
use serde_json::json;

use super::error::{Result, ckpt_err, config_err, io_err};
use super::io;
use super::spec::{named_rng, normal};
use pelican_models::evaluator::heads::PROGRESS_LEVELS;
use pelican_models::evaluator::layers::Weights;
use pelican_models::evaluator::{EvaluatorHeads, LoraAdapter, Qwen3VlConfig};

/// The text-tower projections a LoRA adapter patches (peft `target_modules`, sorted as peft
/// writes them).
pub const LORA_TARGETS: [&str; 7] = [
    "down_proj",
    "gate_proj",
    "k_proj",
    "o_proj",
    "q_proj",
    "up_proj",
    "v_proj",
];

/// peft's key prefix.
const PEFT_PREFIX: &str = "base_model.model.";

/// Trainable (or frozen + adapter) model weights.
#[derive(Debug)]
pub enum ModelParams {
    /// Every weight trains; names are transformers'.
    Full { vars: BTreeMap<String, Var> },
    /// The base is frozen; `modules[m] = (A (r, in), B (out, r))` for base weight `m.weight`.
    Lora {
        base: HashMap<String, Tensor>,
        modules: BTreeMap<String, (Var, Var)>,
        rank: usize,
        alpha: f64,
    },
}

/// Module names (without `.weight`) of every LoRA target of the text tower.
pub fn lora_modules(cfg: &Qwen3VlConfig) -> Vec<String> {
    let mut out = Vec::new();
    for i in 0..cfg.text.num_hidden_layers {
        let l = format!("model.language_model.layers.{i}");
        for t in LORA_TARGETS {
            let group = if matches!(t, "gate_proj" | "up_proj" | "down_proj") {
                "mlp"
            } else {
                "self_attn"
            };
            out.push(format!("{l}.{group}.{t}"));
        }
    }
    out.sort();
    out
}

impl ModelParams {
    /// Full training from `weights` (every tensor becomes a variable).
    pub fn full(weights: BTreeMap<String, Tensor>) -> Result<Self> {
        let vars = weights
            .into_iter()
            .map(|(k, t)| Ok((k, Var::from_tensor(&t.to_dtype(DType::F32)?)?)))
            .collect::<Result<BTreeMap<_, _>>>()?;
        Ok(Self::Full { vars })
    }

    /// A fresh adapter of rank `rank` on `base` (peft's default init: A ~ U(-1/sqrt(in),
    /// 1/sqrt(in)) (kaiming-uniform with a = sqrt 5), B = 0, so training starts at the base).
    pub fn lora(
        base: HashMap<String, Tensor>,
        cfg: &Qwen3VlConfig,
        rank: usize,
        alpha: f64,
        seed: u64,
    ) -> Result<Self> {
        if rank == 0 {
            return Err(config_err("lora_rank", "must be positive"));
        }
        if !(alpha.is_finite() && alpha > 0.0) {
            return Err(config_err(
                "lora_alpha",
                format!("{alpha} must be positive"),
            ));
        }
        let mut modules = BTreeMap::new();
        for m in lora_modules(cfg) {
            let w = base
                .get(&format!("{m}.weight"))
                .ok_or_else(|| config_err("base", format!("{m}.weight is missing")))?;
            let (out, inp) = w.dims2()?;
            let bound = 1.0 / (inp as f64).sqrt();
            let mut rng = named_rng(seed, &m);
            let a: Vec<f32> = (0..rank * inp)
                .map(|_| rng.random_range(-bound..bound) as f32)
                .collect();
            let a = Var::from_vec(a, (rank, inp), w.device())?;
            let b = Var::zeros((out, rank), DType::F32, w.device())?;
            modules.insert(m, (a, b));
        }
        Ok(Self::Lora {
            base,
            modules,
            rank,
            alpha,
        })
    }

    /// The merge scale `alpha / r`.
    pub fn lora_scale(&self) -> Option<f64> {
        match self {
            Self::Full { .. } => None,
            Self::Lora { rank, alpha, .. } => Some(alpha / *rank as f64),
        }
    }

    /// The optimised variables by name (transformers names; peft names for an adapter).
    pub fn vars(&self) -> BTreeMap<String, Var> {
        match self {
            Self::Full { vars } => vars.clone(),
            Self::Lora { modules, .. } => modules
                .iter()
                .flat_map(|(m, (a, b))| {
                    [
                        (format!("{PEFT_PREFIX}{m}.lora_A.weight"), a.clone()),
                        (format!("{PEFT_PREFIX}{m}.lora_B.weight"), b.clone()),
                    ]
                })
                .collect(),
        }
    }

    /// The weight map the model is built from. `track`: tensors keep their link to the
    /// variables (training); otherwise detached snapshots (validation, inference speed).
    pub fn weights(&self) -> Result<Weights> {
        self.weights_with(true)
    }

    /// See [`Self::weights`].
    pub fn weights_with(&self, track: bool) -> Result<Weights> {
        let device = self
            .vars()
            .values()
            .next()
            .map_or(Device::Cpu, |v| v.device().clone());
        let take = |v: &Var| {
            if track {
                v.as_tensor().clone()
            } else {
                v.as_detached_tensor()
            }
        };
        let map: HashMap<String, Tensor> = match self {
            Self::Full { vars } => vars.iter().map(|(k, v)| (k.clone(), take(v))).collect(),
            Self::Lora { base, modules, .. } => {
                let scale = self.lora_scale().unwrap_or(1.0);
                let mut map = base.clone();
                for (m, (a, b)) in modules {
                    let name = format!("{m}.weight");
                    let w = base
                        .get(&name)
                        .ok_or_else(|| config_err("base", format!("{name} is missing")))?;
                    // The expression of LoraAdapter::merge_into.
                    let delta = (take(b).matmul(&take(a))? * scale)?;
                    map.insert(name, (w.to_dtype(DType::F32)? + delta)?);
                }
                map
            }
        };
        Ok(Weights::new(map, DType::F32, &device)?)
    }

    /// Full: `model.safetensors` (transformers names). LoRA: `adapter_config.json` and
    /// `adapter_model.safetensors` exactly as peft writes them.
    pub fn save(&self, dir: &Path) -> Result<()> {
        match self {
            Self::Full { vars } => {
                let t = vars
                    .iter()
                    .map(|(k, v)| (k.clone(), v.as_detached_tensor()))
                    .collect();
                io::write_f32(&t, &dir.join("model.safetensors"))
            }
            Self::Lora { rank, alpha, .. } => {
                let t = self
                    .vars()
                    .into_iter()
                    .map(|(k, v)| (k, v.as_detached_tensor()))
                    .collect();
                io::write_f32(&t, &dir.join("adapter_model.safetensors"))?;
                let path = dir.join("adapter_config.json");
                let text = serde_json::to_string_pretty(&adapter_config(*rank, *alpha))
                    .unwrap_or_default();
                std::fs::write(&path, text).map_err(io_err(&path))
            }
        }
    }

    /// Replaces the variables' values with a saved checkpoint (`model.safetensors` or
    /// `adapter_model.safetensors` in `dir`): every variable must be present with its shape.
    pub fn load_values(&self, dir: &Path) -> Result<()> {
        let file = match self {
            Self::Full { .. } => "model.safetensors",
            Self::Lora { .. } => "adapter_model.safetensors",
        };
        let path = dir.join(file);
        let saved = io::read(&path)?;
        for (name, var) in self.vars() {
            let t = saved
                .get(&name)
                .ok_or_else(|| ckpt_err(&path, format!("missing {name}")))?;
            if t.dims() != var.dims() {
                return Err(ckpt_err(
                    &path,
                    format!("{name} has shape {:?}, expected {:?}", t.dims(), var.dims()),
                ));
            }
            var.set(&t.to_dtype(DType::F32)?.to_device(var.device())?)?;
        }
        Ok(())
    }
}

/// `adapter_config.json` of a rank-`r` adapter on the text tower's projections, with the keys
/// peft 0.22 writes.
pub fn adapter_config(rank: usize, alpha: f64) -> serde_json::Value {
    json!({
        "alpha_pattern": {},
        "auto_mapping": {
            "base_model_class": "Qwen3VLForConditionalGeneration",
            "parent_library": "transformers.models.qwen3_vl.modeling_qwen3_vl"
        },
        "base_model_name_or_path": null,
        "bias": "none",
        "exclude_modules": null,
        "fan_in_fan_out": false,
        "inference_mode": true,
        "init_lora_weights": true,
        "layer_replication": null,
        "layers_pattern": null,
        "layers_to_transform": null,
        "loftq_config": {},
        "lora_alpha": alpha,
        "lora_bias": false,
        "lora_dropout": 0.0,
        "megatron_config": null,
        "megatron_core": "megatron.core",
        "modules_to_save": null,
        "peft_type": "LORA",
        "peft_version": "0.22.0",
        "r": rank,
        "rank_pattern": {},
        "revision": null,
        "target_modules": LORA_TARGETS,
        "target_parameters": null,
        "task_type": null,
        "trainable_token_indices": null,
        "use_dora": false,
        "use_rslora": false
    })
}

/// The three heads as variables: success (1, D), progress (5, D), validity (1, D) and biases.
#[derive(Debug)]
pub struct HeadVars {
    hidden: usize,
    vars: BTreeMap<String, Var>,
}

/// Head outputs as tensors of one batch: logits of q (B), of the progress levels (B, 5) and
/// of a (B).
#[derive(Debug)]
pub struct HeadLogits {
    pub success: Tensor,
    pub progress: Tensor,
    pub validity: Tensor,
}

const HEAD_SHAPES: [(&str, usize); 3] = [
    ("success", 1),
    ("progress", PROGRESS_LEVELS),
    ("validity", 1),
];

impl HeadVars {
    /// Fresh heads on `device`: weights ~ N(0, std), biases 0.
    pub fn init(hidden: usize, std: f64, seed: u64, device: &Device) -> Result<Self> {
        let mut vars = BTreeMap::new();
        for (name, outputs) in HEAD_SHAPES {
            let w = normal(
                &mut named_rng(seed, &format!("heads.{name}")),
                outputs * hidden,
                std,
            );
            vars.insert(
                format!("{name}.weight"),
                Var::from_vec(w, (outputs, hidden), device)?,
            );
            vars.insert(
                format!("{name}.bias"),
                Var::zeros(outputs, DType::F32, device)?,
            );
        }
        Ok(Self { hidden, vars })
    }

    /// Heads saved by [`EvaluatorHeads::save`] in `dir` (checked by its loader first).
    pub fn load(dir: &Path, hidden: usize, device: &Device) -> Result<Self> {
        let heads = EvaluatorHeads::load(dir)?;
        if heads.hidden_size() != hidden {
            return Err(config_err(
                "heads",
                format!(
                    "{} holds heads of hidden size {}, the model has {hidden}",
                    dir.display(),
                    heads.hidden_size()
                ),
            ));
        }
        let h = Self::init(hidden, 1.0, 0, device)?;
        h.load_values(dir)?;
        Ok(h)
    }

    /// Overwrites the values with `dir/heads.safetensors`.
    pub fn load_values(&self, dir: &Path) -> Result<()> {
        let path = dir.join("heads.safetensors");
        let saved = io::read(&path)?;
        for (name, var) in &self.vars {
            let t = saved
                .get(name)
                .ok_or_else(|| ckpt_err(&path, format!("missing {name}")))?;
            let t = t
                .to_dtype(DType::F32)?
                .reshape(var.dims())?
                .to_device(var.device())?;
            var.set(&t)?;
        }
        Ok(())
    }

    /// Variables by name, prefixed `heads.` (the optimizer's names).
    pub fn vars(&self) -> BTreeMap<String, Var> {
        self.vars
            .iter()
            .map(|(k, v)| (format!("heads.{k}"), v.clone()))
            .collect()
    }

    fn var(&self, name: &str) -> Result<&Var> {
        self.vars
            .get(name)
            .ok_or_else(|| config_err("heads", format!("{name} is missing")))
    }

    /// Logits of `hidden` (B, D).
    pub fn logits(&self, hidden: &Tensor) -> Result<HeadLogits> {
        let lin = |name: &str| -> Result<Tensor> {
            let w = self.var(&format!("{name}.weight"))?.as_tensor();
            let b = self.var(&format!("{name}.bias"))?.as_tensor();
            Ok(hidden.matmul(&w.t()?)?.broadcast_add(b)?)
        };
        Ok(HeadLogits {
            success: lin("success")?.squeeze(D::Minus1)?,
            progress: lin("progress")?,
            validity: lin("validity")?.squeeze(D::Minus1)?,
        })
    }

    /// The serving-side heads with the current values.
    pub fn to_heads(&self) -> Result<EvaluatorHeads> {
        let get = |name: &str| -> Result<Vec<f32>> {
            Ok(self.var(name)?.as_tensor().flatten_all()?.to_vec1()?)
        };
        let first = |name: &str| -> Result<f32> {
            get(name)?
                .first()
                .copied()
                .ok_or_else(|| config_err("heads", format!("{name} is empty")))
        };
        Ok(EvaluatorHeads::new(
            self.hidden,
            (get("success.weight")?, first("success.bias")?),
            (get("progress.weight")?, get("progress.bias")?),
            (get("validity.weight")?, first("validity.bias")?),
        )?)
    }
}

/// Checks that an adapter folder written by [`ModelParams::save`] loads through the serving
/// loader (a guard against writing something `pelican serve` would refuse).
pub fn check_adapter(dir: &Path) -> Result<()> {
    LoraAdapter::load(dir)?;
    Ok(())
}
