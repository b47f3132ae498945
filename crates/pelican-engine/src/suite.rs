//! Evaluation suites (report Sec. 4.6): a TOML file that says which policies to evaluate, on
//! which initial conditions, with which evaluator settings, and which CI gates must hold.
//!
//! ```toml
//! name = "demo_pick_place"          # [A-Za-z0-9_.-], at most 128 bytes
//! description = "five checkpoints"  # optional
//! robot = "franka_panda"            # registry robot; must match every dataset's manifest
//! camera = "tabletop"               # optional; must match the datasets' camera name
//! conditions = 20                   # initial conditions per policy and dataset: the first N
//! lambda = 0.5                      # optional utility weight (default: the evaluator's)
//! tau_succ = 0.5                    # optional success threshold (default: the evaluator's)
//! seed = 0                          # rollout noise; the same for every policy at a condition
//! sampling_steps = 0                # optional: 0 = the causal student (default)
//!
//! [bootstrap]                       # optional
//! resamples = 2000                  # 1..=100000
//! confidence = 0.95                 # (0, 1); also the Wilson intervals' level
//! seed = 0                          # default: the suite seed
//!
//! [[tasks]]                         # optional overrides of a dataset manifest's task
//! name = "pick_place"               # the manifest's task.name
//! instruction = "put the red cube on the plate"
//! success = ["the cube rests on the plate"]
//! failure = ["the cube falls off the table"]
//!
//! [[policies]]                      # 1..=64
//! name = "ckpt_1"
//! episodes = "data/pick_place_ckpt_1"   # a dataset folder, or a list (one per task)
//! dataset_policy = "ckpt_1"         # optional: the manifest policy to take episodes of
//! reference_success_rate = 0.35     # optional; default: the episodes' ground truth
//!
//! [[gates]]
//! kind = "no_regression"            # candidate not worse than baseline (exact McNemar)
//! candidate = "ckpt_5"
//! baseline = "ckpt_4"
//! confidence = 0.95
//! [[gates]]
//! kind = "min_rank_agreement"       # metric = "spearman" | "kendall" | "pearson"
//! metric = "spearman"
//! min = 0.8
//! [[gates]]
//! kind = "max_mmrv"
//! max = 0.1
//! [[gates]]
//! kind = "min_success"
//! policy = "ckpt_5"
//! min = 0.5
//! ```
//!
//! Relative `episodes` paths resolve against the folder of the suite file (for a suite sent
//! inline to the server: the server's suite folder). Every gate may also set `name`.
//!
//! Identity: the suite's SHA-256 is taken over its *canonical text*, the parsed suite written
//! back as TOML with a fixed key order and number format, so comments, whitespace and key order
//! do not change it while any value (including a path as written) does.

use std::path::{Path, PathBuf};

use pelican_stats::BootstrapConfig;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::validation::{FieldPath, ValidationError, check_count, check_in_range};

/// Largest suite text, in bytes (the API's limit on `suite_toml`).
pub const MAX_SUITE_BYTES: usize = 1 << 20;
/// Longest suite, policy, task or gate name, in bytes.
pub const MAX_NAME_BYTES: usize = 128;
/// Longest description, in bytes.
pub const MAX_DESCRIPTION_BYTES: usize = 4096;
/// Most policies in one suite.
pub const MAX_POLICIES: usize = 64;
/// Most dataset folders (tasks) per policy.
pub const MAX_DATASETS: usize = 32;
/// Most initial conditions per policy and dataset.
pub const MAX_CONDITIONS: usize = 10_000;
/// Most (policy, condition) work items in one run.
pub const MAX_ITEMS: usize = 100_000;
/// Most task overrides and gates.
pub const MAX_TASKS: usize = 32;
pub const MAX_GATES: usize = 64;
/// Longest path, instruction and checklist entry, in bytes.
pub const MAX_PATH_BYTES: usize = 4096;
pub const MAX_INSTRUCTION_BYTES: usize = 2048;
pub const MAX_CHECKLIST_ITEMS: usize = 16;
pub const MAX_CHECKLIST_ITEM_BYTES: usize = 512;
/// Default and largest bootstrap resamples.
pub const DEFAULT_RESAMPLES: usize = 2000;
pub const MAX_RESAMPLES: usize = 100_000;
/// Default confidence of intervals and of the no-regression gate.
pub const DEFAULT_CONFIDENCE: f64 = 0.95;

/// `episodes = "dir"` or `episodes = ["dir", ...]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
enum OneOrMany {
    One(String),
    Many(Vec<String>),
}

impl OneOrMany {
    fn as_slice(&self) -> &[String] {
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
struct SuiteFile {
    name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    description: Option<String>,
    robot: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    camera: Option<String>,
    conditions: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    lambda: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    tau_succ: Option<f64>,
    #[serde(default)]
    seed: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sampling_steps: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    bootstrap: Option<BootstrapFile>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    tasks: Vec<TaskFile>,
    policies: Vec<PolicyFile>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    gates: Vec<GateFile>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct BootstrapFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    resamples: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    confidence: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    seed: Option<u64>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TaskFile {
    name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    instruction: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    success: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    failure: Option<Vec<String>>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PolicyFile {
    name: String,
    episodes: OneOrMany,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dataset_policy: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    reference_success_rate: Option<f64>,
}

/// Every key any gate kind may use; which are required or allowed is checked per kind, so an
/// error can name the key and the kind.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct GateFile {
    kind: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    name: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    candidate: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    baseline: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    confidence: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    metric: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    policy: Option<String>,
}

/// A task override: replaces a dataset manifest's instruction and checklist.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskOverride {
    pub name: String,
    pub instruction: Option<String>,
    pub success: Option<Vec<String>>,
    pub failure: Option<Vec<String>>,
}

/// One policy of a suite.
#[derive(Debug, Clone, PartialEq)]
pub struct SuitePolicy {
    pub name: String,
    /// Dataset folders, resolved against the suite folder; dataset j holds task j.
    pub episodes: Vec<PathBuf>,
    /// The manifest policy name whose episodes to take; `None`: the policy's own name when the
    /// manifest lists it, else every episode.
    pub dataset_policy: Option<String>,
    pub reference_success_rate: Option<f64>,
}

/// Ranking metric of a [`Gate::MinRankAgreement`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RankMetric {
    Pearson,
    Spearman,
    Kendall,
}

impl RankMetric {
    pub fn name(self) -> &'static str {
        match self {
            RankMetric::Pearson => "pearson",
            RankMetric::Spearman => "spearman",
            RankMetric::Kendall => "kendall",
        }
    }
}

/// A CI gate, evaluated when a run has finished every item.
#[derive(Debug, Clone, PartialEq)]
pub enum Gate {
    /// Fails when the candidate's estimated success is lower than the baseline's with
    /// `confidence`, by a one-sided exact McNemar test over the shared conditions (see
    /// `runs::gates`).
    NoRegression {
        candidate: usize,
        baseline: usize,
        confidence: f64,
    },
    /// Fails when the metric is below `min` or undefined.
    MinRankAgreement { metric: RankMetric, min: f64 },
    /// Fails when MMRV is above `max`.
    MaxMmrv { max: f64 },
    /// Fails when the policy's estimated success rate is below `min`.
    MinSuccess { policy: usize, min: f64 },
}

impl Gate {
    pub fn kind(&self) -> &'static str {
        match self {
            Gate::NoRegression { .. } => "no_regression",
            Gate::MinRankAgreement { .. } => "min_rank_agreement",
            Gate::MaxMmrv { .. } => "max_mmrv",
            Gate::MinSuccess { .. } => "min_success",
        }
    }
}

/// A named gate.
#[derive(Debug, Clone, PartialEq)]
pub struct SuiteGate {
    pub name: String,
    pub gate: Gate,
}

/// A suite whose every limit holds. The only way to build one is [`ValidSuite::parse`].
#[derive(Debug, Clone)]
pub struct ValidSuite {
    name: String,
    description: Option<String>,
    robot: String,
    camera: Option<String>,
    conditions: usize,
    lambda: Option<f64>,
    tau_succ: Option<f64>,
    seed: u64,
    sampling_steps: u32,
    bootstrap: BootstrapConfig,
    tasks: Vec<TaskOverride>,
    policies: Vec<SuitePolicy>,
    gates: Vec<SuiteGate>,
    base_dir: PathBuf,
    text: String,
    canonical: String,
    sha256: String,
}

impl ValidSuite {
    /// Parses and checks `text`; relative dataset paths resolve against `base_dir`. Errors name
    /// the TOML key (`policies[1].reference_success_rate`) and the limit.
    pub fn parse(text: &str, base_dir: &Path) -> Result<Self, ValidationError> {
        let root = FieldPath::root("suite");
        if text.len() > MAX_SUITE_BYTES {
            return Err(root.error(format!(
                "must be at most {MAX_SUITE_BYTES} bytes, got {}",
                text.len()
            )));
        }
        let file: SuiteFile = toml::from_str(text)
            .map_err(|e| root.error(format!("invalid TOML: {}", e.to_string().trim_end())))?;
        let canonical = toml::to_string(&file)
            .map_err(|e| root.error(format!("cannot write the canonical form: {e}")))?;
        let sha256 = hex::encode(Sha256::digest(canonical.as_bytes()));
        check_suite(file, base_dir, text.to_string(), canonical, sha256)
    }

    /// Reads and parses a suite file; its folder is the base of relative paths.
    pub fn from_file(path: &Path) -> Result<Self, ValidationError> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            FieldPath::root("suite").error(format!("cannot read {}: {e}", path.display()))
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        let base = if base.as_os_str().is_empty() {
            Path::new(".")
        } else {
            base
        };
        Self::parse(&text, base)
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn description(&self) -> Option<&str> {
        self.description.as_deref()
    }
    pub fn robot(&self) -> &str {
        &self.robot
    }
    pub fn camera(&self) -> Option<&str> {
        self.camera.as_deref()
    }
    /// Initial conditions per policy and dataset.
    pub fn conditions(&self) -> usize {
        self.conditions
    }
    pub fn lambda(&self) -> Option<f64> {
        self.lambda
    }
    pub fn tau_succ(&self) -> Option<f64> {
        self.tau_succ
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
    pub fn sampling_steps(&self) -> u32 {
        self.sampling_steps
    }
    pub fn bootstrap(&self) -> BootstrapConfig {
        self.bootstrap
    }
    pub fn tasks(&self) -> &[TaskOverride] {
        &self.tasks
    }
    pub fn policies(&self) -> &[SuitePolicy] {
        &self.policies
    }
    pub fn gates(&self) -> &[SuiteGate] {
        &self.gates
    }
    /// Dataset folders per policy (the same for every policy).
    pub fn datasets_per_policy(&self) -> usize {
        self.policies[0].episodes.len()
    }
    /// Conditions per policy over all its datasets.
    pub fn conditions_per_policy(&self) -> usize {
        self.conditions * self.datasets_per_policy()
    }
    /// Work items of a run: policies x conditions per policy.
    pub fn total_items(&self) -> usize {
        self.policies.len() * self.conditions_per_policy()
    }
    /// Index of the policy called `name`.
    pub fn policy_index(&self, name: &str) -> Option<usize> {
        self.policies.iter().position(|p| p.name == name)
    }
    /// The folder relative paths were resolved against.
    pub fn base_dir(&self) -> &Path {
        &self.base_dir
    }
    /// The text as given (what a run stores, so it can be resumed).
    pub fn text(&self) -> &str {
        &self.text
    }
    /// The canonical text the hash is taken over.
    pub fn canonical_text(&self) -> &str {
        &self.canonical
    }
    /// Lowercase hex SHA-256 of [`Self::canonical_text`].
    pub fn sha256(&self) -> &str {
        &self.sha256
    }
}

fn check_suite(
    file: SuiteFile,
    base_dir: &Path,
    text: String,
    canonical: String,
    sha256: String,
) -> Result<ValidSuite, ValidationError> {
    let SuiteFile {
        name,
        description,
        robot,
        camera,
        conditions,
        lambda,
        tau_succ,
        seed,
        sampling_steps,
        bootstrap,
        tasks,
        policies,
        gates,
    } = file;
    check_identifier(&FieldPath::root("name"), &name)?;
    if let Some(d) = &description {
        check_text(&FieldPath::root("description"), d, 0, MAX_DESCRIPTION_BYTES)?;
    }
    check_text(&FieldPath::root("robot"), &robot, 1, MAX_NAME_BYTES)?;
    if let Some(c) = &camera {
        check_text(&FieldPath::root("camera"), c, 1, MAX_NAME_BYTES)?;
    }
    let conditions = usize::try_from(conditions).unwrap_or(usize::MAX);
    check_number(
        &FieldPath::root("conditions"),
        conditions,
        1,
        MAX_CONDITIONS,
    )?;
    let lambda = lambda
        .map(|v| check_in_range(&FieldPath::root("lambda"), v, 0.0, 1.0))
        .transpose()?;
    let tau_succ = tau_succ
        .map(|v| check_in_range(&FieldPath::root("tau_succ"), v, 0.0, 1.0))
        .transpose()?;
    let sampling_steps = sampling_steps.unwrap_or(0);
    let max_steps = crate::world_model::MAX_SAMPLING_STEPS;
    if sampling_steps > max_steps {
        return Err(FieldPath::root("sampling_steps")
            .error(format!("must be at most {max_steps}, got {sampling_steps}")));
    }
    let bootstrap = check_bootstrap(bootstrap, seed)?;
    let tasks = check_tasks(tasks)?;
    let policies = check_policies(policies, base_dir)?;
    let per_policy = conditions * policies[0].episodes.len();
    let items = per_policy.saturating_mul(policies.len());
    if items > MAX_ITEMS {
        return Err(FieldPath::root("conditions").error(format!(
            "policies x datasets x conditions must be at most {MAX_ITEMS}, got {items}"
        )));
    }
    let work = bootstrap.resamples as u64 * items as u64;
    if work > crate::ranking::MAX_BOOTSTRAP_WORK {
        return Err(FieldPath::root("bootstrap")
            .field("resamples")
            .error(format!(
                "resamples x policies x conditions must be at most {}, got {work}",
                crate::ranking::MAX_BOOTSTRAP_WORK
            )));
    }
    let gates = check_gates(gates, &policies, bootstrap.confidence)?;
    Ok(ValidSuite {
        name,
        description,
        robot,
        camera,
        conditions,
        lambda,
        tau_succ,
        seed,
        sampling_steps,
        bootstrap,
        tasks,
        policies,
        gates,
        base_dir: base_dir.to_path_buf(),
        text,
        canonical,
        sha256,
    })
}

fn check_bootstrap(
    file: Option<BootstrapFile>,
    suite_seed: u64,
) -> Result<BootstrapConfig, ValidationError> {
    let path = FieldPath::root("bootstrap");
    let BootstrapFile {
        resamples,
        confidence,
        seed,
    } = file.unwrap_or(BootstrapFile {
        resamples: None,
        confidence: None,
        seed: None,
    });
    let resamples = match resamples {
        None => DEFAULT_RESAMPLES,
        Some(n) => {
            let n = usize::try_from(n).unwrap_or(usize::MAX);
            check_number(&path.field("resamples"), n, 1, MAX_RESAMPLES)?;
            n
        }
    };
    let confidence = match confidence {
        None => DEFAULT_CONFIDENCE,
        Some(c) => check_open_unit(&path.field("confidence"), c)?,
    };
    Ok(BootstrapConfig {
        resamples,
        confidence,
        seed: seed.unwrap_or(suite_seed),
    })
}

fn check_tasks(tasks: Vec<TaskFile>) -> Result<Vec<TaskOverride>, ValidationError> {
    let root = FieldPath::root("tasks");
    check_count(&root, tasks.len(), 0, MAX_TASKS)?;
    let mut out: Vec<TaskOverride> = Vec::with_capacity(tasks.len());
    for (i, task) in tasks.into_iter().enumerate() {
        let path = root.index(i);
        let TaskFile {
            name,
            instruction,
            success,
            failure,
        } = task;
        check_text(&path.field("name"), &name, 1, MAX_NAME_BYTES)?;
        if out.iter().any(|t| t.name == name) {
            return Err(path
                .field("name")
                .error(format!("must be unique, `{name}` appears twice")));
        }
        if let Some(text) = &instruction {
            check_text(&path.field("instruction"), text, 1, MAX_INSTRUCTION_BYTES)?;
        }
        for (key, items) in [("success", &success), ("failure", &failure)] {
            if let Some(items) = items {
                let p = path.field(key);
                check_count(&p, items.len(), 0, MAX_CHECKLIST_ITEMS)?;
                for (k, item) in items.iter().enumerate() {
                    check_text(&p.index(k), item, 1, MAX_CHECKLIST_ITEM_BYTES)?;
                }
            }
        }
        out.push(TaskOverride {
            name,
            instruction,
            success,
            failure,
        });
    }
    Ok(out)
}

fn check_policies(
    policies: Vec<PolicyFile>,
    base_dir: &Path,
) -> Result<Vec<SuitePolicy>, ValidationError> {
    let root = FieldPath::root("policies");
    check_count(&root, policies.len(), 1, MAX_POLICIES)?;
    let datasets = policies[0].episodes.as_slice().len();
    let mut out: Vec<SuitePolicy> = Vec::with_capacity(policies.len());
    for (i, policy) in policies.into_iter().enumerate() {
        let path = root.index(i);
        let PolicyFile {
            name,
            episodes,
            dataset_policy,
            reference_success_rate,
        } = policy;
        check_text(&path.field("name"), &name, 1, MAX_NAME_BYTES)?;
        if name.chars().any(char::is_control) {
            return Err(path
                .field("name")
                .error("must not contain control characters"));
        }
        if out.iter().any(|p| p.name == name) {
            return Err(path
                .field("name")
                .error(format!("must be unique, `{name}` appears twice")));
        }
        let episodes_path = path.field("episodes");
        let dirs = episodes.as_slice();
        check_count(&episodes_path, dirs.len(), 1, MAX_DATASETS)?;
        if dirs.len() != datasets {
            return Err(episodes_path.error(format!(
                "every policy needs the same number of dataset folders (one per task): \
                 policies[0] has {datasets}, this one has {}",
                dirs.len()
            )));
        }
        let mut resolved = Vec::with_capacity(dirs.len());
        for (j, dir) in dirs.iter().enumerate() {
            check_text(&episodes_path.index(j), dir, 1, MAX_PATH_BYTES)?;
            let p = Path::new(dir);
            resolved.push(if p.is_absolute() {
                p.to_path_buf()
            } else {
                base_dir.join(p)
            });
        }
        if let Some(dp) = &dataset_policy {
            check_text(&path.field("dataset_policy"), dp, 1, MAX_NAME_BYTES)?;
        }
        let reference_success_rate = reference_success_rate
            .map(|v| check_in_range(&path.field("reference_success_rate"), v, 0.0, 1.0))
            .transpose()?;
        out.push(SuitePolicy {
            name,
            episodes: resolved,
            dataset_policy,
            reference_success_rate,
        });
    }
    Ok(out)
}

fn check_gates(
    gates: Vec<GateFile>,
    policies: &[SuitePolicy],
    default_confidence: f64,
) -> Result<Vec<SuiteGate>, ValidationError> {
    let root = FieldPath::root("gates");
    check_count(&root, gates.len(), 0, MAX_GATES)?;
    let mut out: Vec<SuiteGate> = Vec::with_capacity(gates.len());
    for (i, file) in gates.into_iter().enumerate() {
        let path = root.index(i);
        let gate = check_gate(&path, &file, policies, default_confidence)?;
        let name = match file.name {
            Some(name) => {
                check_text(&path.field("name"), &name, 1, MAX_NAME_BYTES)?;
                name
            }
            None => default_gate_name(&gate, policies),
        };
        if out.iter().any(|g| g.name == name) {
            return Err(path.field("name").error(format!(
                "gate names must be unique, `{name}` appears twice (set `name` to tell them apart)"
            )));
        }
        out.push(SuiteGate { name, gate });
    }
    Ok(out)
}

fn default_gate_name(gate: &Gate, policies: &[SuitePolicy]) -> String {
    match gate {
        Gate::NoRegression {
            candidate,
            baseline,
            ..
        } => format!(
            "no_regression({} vs {})",
            policies[*candidate].name, policies[*baseline].name
        ),
        Gate::MinRankAgreement { metric, .. } => format!("min_rank_agreement({})", metric.name()),
        Gate::MaxMmrv { .. } => "max_mmrv".to_string(),
        Gate::MinSuccess { policy, .. } => format!("min_success({})", policies[*policy].name),
    }
}

fn check_gate(
    path: &FieldPath,
    file: &GateFile,
    policies: &[SuitePolicy],
    default_confidence: f64,
) -> Result<Gate, ValidationError> {
    const KINDS: &str = "no_regression, min_rank_agreement, max_mmrv or min_success";
    let kind = file.kind.as_str();
    let allowed: &[&str] = match kind {
        "no_regression" => &["candidate", "baseline", "confidence"],
        "min_rank_agreement" => &["metric", "min"],
        "max_mmrv" => &["max"],
        "min_success" => &["policy", "min"],
        other => {
            return Err(path
                .field("kind")
                .error(format!("must be {KINDS}, got `{other}`")));
        }
    };
    let present = [
        ("candidate", file.candidate.is_some()),
        ("baseline", file.baseline.is_some()),
        ("confidence", file.confidence.is_some()),
        ("metric", file.metric.is_some()),
        ("min", file.min.is_some()),
        ("max", file.max.is_some()),
        ("policy", file.policy.is_some()),
    ];
    if let Some((key, _)) = present
        .iter()
        .find(|(key, set)| *set && !allowed.contains(key))
    {
        return Err(path.field(key).error(format!(
            "is not a key of a `{kind}` gate (its keys: {})",
            allowed.join(", ")
        )));
    }
    let required = |key: &str, value: Option<f64>| {
        value.ok_or_else(|| {
            path.field(key)
                .error(format!("is required for a `{kind}` gate"))
        })
    };
    let policy = |key: &str, value: &Option<String>| -> Result<usize, ValidationError> {
        let name = value.as_deref().ok_or_else(|| {
            path.field(key)
                .error(format!("is required for a `{kind}` gate"))
        })?;
        policies.iter().position(|p| p.name == name).ok_or_else(|| {
            let names: Vec<&str> = policies.iter().map(|p| p.name.as_str()).collect();
            path.field(key).error(format!(
                "must name a policy of the suite {names:?}, got `{name}`"
            ))
        })
    };
    let needs_ranking = |gate: Gate| {
        if policies.len() < 2 {
            Err(path.field("kind").error(format!(
                "a `{kind}` gate compares policies and needs at least 2, the suite has {}",
                policies.len()
            )))
        } else {
            Ok(gate)
        }
    };
    match kind {
        "no_regression" => {
            let candidate = policy("candidate", &file.candidate)?;
            let baseline = policy("baseline", &file.baseline)?;
            if candidate == baseline {
                return Err(path
                    .field("baseline")
                    .error("must differ from the candidate"));
            }
            let confidence = match file.confidence {
                Some(c) => check_open_unit(&path.field("confidence"), c)?,
                None => default_confidence,
            };
            Ok(Gate::NoRegression {
                candidate,
                baseline,
                confidence,
            })
        }
        "min_rank_agreement" => {
            let metric = match file.metric.as_deref() {
                Some("spearman") => RankMetric::Spearman,
                Some("kendall") => RankMetric::Kendall,
                Some("pearson") => RankMetric::Pearson,
                Some(other) => {
                    return Err(path.field("metric").error(format!(
                        "must be \"spearman\", \"kendall\" or \"pearson\", got \"{other}\""
                    )));
                }
                None => {
                    return Err(path
                        .field("metric")
                        .error("is required for a `min_rank_agreement` gate"));
                }
            };
            let min = check_in_range(&path.field("min"), required("min", file.min)?, -1.0, 1.0)?;
            needs_ranking(Gate::MinRankAgreement { metric, min })
        }
        "max_mmrv" => {
            let max = check_in_range(&path.field("max"), required("max", file.max)?, 0.0, 1.0)?;
            needs_ranking(Gate::MaxMmrv { max })
        }
        _ => {
            let policy = policy("policy", &file.policy)?;
            let min = check_in_range(&path.field("min"), required("min", file.min)?, 0.0, 1.0)?;
            Ok(Gate::MinSuccess { policy, min })
        }
    }
}

/// Names that become file and report names: 1..=128 bytes of `[A-Za-z0-9_.-]`, not starting
/// with a dot.
pub fn check_identifier(path: &FieldPath, name: &str) -> Result<(), ValidationError> {
    check_text(path, name, 1, MAX_NAME_BYTES)?;
    let ok = name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
        && !name.starts_with('.');
    if !ok {
        return Err(path.error(format!(
            "must use only letters, digits, `_`, `-` and `.` (not first), got `{name}`"
        )));
    }
    Ok(())
}

fn check_text(path: &FieldPath, text: &str, min: usize, max: usize) -> Result<(), ValidationError> {
    if text.len() < min {
        return Err(path.error(format!("must not be empty (at least {min} byte)")));
    }
    if text.len() > max {
        return Err(path.error(format!("must be at most {max} bytes, got {}", text.len())));
    }
    Ok(())
}

fn check_number(
    path: &FieldPath,
    value: usize,
    min: usize,
    max: usize,
) -> Result<(), ValidationError> {
    if value < min || value > max {
        return Err(path.error(format!("must be within [{min}, {max}], got {value}")));
    }
    Ok(())
}

fn check_open_unit(path: &FieldPath, value: f64) -> Result<f64, ValidationError> {
    if value.is_finite() && value > 0.0 && value < 1.0 {
        Ok(value)
    } else {
        Err(path.error(format!("must be inside (0, 1), got {value}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SUITE: &str = r#"
# A comment that does not change the hash.
name = "demo"
robot = "franka_panda"
conditions = 4
tau_succ = 0.6
seed = 3

[bootstrap]
resamples = 500

[[policies]]
name = "a"
episodes = "data/a"

[[policies]]
name = "b"
episodes = "/abs/b"
reference_success_rate = 0.5

[[gates]]
kind = "no_regression"
candidate = "b"
baseline = "a"

[[gates]]
kind = "min_rank_agreement"
metric = "kendall"
min = 0.5
"#;

    fn parse(text: &str) -> Result<ValidSuite, ValidationError> {
        ValidSuite::parse(text, Path::new("/suites"))
    }

    fn with(replace: &str, by: &str) -> String {
        assert!(SUITE.contains(replace), "{replace}");
        SUITE.replacen(replace, by, 1)
    }

    #[test]
    fn parses_defaults_paths_and_gates() {
        let suite = parse(SUITE).unwrap();
        assert_eq!(suite.name(), "demo");
        assert_eq!(suite.conditions(), 4);
        assert_eq!(suite.total_items(), 8);
        assert_eq!(suite.lambda(), None);
        assert_eq!(suite.tau_succ(), Some(0.6));
        assert_eq!(
            suite.bootstrap(),
            BootstrapConfig {
                resamples: 500,
                confidence: 0.95,
                seed: 3
            }
        );
        assert_eq!(
            suite.policies()[0].episodes,
            vec![PathBuf::from("/suites/data/a")]
        );
        assert_eq!(suite.policies()[1].episodes, vec![PathBuf::from("/abs/b")]);
        assert_eq!(suite.gates()[0].name, "no_regression(b vs a)");
        assert_eq!(
            suite.gates()[0].gate,
            Gate::NoRegression {
                candidate: 1,
                baseline: 0,
                confidence: 0.95
            }
        );
        assert_eq!(
            suite.gates()[1].gate,
            Gate::MinRankAgreement {
                metric: RankMetric::Kendall,
                min: 0.5
            }
        );
        assert_eq!(suite.sha256().len(), 64);
    }

    #[test]
    fn hash_ignores_layout_but_not_values() {
        let a = parse(SUITE).unwrap();
        let reformatted = SUITE
            .replace("# A comment that does not change the hash.\n", "")
            .replace("conditions = 4", "conditions    =    4   # four");
        let b = parse(&reformatted).unwrap();
        assert_eq!(a.sha256(), b.sha256());
        assert_eq!(a.canonical_text(), b.canonical_text());
        let c = parse(&with("seed = 3", "seed = 4")).unwrap();
        assert_ne!(a.sha256(), c.sha256());
        // The canonical text is itself a valid suite with the same hash.
        let again = parse(a.canonical_text()).unwrap();
        assert_eq!(again.sha256(), a.sha256());
    }

    #[test]
    fn errors_name_the_key_and_the_limit() {
        let cases = [
            (
                with("conditions = 4", "conditions = 0"),
                "conditions",
                "[1, 10000]",
            ),
            (
                with("tau_succ = 0.6", "tau_succ = 1.5"),
                "tau_succ",
                "[0, 1]",
            ),
            (
                with("resamples = 500", "resamples = 0"),
                "bootstrap.resamples",
                "[1, 100000]",
            ),
            (
                with(
                    "reference_success_rate = 0.5",
                    "reference_success_rate = -0.1",
                ),
                "policies[1].reference_success_rate",
                "[0, 1]",
            ),
            (
                with("name = \"b\"", "name = \"a\""),
                "policies[1].name",
                "unique",
            ),
            (
                with("baseline = \"a\"", "baseline = \"z\""),
                "gates[0].baseline",
                "must name a policy",
            ),
            (
                with("metric = \"kendall\"", "metric = \"tau\""),
                "gates[1].metric",
                "\"spearman\", \"kendall\" or \"pearson\"",
            ),
            (with("min = 0.5", "min = 2.0"), "gates[1].min", "[-1, 1]"),
            (
                with("min = 0.5", "min = 0.5\nmax = 0.1"),
                "gates[1].max",
                "not a key of a `min_rank_agreement` gate",
            ),
            (
                with("kind = \"no_regression\"", "kind = \"nope\""),
                "gates[0].kind",
                "must be no_regression",
            ),
            (
                with("name = \"demo\"", "name = \"../x\""),
                "name",
                "only letters",
            ),
            (
                with(
                    "episodes = \"/abs/b\"",
                    "episodes = [\"/abs/b\", \"/abs/c\"]",
                ),
                "policies[1].episodes",
                "same number of dataset folders",
            ),
        ];
        for (text, field, needle) in cases {
            let err = parse(&text).unwrap_err();
            assert_eq!(err.field, field, "{err}");
            assert!(err.reason.contains(needle), "{err}");
        }
        let err = parse(&with("seed = 3", "seed = 3\nsede = 4")).unwrap_err();
        assert_eq!(err.field, "suite");
        assert!(err.reason.contains("unknown field `sede`"), "{err}");
        let err = parse("name = ").unwrap_err();
        assert_eq!(err.field, "suite");
        assert!(err.reason.contains("invalid TOML"), "{err}");
    }

    #[test]
    fn the_example_suites_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../eval_suites");
        let demo = ValidSuite::from_file(&dir.join("demo_pick_place.toml")).unwrap();
        assert_eq!(demo.name(), "demo_pick_place");
        assert_eq!(demo.policies().len(), 5);
        assert_eq!(demo.total_items(), 150);
        assert_eq!(demo.gates().len(), 4);
        assert!(demo.policies()[0].episodes[0].ends_with("target/demo-data/eval/ckpt_1"));
    }

    #[test]
    fn ranking_gates_need_two_policies() {
        let text = r#"
name = "one"
robot = "franka_panda"
conditions = 2
[[policies]]
name = "a"
episodes = "d"
[[gates]]
kind = "max_mmrv"
max = 0.1
"#;
        let err = parse(text).unwrap_err();
        assert_eq!(err.field, "gates[0].kind");
        assert!(err.reason.contains("at least 2"), "{err}");
    }
}
