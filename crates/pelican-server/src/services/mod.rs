//! One module per proto service of `pelican.v1`.
//!
//! - [`evaluation`]: `Evaluation` (RankPolicies works; suite runs arrive with the engine).
//! - [`pending`]: `Embodiments`, `Rollouts`, `Evaluator`, `Selection`, whose backends are not
//!   part of this build yet: every RPC answers UNIMPLEMENTED naming the missing component.

pub mod evaluation;
pub mod pending;
