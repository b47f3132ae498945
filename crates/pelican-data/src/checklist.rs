//! A task's success criteria and failure modes: written by the simulator into every dataset
//! manifest, shown to the evaluator in its prompt, and read from `--checklist` files.

use serde::{Deserialize, Serialize};

/// Success criteria and failure modes of a task. Both lists may be empty (an evaluator prompt
/// without a checklist); a `--checklist` file spells them `success_criteria` / `failure_modes`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Checklist {
    /// What a successful episode shows.
    #[serde(default, alias = "success_criteria")]
    pub success: Vec<String>,
    /// What failed episodes typically show.
    #[serde(default, alias = "failure_modes")]
    pub failure: Vec<String>,
}
