//! Evaluation runs (report Sec. 4.6): a suite's policies imagined on shared initial conditions,
//! judged by the evaluator, stored item by item, summarised into the ranking table and checked
//! against the suite's gates.
//!
//! Module map:
//! - `fixtures` (tests only): hand-written episode datasets; the format and its readers are
//!   `pelican_data::episodes`.
//! - [`plan`]: suite -> [`plan::RunPlan`] of checked [`plan::ValidCondition`] work items
//!   (matched-action protocol: condition c is the same initial condition for every policy).
//! - [`judge`]: [`judge::ConditionJudge`], what a run needs per item, and [`judge::ModelJudge`]
//!   on the world model and the evaluator.
//! - [`runner`]: executes pending items with bounded concurrency, storing each as it finishes;
//!   cancellation and deadlines.
//! - [`summary`]: per-policy estimates with Wilson intervals, the ranking table (reusing
//!   [`crate::ranking`]), unresolved neighbours and gates, from stored results.
//! - [`pairwise`]: the Bradley-Terry ranking from pairwise judgements on q, beside the
//!   success-rate ranking, with Kendall's tau-b between the two.
//! - [`gates`]: CI gate verdicts (no_regression by an exact McNemar test).
//! - [`manager`]: [`manager::RunManager`], start / get / watch / cancel for the server and the
//!   CLI; on a shared store it queues runs and reads them back, keeping no state of its own.
//! - [`worker`]: the claim loop of `pelican worker` on a shared store (leases, heartbeats,
//!   fenced results, finalisation, drain).
//! - [`report`]: a run as a `pelican_report::Report` and manifest.
//! - `source`: where a run's suite comes from ([`SuiteSource`]) and the path rule each source
//!   follows; `ids`: run ids.

#[cfg(test)]
mod fixtures;
pub mod gates;
mod ids;
pub mod judge;
pub mod manager;
pub mod pairwise;
#[cfg(test)]
mod pairwise_tests;
pub mod plan;
pub mod report;
pub mod runner;
mod source;
pub mod summary;
#[cfg(test)]
mod tests;
pub mod worker;

pub use judge::{ConditionJudge, JudgedOutcome, ModelJudge};
pub use manager::{RunBackends, RunManager, RunManagerConfig, SuiteSource};
pub use plan::{RunPlan, TaskSettings, ValidCondition};
pub use summary::{RunStatistics, RunSummary, Tally};
