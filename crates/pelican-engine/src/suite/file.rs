//! The suite file as written: serde types, unchecked. Their field order is the canonical key
//! order of the suite text (plain values first, then tables, as TOML requires).

use serde::{Deserialize, Deserializer, Serialize};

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

/// A policy. Exactly one of `episodes` and `lerobot` is given (checked with the key named);
/// `lerobot` is a table, so it comes after the plain values.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct PolicyFile {
    pub(super) name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) episodes: Option<OneOrMany>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) dataset_policy: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) reference_success_rate: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) lerobot: Option<LeRobotSources>,
}

/// `lerobot = { dir = "..", mapping = ".." }`: a LeRobot dataset read through its mapping file
/// (docs/lerobot.md, "Evaluation suites on a LeRobot dataset").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct LeRobotFile {
    pub(super) dir: String,
    pub(super) mapping: String,
    /// `[width, height]` of the frames, the world model's input (default 64x64).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(super) size: Option<[u64; 2]>,
}

/// One `lerobot` table or a list of them (one per task), as `episodes` takes one folder or a
/// list. Read by hand rather than as an untagged enum, so that a wrong key inside the table is
/// reported by name instead of as "no variant matched".
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub(super) enum LeRobotSources {
    One(LeRobotFile),
    Many(Vec<LeRobotFile>),
}

impl LeRobotSources {
    pub(super) fn as_slice(&self) -> &[LeRobotFile] {
        match self {
            LeRobotSources::One(one) => std::slice::from_ref(one),
            LeRobotSources::Many(many) => many,
        }
    }
}

impl<'de> Deserialize<'de> for LeRobotSources {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let value = toml::Value::deserialize(deserializer)?;
        let one = |v: toml::Value| {
            LeRobotFile::deserialize(v).map_err(|e| D::Error::custom(e.to_string().trim_end()))
        };
        if let toml::Value::Array(items) = value {
            items
                .into_iter()
                .map(one)
                .collect::<Result<Vec<_>, _>>()
                .map(LeRobotSources::Many)
        } else if value.is_table() {
            one(value).map(LeRobotSources::One)
        } else {
            Err(D::Error::custom(format!(
                "expected a table {{ dir = \"..\", mapping = \"..\" }} or a list of them, got a {}",
                value.type_str()
            )))
        }
    }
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
