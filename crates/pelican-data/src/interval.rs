//! A closed interval, as the statistics compute it (Wilson, bootstrap) and the reports and the
//! API show it: one type so that an interval crosses the layers without conversions.

use serde::{Deserialize, Serialize};

/// A closed interval `[lower, upper]` (a Wilson or bootstrap interval).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// Lower end.
    pub lower: f64,
    /// Upper end.
    pub upper: f64,
}

impl Interval {
    pub fn new(lower: f64, upper: f64) -> Self {
        Self { lower, upper }
    }
}
