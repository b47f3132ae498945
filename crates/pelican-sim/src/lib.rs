//! pelican-sim: the built-in reference tabletop world (docs/ARCHITECTURE.md, "Crates").
//!
//! Ground truth for the demo suites: tasks with seeded initial conditions, a kinematic robot
//! with kinematic grasping, a ray-cast renderer through the registry's `tabletop` camera, task
//! checkers with five-level progress, scripted policies (five checkpoints of graded quality, a
//! stochastic candidate sampler for Best-of-N and an oracle), episode execution and the
//! episode datasets (the format is owned and documented by `pelican_data::episodes`)
//! that the world model and the evaluator train on.
//!
//! Module map:
//! - [`error`]: the crate's one error enum.
//! - [`scene`]: table, cubes, plate, support queries and settling.
//! - [`state`]: [`SimState`] (joints, scene, grippers, milestones) and the effector specs.
//! - [`grasp`]: applying a joint row: attach / carry / release rules and their tolerances.
//! - [`render`]: [`Renderer`], the per-pixel ray caster, and camera rescaling.
//! - [`tasks`]: [`Task`], [`TaskKind`], checklists, initial conditions, checkers ([`Outcome`]).
//! - [`split`]: [`Split`], the disjoint train / validation / test seed ranges.
//! - [`policy`]: scripted IK policies, [`PolicyParams`], [`checkpoints`],
//!   [`CandidateSampler`] and [`oracle`].
//! - [`episode`]: [`execute`] (any chunk from any state) and [`run_episode`] ([`Episode`]).
//! - [`targeted`]: pick-and-place in two chunks aimed at a grasp and a place point (what a
//!   learned closed-loop policy commands).
//! - [`dataset`]: [`generate`], episodes rolled out and written through `pelican-data`.
//!
//! Typical use (what `pelican demo` does to act as the robot for a chosen chunk):
//! `let task = Task::bundled(TaskKind::parse("pick_place")?)?;`
//! `let state = task.initial_state(Split::Test.seed(0)?)?;`
//! `let outcome = execute(&task, &state, &chunk)?.outcome;`

pub mod dataset;
pub mod episode;
pub mod error;
pub mod grasp;
pub mod policy;
pub mod render;
pub mod scene;
pub mod split;
pub mod state;
pub mod targeted;
pub mod tasks;

pub use dataset::{DatasetWriter, EpisodeDataset, GenerateOptions, Manifest, generate};
pub use episode::{Episode, Execution, execute, execute_unified, run_episode};
pub use error::{Result, SimError};
pub use policy::{CandidateSampler, NamedPolicy, PolicyParams, all_policies, checkpoints, oracle};
pub use render::Renderer;
pub use split::Split;
pub use state::SimState;
pub use tasks::{Checklist, FRAMES, Outcome, Task, TaskKind};
