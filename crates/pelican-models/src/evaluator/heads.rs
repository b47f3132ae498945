//! The three evaluator heads of report Sec. 4.1 and the utility that ranks candidates.
//!
//! All three read the final-norm hidden state of the **last prompt token** (the `\n` after
//! `<|im_start|>assistant`). In a causal decoder that is the only position that has attended to
//! the whole prompt — instruction, checklist and every video frame — and it is the position from
//! which the fine-tuned model would start writing its verdict, so its state is the model's
//! summary of the judgement. Pooling over positions would mix in states that never saw the video.
//!
//! - q = sigmoid(w_q . h + b_q): confidence that the episode ends in success;
//! - p = softmax(W_p h + b_p) over 5 progress levels, reported as expected level / 4 in [0, 1];
//! - a = sigmoid(w_a . h + b_a): visual validity (is the generated video physically plausible).
//!
//! Utility `u = a * (q + lambda * (1 - q) * p)` and decision `z = 1[q >= tau_succ]`.
//! Stored beside the adapter as `heads.safetensors` (`success.{weight,bias}` [1, D] / [1],
//! `progress.{weight,bias}` [5, D] / [5], `validity.{weight,bias}` [1, D] / [1]) and
//! `heads.json` (`{"hidden_size": D, "progress_levels": 5}`).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use super::error::{EvaluatorError, read_text};

/// Number of progress levels (0 = no progress .. 4 = done).
pub const PROGRESS_LEVELS: usize = 5;

/// `heads.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct HeadsMeta {
    pub hidden_size: usize,
    pub progress_levels: usize,
}

/// One linear head: `weight` (outputs x hidden, row-major) and `bias`.
#[derive(Debug, Clone, PartialEq)]
struct LinearHead {
    weight: Vec<f32>,
    bias: Vec<f32>,
    outputs: usize,
}

impl LinearHead {
    fn apply(&self, h: &[f32]) -> Vec<f64> {
        let d = h.len();
        (0..self.outputs)
            .map(|o| {
                let row = &self.weight[o * d..(o + 1) * d];
                let dot: f64 = row
                    .iter()
                    .zip(h)
                    .map(|(w, x)| f64::from(*w) * f64::from(*x))
                    .sum();
                dot + f64::from(self.bias[o])
            })
            .collect()
    }
}

/// Raw head outputs for one prompt.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadOutputs {
    /// Terminal-success confidence in [0, 1].
    pub q: f64,
    /// Progress in [0, 1] (expected level / 4).
    pub p: f64,
    /// Visual validity in [0, 1].
    pub a: f64,
}

/// The full score of one candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    pub q: f64,
    pub p: f64,
    pub a: f64,
    /// Utility `a * (q + lambda * (1 - q) * p)`.
    pub u: f64,
    /// Success decision `q >= tau_succ`.
    pub z: bool,
}

/// Utility parameters: `lambda` weighs progress of episodes that do not succeed; `tau_succ`
/// is the success threshold on q.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UtilityConfig {
    pub lambda: f64,
    pub tau_succ: f64,
}

impl Default for UtilityConfig {
    fn default() -> Self {
        Self {
            lambda: 0.5,
            tau_succ: 0.5,
        }
    }
}

/// Per-request overrides of [`UtilityConfig`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ScoreOverrides {
    pub lambda: Option<f64>,
    pub tau_succ: Option<f64>,
}

fn unit_interval(field: &str, v: f64) -> Result<f64, EvaluatorError> {
    if v.is_finite() && (0.0..=1.0).contains(&v) {
        Ok(v)
    } else {
        Err(EvaluatorError::input(
            field,
            format!("{v} must lie in [0, 1]"),
        ))
    }
}

impl UtilityConfig {
    /// This config with `overrides` applied, both checked to lie in [0, 1].
    pub fn with(&self, overrides: &ScoreOverrides) -> Result<Self, EvaluatorError> {
        Ok(Self {
            lambda: unit_interval("lambda", overrides.lambda.unwrap_or(self.lambda))?,
            tau_succ: unit_interval("tau_succ", overrides.tau_succ.unwrap_or(self.tau_succ))?,
        })
    }

    /// Utility and decision from head outputs.
    pub fn score(&self, h: HeadOutputs) -> Score {
        Score {
            q: h.q,
            p: h.p,
            a: h.a,
            u: h.a * (h.q + self.lambda * (1.0 - h.q) * h.p),
            z: h.q >= self.tau_succ,
        }
    }
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// The three heads.
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluatorHeads {
    hidden_size: usize,
    success: LinearHead,
    progress: LinearHead,
    validity: LinearHead,
}

impl EvaluatorHeads {
    /// Builds heads from row-major weights: success (D), progress (5 x D), validity (D).
    pub fn new(
        hidden_size: usize,
        success: (Vec<f32>, f32),
        progress: (Vec<f32>, Vec<f32>),
        validity: (Vec<f32>, f32),
    ) -> Result<Self, EvaluatorError> {
        let head = |name: &str, w: Vec<f32>, b: Vec<f32>, outputs: usize| {
            if w.len() != outputs * hidden_size || b.len() != outputs {
                return Err(EvaluatorError::weight(
                    name,
                    format!(
                        "needs {outputs} x {hidden_size} weights and {outputs} biases, got {} and {}",
                        w.len(),
                        b.len()
                    ),
                ));
            }
            if w.iter().chain(&b).any(|x| !x.is_finite()) {
                return Err(EvaluatorError::weight(name, "holds a non-finite value"));
            }
            Ok(LinearHead {
                weight: w,
                bias: b,
                outputs,
            })
        };
        Ok(Self {
            hidden_size,
            success: head("success", success.0, vec![success.1], 1)?,
            progress: head("progress", progress.0, progress.1, PROGRESS_LEVELS)?,
            validity: head("validity", validity.0, vec![validity.1], 1)?,
        })
    }

    pub fn hidden_size(&self) -> usize {
        self.hidden_size
    }

    /// Reads `heads.json` and `heads.safetensors` from `dir`.
    pub fn load(dir: &Path) -> Result<Self, EvaluatorError> {
        let meta_path = dir.join("heads.json");
        let text = read_text(&meta_path)?;
        let meta: HeadsMeta = serde_json::from_str(&text).map_err(|e| EvaluatorError::Config {
            field: "heads.json".into(),
            reason: e.to_string(),
        })?;
        if meta.progress_levels != PROGRESS_LEVELS {
            return Err(EvaluatorError::Config {
                field: "heads.json: progress_levels".into(),
                reason: format!("{} is not {PROGRESS_LEVELS}", meta.progress_levels),
            });
        }
        let path = dir.join("heads.safetensors");
        let t = candle_core::safetensors::load(&path, &Device::Cpu).map_err(|e| {
            EvaluatorError::Weight {
                name: path.display().to_string(),
                reason: e.to_string(),
            }
        })?;
        let get = |name: &str| -> Result<Vec<f32>, EvaluatorError> {
            let x = t
                .get(name)
                .ok_or_else(|| EvaluatorError::weight(name, "missing from heads.safetensors"))?;
            Ok(x.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?)
        };
        let scalar = |name: &str| -> Result<f32, EvaluatorError> {
            let v = get(name)?;
            match v.as_slice() {
                [x] => Ok(*x),
                _ => Err(EvaluatorError::weight(
                    name,
                    format!("needs 1 value, got {}", v.len()),
                )),
            }
        };
        Self::new(
            meta.hidden_size,
            (get("success.weight")?, scalar("success.bias")?),
            (get("progress.weight")?, get("progress.bias")?),
            (get("validity.weight")?, scalar("validity.bias")?),
        )
    }

    /// Writes `heads.json` and `heads.safetensors` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<(), EvaluatorError> {
        let d = self.hidden_size;
        let dev = Device::Cpu;
        let mut map = HashMap::new();
        for (name, h) in [
            ("success", &self.success),
            ("progress", &self.progress),
            ("validity", &self.validity),
        ] {
            map.insert(
                format!("{name}.weight"),
                Tensor::from_vec(h.weight.clone(), (h.outputs, d), &dev)?,
            );
            map.insert(
                format!("{name}.bias"),
                Tensor::from_vec(h.bias.clone(), h.outputs, &dev)?,
            );
        }
        let path = dir.join("heads.safetensors");
        candle_core::safetensors::save(&map, &path).map_err(|e| EvaluatorError::Io {
            path: path.clone(),
            source: std::io::Error::other(e.to_string()),
        })?;
        let meta = HeadsMeta {
            hidden_size: d,
            progress_levels: PROGRESS_LEVELS,
        };
        let meta_path = dir.join("heads.json");
        let text = serde_json::to_string_pretty(&meta).map_err(|e| EvaluatorError::Config {
            field: "heads.json".into(),
            reason: e.to_string(),
        })?;
        std::fs::write(&meta_path, text).map_err(|e| EvaluatorError::Io {
            path: meta_path,
            source: e,
        })
    }

    /// q, p, a from one final hidden state.
    pub fn apply(&self, hidden: &[f32]) -> Result<HeadOutputs, EvaluatorError> {
        if hidden.len() != self.hidden_size {
            return Err(EvaluatorError::input(
                "hidden",
                format!(
                    "length {} differs from the heads' hidden_size {}",
                    hidden.len(),
                    self.hidden_size
                ),
            ));
        }
        let q = sigmoid(self.success.apply(hidden)[0]);
        let a = sigmoid(self.validity.apply(hidden)[0]);
        let logits = self.progress.apply(hidden);
        let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let exp: Vec<f64> = logits.iter().map(|l| (l - max).exp()).collect();
        let total: f64 = exp.iter().sum();
        let expected_level: f64 = exp
            .iter()
            .enumerate()
            .map(|(k, e)| k as f64 * e / total)
            .sum();
        Ok(HeadOutputs {
            q,
            p: expected_level / (PROGRESS_LEVELS - 1) as f64,
            a,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn heads() -> EvaluatorHeads {
        // hidden size 2; success reads x0, validity reads x1, progress level k has logit k * x0.
        EvaluatorHeads::new(
            2,
            (vec![1.0, 0.0], 0.0),
            (
                vec![0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 3.0, 0.0, 4.0, 0.0],
                vec![0.0; 5],
            ),
            (vec![0.0, 2.0], -1.0),
        )
        .unwrap()
    }

    #[test]
    fn head_values_by_hand() {
        let out = heads().apply(&[0.0, 0.5]).unwrap();
        // q = sigmoid(0) = 0.5; progress logits all 0 -> uniform -> expected level 2 -> p = 0.5;
        // a = sigmoid(2 * 0.5 - 1) = sigmoid(0) = 0.5.
        assert!((out.q - 0.5).abs() < 1e-12);
        assert!((out.p - 0.5).abs() < 1e-12);
        assert!((out.a - 0.5).abs() < 1e-12);
        let out = heads().apply(&[2.0_f32.ln(), 1.0]).unwrap();
        // q = sigmoid(ln 2) = 2/3; logits k ln 2 -> weights 1,2,4,8,16 (sum 31):
        // expected level = (0 + 2 + 8 + 24 + 64) / 31 = 98/31 -> p = 98/124.
        assert!((out.q - 2.0 / 3.0).abs() < 1e-7);
        assert!((out.p - 98.0 / 124.0).abs() < 1e-7);
        assert!((out.a - 1.0 / (1.0 + (-1.0f64).exp())).abs() < 1e-12);
    }

    #[test]
    fn utility_and_decision_by_hand() {
        let cfg = UtilityConfig {
            lambda: 0.5,
            tau_succ: 0.6,
        };
        let s = cfg.score(HeadOutputs {
            q: 0.5,
            p: 0.8,
            a: 0.9,
        });
        // u = 0.9 * (0.5 + 0.5 * 0.5 * 0.8) = 0.9 * 0.7 = 0.63; z = 0.5 >= 0.6 = false
        assert!((s.u - 0.63).abs() < 1e-12);
        assert!(!s.z);
        let o = cfg
            .with(&ScoreOverrides {
                lambda: Some(0.0),
                tau_succ: Some(0.5),
            })
            .unwrap();
        let s = o.score(HeadOutputs {
            q: 0.5,
            p: 0.8,
            a: 0.9,
        });
        assert!((s.u - 0.45).abs() < 1e-12);
        assert!(s.z);
    }

    #[test]
    fn overrides_out_of_range_are_refused() {
        let cfg = UtilityConfig::default();
        let err = cfg
            .with(&ScoreOverrides {
                lambda: Some(1.5),
                tau_succ: None,
            })
            .unwrap_err();
        assert!(err.to_string().contains("lambda"), "{err}");
        let err = cfg
            .with(&ScoreOverrides {
                lambda: None,
                tau_succ: Some(f64::NAN),
            })
            .unwrap_err();
        assert!(err.to_string().contains("tau_succ"), "{err}");
    }

    #[test]
    fn save_load_round_trip_and_shape_errors() {
        let dir = tempfile::tempdir().unwrap();
        let h = heads();
        h.save(dir.path()).unwrap();
        let back = EvaluatorHeads::load(dir.path()).unwrap();
        assert_eq!(back, h);
        assert!(
            h.apply(&[1.0])
                .unwrap_err()
                .to_string()
                .contains("hidden_size")
        );
        let err = EvaluatorHeads::new(
            2,
            (vec![1.0], 0.0),
            (vec![0.0; 10], vec![0.0; 5]),
            (vec![0.0; 2], 0.0),
        )
        .unwrap_err();
        assert!(err.to_string().contains("success"), "{err}");
    }
}
