//! One module per proto service of `pelican.v1`.
//!
//! - [`embodiments`]: `Embodiments` over the robot registry (UNAVAILABLE without one).
//! - [`evaluation`]: `Evaluation` (RankPolicies works; suite runs arrive with the engine).
//! - [`evaluator`]: `Evaluator.ScoreRollouts` on the evaluator backend (UNAVAILABLE when the
//!   server was started without one).
//! - [`pending`]: `Rollouts`, `Selection`, whose backends are not part of this
//!   build yet: every RPC answers UNIMPLEMENTED naming the missing component.

pub mod embodiments;
pub mod evaluation;
pub mod evaluator;
pub mod pending;
