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
//! [pairwise]                        # optional: the Bradley-Terry ranking's judgements
//! tie_margin = 0.05                 # [0, 1]; |q_i - q_j| <= margin is a tie (default 0.05)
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
//! [[policies]]                      # or a LeRobot dataset instead of `episodes` (one of the two)
//! name = "ckpt_5"
//! lerobot = { dir = "data/ckpt_5_lerobot", mapping = "data/franka.toml" }   # or a list
//! # size = [64, 64]                 # optional in the table: frame width, height (default 64x64)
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
//! A `lerobot` dataset is read through its mapping file (docs/lerobot.md) as `pelican lerobot
//! import --whole-episodes` would import it: each episode is a condition (its first frame, the
//! instruction, the recorded trajectory over the whole episode), its success label the default
//! reference; nothing is written. `dataset_policy` does not apply to it (one policy per
//! dataset).
//!
//! Relative `episodes`, `lerobot.dir` and `lerobot.mapping` paths resolve against the folder of
//! the suite file, and a file may also name absolute paths. A suite sent inline to the server (`suite_toml`) may only name paths
//! relative to the server's suite root, without `..`, that stay inside it ([`inline`]). Every
//! gate may also set `name`.
//!
//! Module map:
//! - `file`: the file as written (serde, unchecked), whose field order is the canonical order.
//! - `types`: the checked parts of a suite: policies, task overrides, gates.
//! - `valid`: [`ValidSuite`], parsing, canonical text and identity.
//! - `checks`: the per-section checks, each error naming its TOML key and limit.
//! - [`inline`]: the path rule of suites a client sends, [`ValidSuite::parse_inline`].
//!
//! Identity: the suite's SHA-256 is taken over its *canonical text*, the parsed suite written
//! back as TOML with a fixed key order and number format, so comments, whitespace and key order
//! do not change it while any value (including a path as written) does.

use std::path::{Path, PathBuf};

use pelican_stats::BootstrapConfig;
use sha2::{Digest, Sha256};

use crate::validation::{FieldPath, ValidationError, check_count, check_in_range};

mod checks;
mod file;
pub mod inline;
#[cfg(test)]
mod tests;
mod types;
mod valid;

pub use checks::check_identifier;
pub use inline::OUTSIDE_ROOT;
pub use types::{Gate, PolicyDataset, RankMetric, SuiteGate, SuitePolicy, TaskOverride};
pub use valid::ValidSuite;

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
/// Frame size of a `lerobot` dataset without `size` (the import's `--lerobot-size` default).
pub const DEFAULT_LEROBOT_SIZE: (u32, u32) = (64, 64);
/// Smallest and largest side of a `lerobot` frame size (both even).
pub const LEROBOT_SIZE_RANGE: (u64, u64) = (8, 1024);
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
