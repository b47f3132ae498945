//! One module per proto service of `pelican.v1`.
//!
//! - [`embodiments`]: `Embodiments` over the robot registry (UNAVAILABLE without one).
//! - [`evaluation`]: `Evaluation`: RankPolicies, and evaluation runs on the server's backends.
//! - [`evaluator`]: `Evaluator.ScoreRollouts` on the evaluator backend (UNAVAILABLE when the
//!   server was started without one).
//! - [`forwarded`]: `Selection` and `Rollouts` sent to workers (`pelican serve --workers`).
//! - [`imagination`]: `Imagination.Session`, closed-loop imagination sessions on the world
//!   model (scores with the evaluator when loaded; UNAVAILABLE without `--world-model DIR` or
//!   `--robots DIR`).
//! - [`rollouts`]: `Rollouts.GenerateRollouts` on the world-model backend, streaming each
//!   candidate as it finishes (UNAVAILABLE without `--world-model DIR` or `--robots DIR`).
//! - [`selection`]: `Selection.SelectAction`, Best-of-N over both model backends (UNAVAILABLE
//!   unless the server has a world model and an evaluator).

pub mod embodiments;
pub mod evaluation;
pub mod evaluator;
pub mod forwarded;
pub mod imagination;
pub mod rollouts;
pub mod selection;
