//! Components of the service that an RPC may need. An RPC whose component is not built or not
//! loaded answers UNIMPLEMENTED / UNAVAILABLE naming it, never with invented numbers.

use std::fmt;

/// A part of pelican that some requests need.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Component {
    /// Robot registry, kinematics and the action-video renderer.
    Embodiment,
    /// The action-conditioned video world model.
    WorldModel,
    /// The Qwen3-VL evaluator with its heads.
    Evaluator,
    /// Best-of-N action selection (needs world model and evaluator).
    Selection,
    /// Suite runs with durable storage.
    EvaluationRuns,
    /// Imagination sessions on a backbone that cannot keep its state between chunks
    /// (docs/ARCHITECTURE.md, "Imagination sessions").
    ImaginationSessions,
}

impl Component {
    pub fn name(self) -> &'static str {
        match self {
            Component::Embodiment => "embodiment (robot registry and action-video renderer)",
            Component::WorldModel => "world model backend",
            Component::Evaluator => "evaluator backend",
            Component::Selection => "Best-of-N selection engine",
            Component::EvaluationRuns => "evaluation-run engine and run store",
            Component::ImaginationSessions => {
                "an imagination session on this world-model backbone (sessions run on the \
                 pixel-space backbone `pixel_unet`, the embedded default, and on the latent DiT)"
            }
        }
    }
}

impl fmt::Display for Component {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}
