//! Seed splits. Every episode's initial conditions come from one `u64` seed; the three splits
//! own disjoint seed ranges so that no test initial state is ever seen in training:
//! train [0, 1_000_000), validation [1_000_000, 2_000_000), test [2_000_000, 3_000_000).

use std::ops::Range;

use crate::error::{Result, invalid};

/// Number of seeds per split.
pub const SPLIT_SIZE: u64 = 1_000_000;

/// A data split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Seeds [0, 1_000_000).
    Train,
    /// Seeds [1_000_000, 2_000_000).
    Validation,
    /// Seeds [2_000_000, 3_000_000).
    Test,
}

impl Split {
    /// All splits.
    pub const ALL: [Split; 3] = [Split::Train, Split::Validation, Split::Test];

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Validation => "validation",
            Split::Test => "test",
        }
    }

    /// Parses `train`, `validation` (or `val`) and `test`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "train" => Ok(Split::Train),
            "validation" | "val" => Ok(Split::Validation),
            "test" => Ok(Split::Test),
            other => Err(invalid(
                "split",
                format!("expected train, validation or test, got {other:?}"),
            )),
        }
    }

    /// The split's seed range.
    pub fn range(self) -> Range<u64> {
        let start = match self {
            Split::Train => 0,
            Split::Validation => SPLIT_SIZE,
            Split::Test => 2 * SPLIT_SIZE,
        };
        start..start + SPLIT_SIZE
    }

    /// Seed of episode `index` of the split (index < 1_000_000).
    pub fn seed(self, index: u64) -> Result<u64> {
        if index >= SPLIT_SIZE {
            return Err(invalid(
                "index",
                format!("must be < {SPLIT_SIZE} within a split, got {index}"),
            ));
        }
        Ok(self.range().start + index)
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
