//! The per-section checks of a suite; every error names its TOML key and the limit broken.

use super::*;

use super::file::*;
use super::inline::{PathRule, check_relative};

pub(super) fn check_bootstrap(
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

/// `[pairwise] tie_margin`: a margin on q in [0, 1] (docs/ARCHITECTURE.md, "Reward, GRPO and
/// Bradley-Terry").
pub(super) fn check_pairwise(file: Option<PairwiseFile>) -> Result<f64, ValidationError> {
    let Some(PairwiseFile { tie_margin }) = file else {
        return Ok(pelican_stats::DEFAULT_TIE_MARGIN);
    };
    match tie_margin {
        None => Ok(pelican_stats::DEFAULT_TIE_MARGIN),
        Some(m) => check_in_range(
            &FieldPath::root("pairwise").field("tie_margin"),
            m,
            0.0,
            1.0,
        ),
    }
}

pub(super) fn check_tasks(tasks: Vec<TaskFile>) -> Result<Vec<TaskOverride>, ValidationError> {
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

pub(super) fn check_policies(
    policies: Vec<PolicyFile>,
    base_dir: &Path,
    rule: PathRule,
) -> Result<Vec<SuitePolicy>, ValidationError> {
    let root = FieldPath::root("policies");
    check_count(&root, policies.len(), 1, MAX_POLICIES)?;
    let mut datasets = None;
    let mut out: Vec<SuitePolicy> = Vec::with_capacity(policies.len());
    for (i, policy) in policies.into_iter().enumerate() {
        let path = root.index(i);
        let PolicyFile {
            name,
            episodes,
            dataset_policy,
            reference_success_rate,
            lerobot,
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
        let resolve = |field: &FieldPath, text: &str| -> Result<PathBuf, ValidationError> {
            check_text(field, text, 1, MAX_PATH_BYTES)?;
            let p = Path::new(text);
            if rule == PathRule::UnderRoot {
                check_relative(field, p)?;
            }
            Ok(if p.is_absolute() {
                p.to_path_buf()
            } else {
                base_dir.join(p)
            })
        };
        let (key, resolved) = match (episodes, lerobot) {
            (Some(_), Some(_)) => {
                return Err(path.field("lerobot").error(
                    "give either `episodes` (episodes-v1 folders) or `lerobot` (LeRobot \
                     datasets with their mappings), not both",
                ));
            }
            (None, None) => {
                return Err(path.field("episodes").error(
                    "is required: give `episodes` (episodes-v1 folders) or `lerobot = { dir = \
                     \"..\", mapping = \"..\" }` (a LeRobot dataset with its mapping)",
                ));
            }
            (Some(episodes), None) => {
                let key = path.field("episodes");
                let dirs = episodes.as_slice();
                check_count(&key, dirs.len(), 1, MAX_DATASETS)?;
                let mut resolved = Vec::with_capacity(dirs.len());
                for (j, dir) in dirs.iter().enumerate() {
                    resolved.push(PolicyDataset::Episodes(resolve(&key.index(j), dir)?));
                }
                (key, resolved)
            }
            (None, Some(lerobot)) => {
                let key = path.field("lerobot");
                let sources = lerobot.as_slice();
                check_count(&key, sources.len(), 1, MAX_DATASETS)?;
                if dataset_policy.is_some() {
                    return Err(path.field("dataset_policy").error(
                        "does not apply to `lerobot` datasets (a LeRobot dataset holds one \
                         policy's episodes): remove it",
                    ));
                }
                let mut resolved = Vec::with_capacity(sources.len());
                for (j, source) in sources.iter().enumerate() {
                    let entry = key.index(j);
                    let size = match source.size {
                        None => DEFAULT_LEROBOT_SIZE,
                        Some([w, h]) => {
                            let (lo, hi) = LEROBOT_SIZE_RANGE;
                            let ok = |v: u64| (lo..=hi).contains(&v) && v.is_multiple_of(2);
                            if !(ok(w) && ok(h)) {
                                return Err(entry.field("size").error(format!(
                                    "must be [width, height], both even and within [{lo}, \
                                     {hi}], got [{w}, {h}]"
                                )));
                            }
                            (w as u32, h as u32)
                        }
                    };
                    resolved.push(PolicyDataset::LeRobot {
                        dir: resolve(&entry.field("dir"), &source.dir)?,
                        mapping: resolve(&entry.field("mapping"), &source.mapping)?,
                        size,
                    });
                }
                (key, resolved)
            }
        };
        let expected = *datasets.get_or_insert(resolved.len());
        if resolved.len() != expected {
            return Err(key.error(format!(
                "every policy needs the same number of datasets (one per task): policies[0] \
                 has {expected}, this one has {}",
                resolved.len()
            )));
        }
        if let Some(dp) = &dataset_policy {
            check_text(&path.field("dataset_policy"), dp, 1, MAX_NAME_BYTES)?;
        }
        let reference_success_rate = reference_success_rate
            .map(|v| check_in_range(&path.field("reference_success_rate"), v, 0.0, 1.0))
            .transpose()?;
        out.push(SuitePolicy {
            name,
            datasets: resolved,
            dataset_policy,
            reference_success_rate,
        });
    }
    Ok(out)
}

pub(super) fn check_gates(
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

pub(super) fn default_gate_name(gate: &Gate, policies: &[SuitePolicy]) -> String {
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

pub(super) fn check_gate(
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

pub(super) fn check_text(
    path: &FieldPath,
    text: &str,
    min: usize,
    max: usize,
) -> Result<(), ValidationError> {
    if text.len() < min {
        return Err(path.error(format!("must not be empty (at least {min} byte)")));
    }
    if text.len() > max {
        return Err(path.error(format!("must be at most {max} bytes, got {}", text.len())));
    }
    Ok(())
}

pub(super) fn check_number(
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

pub(super) fn check_open_unit(path: &FieldPath, value: f64) -> Result<f64, ValidationError> {
    if value.is_finite() && value > 0.0 && value < 1.0 {
        Ok(value)
    } else {
        Err(path.error(format!("must be inside (0, 1), got {value}")))
    }
}
