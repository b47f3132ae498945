//! The suite file as written: serde types, unchecked. Their field order is the canonical key
//! order of the suite text (plain values first, then tables, as TOML requires).

use serde::{Deserialize, Serialize};

/// `episodes = "dir"` or `episodes = ["dir", ...]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub(super) enum OneOrMany {
    One(String),
    Many(Vec<String>),
}

impl OneOrMany {
    pub(super) fn as_slice(&self) -> &[String] {
        match self {
            OneOrMany::One(one) => std::slice::from_ref(one),
            OneOrMany::Many(many) => many,
        }
    }
}

/// The suite file as written (unchecked). Field order is the canonical key order: plain values
/// first, then tables, as TOML requires.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct SuiteFile {
    pub(super) name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) description: Option<String>,
    pub(super) robot: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) camera: Option<String>,
    pub(super) conditions: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) lambda: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) tau_succ: Option<f64>,
    #[serde(default)]
    pub(super) seed: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) sampling_steps: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) bootstrap: Option<BootstrapFile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) pairwise: Option<PairwiseFile>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub(super) tasks: Vec<TaskFile>,
    pub(super) policies: Vec<PolicyFile>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub(super) gates: Vec<GateFile>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct BootstrapFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) resamples: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) confidence: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) seed: Option<u64>,
}

/// `[pairwise]`: the Bradley-Terry ranking's judgements (docs/ARCHITECTURE.md, "Reward, GRPO
/// and Bradley-Terry").
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct PairwiseFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) tie_margin: Option<f64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct TaskFile {
    pub(super) name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) instruction: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) success: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) failure: Option<Vec<String>>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct PolicyFile {
    pub(super) name: String,
    pub(super) episodes: OneOrMany,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) dataset_policy: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) reference_success_rate: Option<f64>,
}

/// Every key any gate kind may use; which are required or allowed is checked per kind, so an
/// error can name the key and the kind.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct GateFile {
    pub(super) kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) name: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) candidate: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) baseline: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) confidence: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) metric: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) policy: Option<String>,
}
