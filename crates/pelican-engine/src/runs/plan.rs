//! From a suite to checked work items: reads every dataset a suite names, selects each policy's
//! first `conditions` episodes per dataset, and checks everything a rollout will need (robot,
//! camera, frame size, trajectories, instruction and checklist) before any model work starts,
//! so a bad suite fails at once with the suite key that is wrong instead of hours into a run.
//!
//! Matched-action protocol (report Sec. 4.6): condition c of every policy is the same initial
//! condition (same seed, same initial frame); the policy's recorded action trajectory is
//! imagined from that frame. Condition indices are task-major: dataset j's k-th episode is
//! condition `j * conditions + k`.

use std::sync::Arc;

use image::RgbImage;
use pelican_data::episodes::{
    Manifest as DatasetManifest, SelectedEpisode as Episode, Selection, load_selected,
    read_manifest,
};
use pelican_embodiment::CameraSpec;
use pelican_models::evaluator::{Checklist, RgbFrame};

use crate::embodiment::{CameraInput, Embodiments, Layout, TrajectoryInput};
use crate::error::EngineError;
use crate::evaluator::{ScoreInput, ValidScoreRollouts};
use crate::lerobot;
use crate::suite::{PolicyDataset, SuitePolicy, ValidSuite};
use crate::validation::{FieldPath, ValidationError};
use crate::world_model::{RolloutsInput, ValidGenerateRollouts};

/// Everything about one task (dataset slot) that is the same for every condition of it.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskSettings {
    /// The manifest's task name.
    pub name: String,
    pub instruction: String,
    pub checklist: Checklist,
    pub robot: String,
    /// The camera the frames were rendered with (the action video is rendered with it too).
    pub camera: CameraSpec,
    pub lambda: Option<f64>,
    pub tau_succ: Option<f64>,
    pub sampling_steps: u32,
}

/// One (policy, condition) work item whose inputs passed every model-independent check.
#[derive(Debug, Clone)]
pub struct ValidCondition {
    policy: usize,
    policy_name: String,
    condition: usize,
    task: Arc<TaskSettings>,
    seed: i64,
    rollout_seed: u64,
    reference_success: bool,
    initial_frame: RgbImage,
    rows: Vec<Vec<f64>>,
}

impl ValidCondition {
    /// Index of the policy in the suite.
    pub fn policy(&self) -> usize {
        self.policy
    }
    pub fn policy_name(&self) -> &str {
        &self.policy_name
    }
    /// Condition index within the policy (task-major).
    pub fn condition(&self) -> usize {
        self.condition
    }
    pub fn task(&self) -> &TaskSettings {
        &self.task
    }
    /// The episode's initial-condition seed.
    pub fn seed(&self) -> i64 {
        self.seed
    }
    /// Seed of the rollout noise: derived from the suite seed and the condition only, so every
    /// policy is imagined with the same noise at one condition (common random numbers: the
    /// comparison between policies is not blurred by noise that differs between them).
    pub fn rollout_seed(&self) -> u64 {
        self.rollout_seed
    }
    /// The simulator's ground truth for this policy's episode.
    pub fn reference_success(&self) -> bool {
        self.reference_success
    }
    pub fn initial_frame(&self) -> &RgbImage {
        &self.initial_frame
    }
    /// Joint rows in URDF actuated-joint order, row 0 = the initial state.
    pub fn rows(&self) -> &[Vec<f64>] {
        &self.rows
    }

    /// The rollout request of this item: one candidate, the episode's trajectory.
    pub fn rollout_input(&self) -> RolloutsInput {
        let width = self.rows.first().map_or(0, Vec::len);
        RolloutsInput {
            initial_frame: self.initial_frame.clone(),
            instruction: self.task.instruction.clone(),
            robot: self.task.robot.clone(),
            camera: CameraInput::Spec(self.task.camera.clone()),
            candidates: vec![TrajectoryInput {
                layout: Some(Layout::UrdfJointOrder),
                row_width: width,
                values: self.rows.iter().flatten().copied().collect(),
                // The rows were executed by the simulator, so they are within the joint limits
                // up to the f32 rounding of the dataset; clamping absorbs that rounding, which
                // would otherwise reject a valid episode whose value sits on a limit.
                clamp_to_limits: true,
            }],
            seed: self.rollout_seed,
            sampling_steps: self.task.sampling_steps,
        }
    }

    /// The scoring request of this item for the predicted `video`.
    pub fn score_input(&self, video: Vec<RgbFrame>) -> ScoreInput {
        ScoreInput {
            videos: vec![video],
            instruction: self.task.instruction.clone(),
            checklist: self.task.checklist.clone(),
            lambda: self.task.lambda,
            tau_succ: self.task.tau_succ,
        }
    }
}

/// A suite with its work items: what a run executes.
#[derive(Debug, Clone)]
pub struct RunPlan {
    suite: ValidSuite,
    tasks: Vec<Arc<TaskSettings>>,
    /// Policy-major: item `policy * conditions_per_policy + condition`.
    items: Vec<ValidCondition>,
    inputs_sha256: String,
}

impl RunPlan {
    /// Reads the suite's datasets and checks every item against the robot registry.
    pub fn load(suite: ValidSuite, embodiments: &Embodiments) -> Result<Self, EngineError> {
        let robot_field = FieldPath::root("robot");
        if embodiments.registry().get(suite.robot()).is_err() {
            return Err(robot_field
                .error(format!(
                    "must name a robot of the registry {:?}, got `{}`",
                    embodiments.registry().names(),
                    suite.robot()
                ))
                .into());
        }
        let n = suite.conditions();
        let datasets = suite.datasets_per_policy();
        let mut tasks: Vec<Arc<TaskSettings>> = Vec::with_capacity(datasets);
        let mut items = Vec::with_capacity(suite.total_items());
        // Seeds of policy 0, per condition: every other policy must match them.
        let mut first_seeds: Vec<i64> = Vec::with_capacity(n * datasets);
        for (i, policy) in suite.policies().iter().enumerate() {
            for j in 0..datasets {
                let field = FieldPath::root("policies")
                    .index(i)
                    .field(policy.datasets[j].key())
                    .index(j);
                let loaded = load_dataset(&suite, embodiments, policy, i, j, &field)?;
                let task = match tasks.get(j) {
                    Some(task) => {
                        if task.name != loaded.manifest.task.name {
                            return Err(field
                                .error(format!(
                                    "holds task `{}`, but dataset {j} of policies[0] holds task \
                                     `{}`: dataset j must be the same task for every policy",
                                    loaded.manifest.task.name, task.name
                                ))
                                .into());
                        }
                        task.clone()
                    }
                    None => {
                        let task = Arc::new(task_settings(
                            &suite,
                            embodiments,
                            &loaded.manifest,
                            &field,
                        )?);
                        tasks.push(task.clone());
                        task
                    }
                };
                for (k, episode) in loaded.episodes.into_iter().enumerate() {
                    let condition = j * n + k;
                    if i == 0 {
                        first_seeds.push(episode.seed);
                    } else if first_seeds[condition] != episode.seed {
                        return Err(field
                            .error(format!(
                                "episode {k} has initial-condition seed {} but policy `{}` has \
                                 seed {} there: every policy must be evaluated on the same \
                                 initial conditions (the first `conditions` episodes of each \
                                 dataset, in the same seed order)",
                                episode.seed,
                                suite.policies()[0].name,
                                first_seeds[condition]
                            ))
                            .into());
                    }
                    let item = condition_item(&suite, i, condition, &task, episode);
                    check_rollout(embodiments, &item, &field, k)?;
                    items.push(item);
                }
            }
        }
        let inputs_sha256 = inputs_fingerprint(&tasks, &items);
        Ok(Self {
            suite,
            tasks,
            items,
            inputs_sha256,
        })
    }

    pub fn suite(&self) -> &ValidSuite {
        &self.suite
    }

    /// Task settings, one per dataset slot.
    pub fn tasks(&self) -> &[Arc<TaskSettings>] {
        &self.tasks
    }

    /// Every work item, policy-major.
    pub fn items(&self) -> &[ValidCondition] {
        &self.items
    }

    /// Lowercase hex SHA-256 of everything the items feed the models (frames, rows, seeds,
    /// ground truth, instructions, checklists, cameras): a resumed run must see the same
    /// inputs, and the suite's hash alone does not cover the episode files it points at.
    pub fn inputs_sha256(&self) -> &str {
        &self.inputs_sha256
    }
}

fn inputs_fingerprint(tasks: &[Arc<TaskSettings>], items: &[ValidCondition]) -> String {
    use sha2::{Digest, Sha256};
    let mut hasher = Sha256::new();
    let text = |hasher: &mut Sha256, t: &str| {
        hasher.update((t.len() as u64).to_le_bytes());
        hasher.update(t.as_bytes());
    };
    for task in tasks {
        // Debug formatting of f64 round-trips exactly, so equal settings hash equally.
        text(&mut hasher, &format!("{task:?}"));
    }
    for item in items {
        text(&mut hasher, &item.policy_name);
        hasher.update((item.condition as u64).to_le_bytes());
        hasher.update(item.seed.to_le_bytes());
        hasher.update(item.rollout_seed.to_le_bytes());
        hasher.update([u8::from(item.reference_success)]);
        let (w, h) = item.initial_frame.dimensions();
        hasher.update(w.to_le_bytes());
        hasher.update(h.to_le_bytes());
        hasher.update(item.initial_frame.as_raw());
        hasher.update((item.rows.len() as u64).to_le_bytes());
        for v in item.rows.iter().flatten() {
            hasher.update(v.to_bits().to_le_bytes());
        }
    }
    hex::encode(hasher.finalize())
}

struct LoadedDataset {
    manifest: DatasetManifest,
    episodes: Vec<Episode>,
}

fn load_dataset(
    suite: &ValidSuite,
    embodiments: &Embodiments,
    policy: &SuitePolicy,
    i: usize,
    j: usize,
    field: &FieldPath,
) -> Result<LoadedDataset, ValidationError> {
    let (dir, loaded, selected) = match &policy.datasets[j] {
        PolicyDataset::Episodes(dir) => {
            let manifest = read_manifest(dir).map_err(|e| field.error(e.to_string()))?;
            check_recorded_with(suite, dir, &manifest)?;
            let selected = match &policy.dataset_policy {
                Some(name) => Some(name.as_str()),
                None if manifest.policies.contains(&policy.name) => Some(policy.name.as_str()),
                None if manifest.policies.len() <= 1 => None,
                None => {
                    return Err(FieldPath::root("policies")
                        .index(i)
                        .field("dataset_policy")
                        .error(format!(
                            "{} holds episodes of the policies {:?} and none is called `{}`: \
                             set `dataset_policy` to the one to evaluate",
                            dir.display(),
                            manifest.policies,
                            policy.name
                        )));
                }
            };
            let loaded = load_selected(
                dir,
                Selection {
                    policy: selected,
                    limit: suite.conditions(),
                },
            )
            .map_err(|e| field.error(e.to_string()))?;
            (dir, loaded, selected)
        }
        // The clips `pelican lerobot import --whole-episodes` would write, read in memory: the
        // same conditions as a suite on that import (one policy, so no selection).
        PolicyDataset::LeRobot { dir, mapping, size } => {
            let loaded = lerobot::suite_episodes(
                dir,
                mapping,
                lerobot::Robots::Loaded(embodiments.registry()),
                *size,
                suite.conditions(),
            )
            .map_err(|e| field.error(e.to_string()))?;
            check_recorded_with(suite, dir, &loaded.manifest)?;
            (dir, loaded, None)
        }
    };
    if loaded.episodes.len() < suite.conditions() {
        return Err(field.error(format!(
            "`conditions` is {} but {} holds {} episodes{}",
            suite.conditions(),
            dir.display(),
            loaded.episodes.len(),
            selected.map_or(String::new(), |p| format!(" of policy `{p}`"))
        )));
    }
    Ok(LoadedDataset {
        manifest: loaded.manifest,
        episodes: loaded.episodes,
    })
}

/// The suite's `robot` and `camera` are the ones the dataset at `dir` was recorded with.
fn check_recorded_with(
    suite: &ValidSuite,
    dir: &std::path::Path,
    manifest: &DatasetManifest,
) -> Result<(), ValidationError> {
    if manifest.robot != suite.robot() {
        return Err(FieldPath::root("robot").error(format!(
            "is `{}`, but {} was recorded with `{}`",
            suite.robot(),
            dir.display(),
            manifest.robot
        )));
    }
    if let Some(camera) = suite.camera()
        && camera != manifest.camera
    {
        return Err(FieldPath::root("camera").error(format!(
            "is `{camera}`, but {} was rendered with camera `{}`",
            dir.display(),
            manifest.camera
        )));
    }
    Ok(())
}

/// Instruction and checklist (manifest, overridden by the suite's `[[tasks]]`), camera and
/// evaluator settings of one dataset slot, checked against the evaluator's limits.
fn task_settings(
    suite: &ValidSuite,
    embodiments: &Embodiments,
    manifest: &DatasetManifest,
    field: &FieldPath,
) -> Result<TaskSettings, ValidationError> {
    let override_index = suite
        .tasks()
        .iter()
        .position(|t| t.name == manifest.task.name);
    let overrides = override_index.map(|k| &suite.tasks()[k]);
    let instruction = overrides
        .and_then(|t| t.instruction.clone())
        .unwrap_or_else(|| manifest.task.instruction.clone());
    let checklist = Checklist {
        success: overrides
            .and_then(|t| t.success.clone())
            .unwrap_or_else(|| manifest.task.checklist.success.clone()),
        failure: overrides
            .and_then(|t| t.failure.clone())
            .unwrap_or_else(|| manifest.task.checklist.failure.clone()),
    };
    let camera = match &manifest.camera_spec {
        Some(value) => serde_json::from_value::<CameraSpec>(value.clone()).map_err(|e| {
            field.error(format!("manifest.json `camera_spec` is not a camera: {e}"))
        })?,
        None => {
            let name = suite.camera().unwrap_or(&manifest.camera);
            embodiments
                .registry()
                .get(suite.robot())
                .and_then(|robot| robot.camera(name).map(|c| c.spec().clone()))
                .map_err(|e| {
                    FieldPath::root("camera").error(format!(
                        "the dataset has no camera_spec and `{name}` is not a registry camera \
                         of `{}`: {e}",
                        suite.robot()
                    ))
                })?
        }
    };
    let settings = TaskSettings {
        name: manifest.task.name.clone(),
        instruction,
        checklist,
        robot: suite.robot().to_string(),
        camera,
        lambda: suite.lambda(),
        tau_succ: suite.tau_succ(),
        sampling_steps: suite.sampling_steps(),
    };
    // The evaluator's own limits (instruction and checklist sizes), on a probe video, so a
    // checklist that is too long fails now rather than at the first score.
    let probe =
        RgbFrame::new(1, 1, vec![0; 3]).map_err(|e| field.error(format!("probe frame: {e}")))?;
    ValidScoreRollouts::new(ScoreInput {
        videos: vec![vec![probe.clone(), probe]],
        instruction: settings.instruction.clone(),
        checklist: settings.checklist.clone(),
        lambda: settings.lambda,
        tau_succ: settings.tau_succ,
    })
    .map_err(|e| {
        let key = match override_index {
            Some(k) => format!("tasks[{k}]"),
            None => field.to_string(),
        };
        ValidationError::new(key, format!("task `{}`: {e}", manifest.task.name))
    })?;
    Ok(settings)
}

fn condition_item(
    suite: &ValidSuite,
    policy: usize,
    condition: usize,
    task: &Arc<TaskSettings>,
    episode: Episode,
) -> ValidCondition {
    ValidCondition {
        policy,
        policy_name: suite.policies()[policy].name.clone(),
        condition,
        task: task.clone(),
        seed: episode.seed,
        rollout_seed: rollout_seed(suite.seed(), condition as u64),
        reference_success: episode.success,
        initial_frame: episode.initial_frame,
        rows: episode.joints,
    }
}

/// Builds the item's rollout request once (registry robot, camera, frame size, trajectory
/// shape), naming the episode in the error.
fn check_rollout(
    embodiments: &Embodiments,
    item: &ValidCondition,
    field: &FieldPath,
    episode: usize,
) -> Result<(), EngineError> {
    ValidGenerateRollouts::new(embodiments, item.rollout_input()).map_err(|e| {
        if let EngineError::Invalid(v) = &e {
            EngineError::Invalid(
                field.error(format!("episode {episode} (seed {}): {v}", item.seed)),
            )
        } else {
            e
        }
    })?;
    Ok(())
}

/// SplitMix64 of the suite seed and the condition index: a well-mixed 64-bit seed per
/// condition, stable across platforms and releases.
pub fn rollout_seed(suite_seed: u64, condition: u64) -> u64 {
    let mut z = suite_seed
        .wrapping_add(condition.wrapping_mul(0x9E37_79B9_7F4A_7C15))
        .wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
