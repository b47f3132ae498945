//! [`ValidSuite`]: a suite whose every limit holds, its canonical text and SHA-256.

use super::*;

use super::checks::*;
use super::file::*;
use super::inline::PathRule;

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
    tie_margin: f64,
    tasks: Vec<TaskOverride>,
    policies: Vec<SuitePolicy>,
    gates: Vec<SuiteGate>,
    base_dir: PathBuf,
    text: String,
    canonical: String,
    sha256: String,
}

impl ValidSuite {
    /// Parses and checks `text`; relative dataset paths resolve against `base_dir` and absolute
    /// ones are taken as written (a suite file the operator wrote, or a stored run's text that
    /// passed its checks when the run started). Errors name the TOML key
    /// (`policies[1].reference_success_rate`) and the limit. Text from a client goes through
    /// [`ValidSuite::parse_inline`] instead.
    pub fn parse(text: &str, base_dir: &Path) -> Result<Self, ValidationError> {
        Self::parse_with(text, base_dir, PathRule::AsWritten)
    }

    pub(super) fn parse_with(
        text: &str,
        base_dir: &Path,
        rule: PathRule,
    ) -> Result<Self, ValidationError> {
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
        check_suite(file, base_dir, rule, text.to_string(), canonical, sha256)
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
    /// Margin on q below which two policies' rollouts of a condition tie in the pairwise
    /// (Bradley-Terry) ranking; `[pairwise] tie_margin`, default
    /// [`pelican_stats::DEFAULT_TIE_MARGIN`].
    pub fn tie_margin(&self) -> f64 {
        self.tie_margin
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
    /// Datasets per policy (the same for every policy).
    pub fn datasets_per_policy(&self) -> usize {
        self.policies[0].datasets.len()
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

pub(super) fn check_suite(
    file: SuiteFile,
    base_dir: &Path,
    rule: PathRule,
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
        pairwise,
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
    let tie_margin = check_pairwise(pairwise)?;
    let tasks = check_tasks(tasks)?;
    let policies = check_policies(policies, base_dir, rule)?;
    let per_policy = conditions * policies[0].datasets.len();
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
        tie_margin,
        tasks,
        policies,
        gates,
        base_dir: base_dir.to_path_buf(),
        text,
        canonical,
        sha256,
    })
}
