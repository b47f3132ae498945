//! Fixture loading and tolerance bookkeeping shared by the parity tests.
//!
//! Fixtures are written by `tools/fixtures/stats/gen_stats_fixtures.py` from scipy,
//! scikit-learn, statsmodels, scikit-image and a port of SimplerEnv's MMRV.

#![allow(dead_code)]

use std::path::PathBuf;

use serde::de::DeserializeOwned;

/// Absolute tolerance on statistics.
pub const STATISTIC_TOLERANCE: f64 = 1e-9;
/// Absolute tolerance on p-values.
pub const P_VALUE_TOLERANCE: f64 = 1e-6;

#[derive(serde::Deserialize)]
struct FixtureFile<T> {
    cases: Vec<T>,
}

/// Loads the `cases` array of `tests/fixtures/<name>`.
pub fn load_cases<T: DeserializeOwned>(name: &str) -> Vec<T> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let file: FixtureFile<T> =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("parse {}: {e}", path.display()));
    assert!(!file.cases.is_empty(), "{} has no cases", path.display());
    file.cases
}

/// Tracks the largest absolute error seen for one quantity and asserts each comparison.
pub struct ErrorTracker {
    label: &'static str,
    tolerance: f64,
    max_error: f64,
    worst_case: String,
    max_relative_error: f64,
    comparisons: usize,
}

impl ErrorTracker {
    pub fn new(label: &'static str, tolerance: f64) -> Self {
        Self {
            label,
            tolerance,
            max_error: 0.0,
            worst_case: String::new(),
            max_relative_error: 0.0,
            comparisons: 0,
        }
    }

    /// Asserts `|actual - expected| <= tolerance` (both infinite and equal also passes).
    pub fn check(&mut self, case: &str, actual: f64, expected: f64) {
        self.comparisons += 1;
        if actual == expected {
            return;
        }
        let error = (actual - expected).abs();
        assert!(
            error <= self.tolerance,
            "{case}: {} = {actual:e}, expected {expected:e} (error {error:e} > {:e})",
            self.label,
            self.tolerance
        );
        if error > self.max_error {
            self.max_error = error;
            self.worst_case = case.to_string();
        }
        if expected != 0.0 {
            self.max_relative_error = self.max_relative_error.max(error / expected.abs());
        }
    }

    /// Asserts both are `None` or both are within tolerance.
    pub fn check_option(&mut self, case: &str, actual: Option<f64>, expected: Option<f64>) {
        match (actual, expected) {
            (Some(a), Some(e)) => self.check(case, a, e),
            (None, None) => self.comparisons += 1,
            (a, e) => panic!("{case}: {} = {a:?}, expected {e:?}", self.label),
        }
    }

    /// Prints the figure (visible with `--nocapture`) and checks something was compared.
    pub fn report(&self) {
        assert!(self.comparisons > 0, "{}: nothing compared", self.label);
        println!(
            "{:<20} comparisons {:>4}  max abs error {:.3e} ({})  max rel error {:.3e}",
            self.label, self.comparisons, self.max_error, self.worst_case, self.max_relative_error
        );
    }
}
