//! The episode dataset, format `pelican-sim/episodes-v1`: the contract between the simulator
//! that generates episodes, the trainers that learn from them, the engine's evaluation runs
//! that start from their initial frames and the CLI's tools (docs/ARCHITECTURE.md,
//! "Contracts"). This crate is the only place the format string is written; every reader and
//! writer goes through [`read_manifest`], [`DatasetWriter`], [`EpisodeDataset::load`] or
//! [`load_selected`].
//!
//! Module map:
//! - [`manifest`]: `manifest.json` ([`Manifest`]), read with its format checked.
//! - [`packed`]: the packed safetensors file read by byte ranges.
//! - [`writer`]: [`DatasetWriter`], episode by episode straight to the file's offsets.
//! - [`reader`]: [`EpisodeDataset`] (every tensor) and [`load_selected`] (initial frames,
//!   joints and labels of chosen episodes only).
//!
//! # Format
//!
//! A dataset folder `DIR` holds:
//!
//! - `DIR/manifest.json`:
//!   ```text
//!   {
//!     "format": "pelican-sim/episodes-v1",
//!     "task": {"name": "pick_place", "instruction": "put the red cube on the plate",
//!              "checklist": {"success": ["..."], "failure": ["..."]}},
//!     "robot": "franka_panda", "camera": "tabletop",
//!     "camera_spec": { ...the CameraSpec used for rendering (fx, fy, cx, cy, width, height, T_cam)... },
//!     "width": 64, "height": 64, "frames": 17, "fps": 4.0,
//!     "split": "train", "seeds": [start, end),
//!     "policies": ["ckpt_1", ..., "candidate_sampler", ...],   // names indexed by `policy`
//!     "episodes": N, "successes": k, "generator": "pelican-sim <version>"
//!   }
//!   ```
//! - `DIR/episodes.safetensors` (packed, for training; row i = episode i):
//!   - `rgb`          u8  `[N, F, H, W, 3]`: simulator frames, frame 0 = initial state
//!     (the conditioning frame);
//!   - `action_video` u8  `[N, F, H, W, 3]`: skeleton action video of the commanded
//!     trajectory, same camera, same size (`pelican_embodiment::render_action_video`);
//!   - `unified`      f32 `[N, F, 28]`: commanded actions in the unified 28-d layout
//!     (frame 0 = initial state);
//!   - `joints`       f32 `[N, F, J]`: the same in the robot's URDF actuated-joint order;
//!   - `success`      u8  `[N]`: task checker at the last frame (0/1);
//!   - `progress`     u8  `[N]`: five-level progress 0..=4 (4 = success);
//!   - `valid`        u8  `[N]`: 1 for every simulator episode (physically valid by
//!     construction);
//!   - `policy`       u32 `[N]`: index into `manifest.policies`;
//!   - `seed`         i64 `[N]`: the episode's initial-condition seed.
//! - `DIR/episodes/000000/` ...: one folder per episode for people: `rgb.png` (the F frames
//!   side by side, W*F x H), `action_video.png` (same layout), `episode.json` (`seed`,
//!   `policy` (the name), `success`, `progress`, `valid`, `joints` rows, `unified` rows).
//!
//! F = 17 frames (frame 0 + 16 control steps), default 64x64. The simulator's seed ranges are
//! disjoint per split: train [0, 1_000_000), validation [1_000_000, 2_000_000), test
//! [2_000_000, 3_000_000).
//!
//! Details the contract leaves open, as this implementation settles them:
//! - `episodes.safetensors` is a standard safetensors file (8-byte little-endian header
//!   length, JSON header padded with spaces to a multiple of 8, then the data). Tensors are
//!   stored in the order `seed`, `joints`, `policy`, `unified`, `action_video`, `progress`,
//!   `rgb`, `success`, `valid` (descending alignment, as the safetensors crate orders them);
//!   readers look tensors up by name. The header's `__metadata__` is
//!   `{"format": "pelican-sim/episodes-v1"}`.
//! - All multi-byte values are little-endian; `unified` and `joints` are the applied commands
//!   (clamped to the URDF limits) as f32; the gripper slot of `unified` is the normalised
//!   opening (0 closed, 1 open), the gripper joint of `joints` is the finger joint value (m).
//! - Episode `i` has seed `seeds[0] + i` and was rolled out by policy
//!   `policies[policy[i]]`; with `--policy all` the simulator's policies take turns
//!   (`i % len(policies)`).
//! - `manifest.json` is written last: a folder without it is an interrupted run.
//! - Readers ignore manifest keys they do not know (a derived dataset, such as imagined
//!   rollouts, adds a `source` block) and keep them in [`Manifest::extra`].

pub mod manifest;
pub mod packed;
pub mod reader;
pub mod writer;

pub use manifest::{Manifest, ManifestTask, read_manifest, write_manifest};
pub use reader::{EpisodeDataset, SelectedEpisode, SelectedEpisodes, Selection, load_selected};
pub use writer::{DatasetWriter, EpisodeRecord};

/// Format tag in the manifest and the safetensors metadata.
pub const FORMAT: &str = "pelican-sim/episodes-v1";
/// Name of the manifest inside a dataset folder.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Name of the packed tensor file inside a dataset folder.
pub const TENSORS_FILE: &str = "episodes.safetensors";
/// Folder of the per-episode folders for people.
pub const EPISODES_DIR: &str = "episodes";
/// Width of a `unified` row: the 28-d unified action layout of `pelican-embodiment`
/// (restated here because this crate sits below it; `pelican-sim` checks the two agree).
pub const UNIFIED_DIM: usize = 28;
