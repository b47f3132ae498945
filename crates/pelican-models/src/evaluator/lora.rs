//! PEFT LoRA adapters, merged into the base weights at load time (report Sec. 4.1: the evaluator
//! is Qwen3-VL fine-tuned with LoRA). Merging once, `W' = W + s * B A` with `s = alpha / r`
//! (`alpha / sqrt(r)` with rsLoRA), makes the adapted model exactly as fast as the base model and
//! equal to peft's `merge_and_unload()`.
//!
//! Key layout (peft): `base_model.model.<module>.lora_A.weight` (r, in) and `.lora_B.weight`
//! (out, r); the base weight is `<module>.weight` (out, in).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use serde::Deserialize;

use super::error::{EvaluatorError, read_text};

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum TargetModules {
    List(Vec<String>),
    Pattern(String),
}

#[derive(Debug, Deserialize)]
struct RawAdapterConfig {
    r: usize,
    lora_alpha: f64,
    target_modules: Option<TargetModules>,
    #[serde(default)]
    use_rslora: bool,
    #[serde(default)]
    use_dora: bool,
    #[serde(default)]
    fan_in_fan_out: bool,
    bias: Option<String>,
    modules_to_save: Option<Vec<String>>,
    #[serde(default)]
    rank_pattern: serde_json::Map<String, serde_json::Value>,
    #[serde(default)]
    alpha_pattern: serde_json::Map<String, serde_json::Value>,
    peft_type: Option<String>,
}

/// A LoRA adapter read from a PEFT folder.
#[derive(Debug)]
pub struct LoraAdapter {
    /// Rank r.
    pub r: usize,
    /// lora_alpha.
    pub alpha: f64,
    /// Whether the scale is alpha / sqrt(r) (rsLoRA) instead of alpha / r.
    pub use_rslora: bool,
    /// Target module names as listed in `adapter_config.json` (empty for a regex target).
    pub target_modules: Vec<String>,
    /// The regex of `target_modules` when it is given as one string (peft already applied it:
    /// the tensors present are the targets).
    pub target_pattern: Option<String>,
    /// Per module (base name without `.weight`): (A, B).
    modules: BTreeMap<String, (Tensor, Tensor)>,
}

/// What a merge changed.
#[derive(Debug, Clone, PartialEq)]
pub struct LoraReport {
    /// Base weight names that were patched, sorted.
    pub patched: Vec<String>,
    /// The scale s in W + s * B A.
    pub scale: f64,
}

fn refuse(reason: impl Into<String>) -> EvaluatorError {
    EvaluatorError::Adapter(reason.into())
}

impl LoraAdapter {
    /// Reads `adapter_config.json` and `adapter_model.safetensors` from `dir`.
    pub fn load(dir: &Path) -> Result<Self, EvaluatorError> {
        let cfg_path = dir.join("adapter_config.json");
        let text = read_text(&cfg_path)?;
        let weights_path = dir.join("adapter_model.safetensors");
        if !weights_path.exists() {
            return Err(EvaluatorError::Io {
                path: weights_path,
                source: std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "adapter weights missing",
                ),
            });
        }
        let tensors = crate::mmap::load_mmaped(&weights_path, &Device::Cpu).map_err(|e| {
            EvaluatorError::Weight {
                name: weights_path.display().to_string(),
                reason: e.to_string(),
            }
        })?;
        Self::from_parts(&text, tensors)
    }

    /// Builds an adapter from the config text and its tensors, refusing what cannot be merged.
    pub fn from_parts(
        config_json: &str,
        tensors: HashMap<String, Tensor>,
    ) -> Result<Self, EvaluatorError> {
        let cfg: RawAdapterConfig = serde_json::from_str(config_json)
            .map_err(|e| refuse(format!("adapter_config.json: {e}")))?;
        if let Some(kind) = &cfg.peft_type
            && kind != "LORA"
        {
            return Err(refuse(format!(
                "peft_type is {kind:?}, only LORA is supported"
            )));
        }
        if cfg.use_dora {
            return Err(refuse(
                "use_dora = true: DoRA magnitude vectors are not supported",
            ));
        }
        if cfg.fan_in_fan_out {
            return Err(refuse(
                "fan_in_fan_out = true: only nn.Linear (out, in) targets are supported",
            ));
        }
        if cfg.bias.as_deref().is_some_and(|b| b != "none") {
            return Err(refuse(format!(
                "bias = {:?}: trained biases are not supported",
                cfg.bias
            )));
        }
        if cfg.modules_to_save.as_ref().is_some_and(|m| !m.is_empty()) {
            return Err(refuse(
                "modules_to_save is set: fully trained extra modules are not supported",
            ));
        }
        if !cfg.rank_pattern.is_empty() || !cfg.alpha_pattern.is_empty() {
            return Err(refuse(
                "rank_pattern / alpha_pattern are set: per-module ranks are not supported",
            ));
        }
        if cfg.r == 0 {
            return Err(refuse("r = 0"));
        }
        let (target_modules, target_pattern) = match cfg.target_modules {
            Some(TargetModules::List(l)) => (l, None),
            Some(TargetModules::Pattern(p)) => (Vec::new(), Some(p)),
            None => (Vec::new(), None),
        };
        let mut a_parts: BTreeMap<String, Tensor> = BTreeMap::new();
        let mut b_parts: BTreeMap<String, Tensor> = BTreeMap::new();
        for (key, t) in tensors {
            let stripped = key.strip_prefix("base_model.model.").ok_or_else(|| {
                refuse(format!(
                    "tensor {key:?} lacks the peft prefix base_model.model."
                ))
            })?;
            if let Some(m) = stripped.strip_suffix(".lora_A.weight") {
                a_parts.insert(m.to_string(), t);
            } else if let Some(m) = stripped.strip_suffix(".lora_B.weight") {
                b_parts.insert(m.to_string(), t);
            } else {
                return Err(refuse(format!(
                    "tensor {key:?} is not a lora_A / lora_B weight"
                )));
            }
        }
        let mut modules = BTreeMap::new();
        for (m, a) in a_parts {
            let b = b_parts
                .remove(&m)
                .ok_or_else(|| refuse(format!("module {m:?} has lora_A but no lora_B")))?;
            let leaf = m.rsplit('.').next().unwrap_or(&m);
            if !target_modules.is_empty() && !target_modules.iter().any(|t| t == leaf) {
                return Err(refuse(format!(
                    "module {m:?} is not among target_modules {target_modules:?}"
                )));
            }
            let (ar, _) = a
                .dims2()
                .map_err(|_| refuse(format!("{m}.lora_A is not 2-D")))?;
            let (_, br) = b
                .dims2()
                .map_err(|_| refuse(format!("{m}.lora_B is not 2-D")))?;
            if ar != cfg.r || br != cfg.r {
                return Err(refuse(format!(
                    "module {m:?}: lora_A has rank {ar}, lora_B has rank {br}, config r = {}",
                    cfg.r
                )));
            }
            modules.insert(m, (a, b));
        }
        if let Some(m) = b_parts.keys().next() {
            return Err(refuse(format!("module {m:?} has lora_B but no lora_A")));
        }
        if modules.is_empty() {
            return Err(refuse("adapter_model.safetensors holds no LoRA weights"));
        }
        Ok(Self {
            r: cfg.r,
            alpha: cfg.lora_alpha,
            use_rslora: cfg.use_rslora,
            target_modules,
            target_pattern,
            modules,
        })
    }

    /// The merge scale s.
    pub fn scale(&self) -> f64 {
        if self.use_rslora {
            self.alpha / (self.r as f64).sqrt()
        } else {
            self.alpha / self.r as f64
        }
    }

    /// Names of the modules the adapter patches.
    pub fn modules(&self) -> impl Iterator<Item = &str> {
        self.modules.keys().map(String::as_str)
    }

    /// Merges into base weights (by safetensors name). All shapes are checked before anything
    /// is changed, so a refused adapter leaves `weights` untouched.
    pub fn merge_into(
        &self,
        weights: &mut HashMap<String, Tensor>,
    ) -> Result<LoraReport, EvaluatorError> {
        let mut plan = Vec::with_capacity(self.modules.len());
        for (m, (a, b)) in &self.modules {
            let name = format!("{m}.weight");
            let w = weights.get(&name).ok_or_else(|| {
                refuse(format!("target {name:?} does not exist in the base model"))
            })?;
            let (out, inp) = w.dims2().map_err(|_| {
                refuse(format!(
                    "target {name:?} is not a 2-D linear weight: {:?}",
                    w.dims()
                ))
            })?;
            if a.dims() != [self.r, inp] || b.dims() != [out, self.r] {
                return Err(refuse(format!(
                    "target {name:?} has shape ({out}, {inp}) but lora_A is {:?} and lora_B is {:?}",
                    a.dims(),
                    b.dims()
                )));
            }
            plan.push((name, a, b));
        }
        let scale = self.scale();
        let mut patched = Vec::with_capacity(plan.len());
        for (name, a, b) in plan {
            let w = &weights[&name];
            let dtype = w.dtype();
            let delta = (b.to_dtype(DType::F32)?.matmul(&a.to_dtype(DType::F32)?)? * scale)?;
            let merged = (w.to_dtype(DType::F32)? + delta)?.to_dtype(dtype)?;
            weights.insert(name.clone(), merged);
            patched.push(name);
        }
        patched.sort();
        Ok(LoraReport { patched, scale })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: Vec<f32>, shape: (usize, usize)) -> Tensor {
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn adapter(cfg: &str) -> Result<LoraAdapter, EvaluatorError> {
        let mut tensors = HashMap::new();
        tensors.insert(
            "base_model.model.m.q_proj.lora_A.weight".into(),
            t(vec![1.0, 2.0], (1, 2)),
        );
        tensors.insert(
            "base_model.model.m.q_proj.lora_B.weight".into(),
            t(vec![3.0, -1.0], (2, 1)),
        );
        LoraAdapter::from_parts(cfg, tensors)
    }

    #[test]
    fn merge_adds_scaled_product() {
        let a = adapter(r#"{"r":1,"lora_alpha":2,"target_modules":["q_proj"]}"#).unwrap();
        let mut w = HashMap::new();
        w.insert(
            "m.q_proj.weight".to_string(),
            t(vec![0.0, 1.0, 2.0, 3.0], (2, 2)),
        );
        let rep = a.merge_into(&mut w).unwrap();
        assert_eq!(rep.patched, vec!["m.q_proj.weight".to_string()]);
        assert_eq!(rep.scale, 2.0);
        // B A = [[3, 6], [-1, -2]]; W + 2 B A = [[6, 13], [0, -1]]
        let got: Vec<Vec<f32>> = w["m.q_proj.weight"].to_vec2().unwrap();
        assert_eq!(got, vec![vec![6.0, 13.0], vec![0.0, -1.0]]);
    }

    #[test]
    fn rslora_scale_uses_sqrt_r() {
        let a = adapter(r#"{"r":1,"lora_alpha":3,"use_rslora":true}"#).unwrap();
        assert_eq!(a.scale(), 3.0);
    }

    #[test]
    fn refusals_name_the_reason() {
        for (cfg, needle) in [
            (r#"{"r":1,"lora_alpha":2,"use_dora":true}"#, "use_dora"),
            (
                r#"{"r":1,"lora_alpha":2,"fan_in_fan_out":true}"#,
                "fan_in_fan_out",
            ),
            (r#"{"r":2,"lora_alpha":2}"#, "rank"),
            (
                r#"{"r":1,"lora_alpha":2,"target_modules":["v_proj"]}"#,
                "target_modules",
            ),
        ] {
            let err = adapter(cfg).unwrap_err().to_string();
            assert!(err.contains(needle), "{cfg}: {err}");
        }
        let a = adapter(r#"{"r":1,"lora_alpha":2}"#).unwrap();
        let mut w = HashMap::new();
        w.insert("m.q_proj.weight".to_string(), t(vec![0.0; 6], (2, 3)));
        let err = a.merge_into(&mut w).unwrap_err().to_string();
        assert!(err.contains("shape"), "{err}");
        assert_eq!(
            w["m.q_proj.weight"].to_vec2::<f32>().unwrap(),
            vec![vec![0.0; 3]; 2]
        );
        let mut empty = HashMap::new();
        let err = a.merge_into(&mut empty).unwrap_err().to_string();
        assert!(err.contains("does not exist"), "{err}");
    }
}
