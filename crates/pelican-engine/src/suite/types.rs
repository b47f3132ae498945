//! The checked parts of a suite: policies, task overrides and CI gates.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// A task override: replaces a dataset manifest's instruction and checklist.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskOverride {
    pub name: String,
    pub instruction: Option<String>,
    pub success: Option<Vec<String>>,
    pub failure: Option<Vec<String>>,
}

/// Where a policy's episodes of one task come from.
#[derive(Debug, Clone, PartialEq)]
pub enum PolicyDataset {
    /// An episodes-v1 folder (`episodes`).
    Episodes(PathBuf),
    /// A LeRobot dataset and its mapping file (`lerobot`), read as
    /// `pelican lerobot import --whole-episodes` would import it.
    LeRobot {
        dir: PathBuf,
        mapping: PathBuf,
        /// Frame size (width, height).
        size: (u32, u32),
    },
}

impl PolicyDataset {
    /// The suite key the dataset was given under (`episodes` or `lerobot`).
    pub fn key(&self) -> &'static str {
        match self {
            PolicyDataset::Episodes(_) => "episodes",
            PolicyDataset::LeRobot { .. } => "lerobot",
        }
    }

    /// The dataset folder.
    pub fn dir(&self) -> &std::path::Path {
        match self {
            PolicyDataset::Episodes(dir) | PolicyDataset::LeRobot { dir, .. } => dir,
        }
    }
}

/// One policy of a suite.
#[derive(Debug, Clone, PartialEq)]
pub struct SuitePolicy {
    pub name: String,
    /// Datasets, resolved against the suite folder; dataset j holds task j.
    pub datasets: Vec<PolicyDataset>,
    /// The manifest policy name whose episodes to take; `None`: the policy's own name when the
    /// manifest lists it, else every episode.
    pub dataset_policy: Option<String>,
    pub reference_success_rate: Option<f64>,
}

impl SuitePolicy {
    /// The dataset folders, in task order, whatever their kind.
    pub fn dirs(&self) -> Vec<PathBuf> {
        self.datasets
            .iter()
            .map(|d| d.dir().to_path_buf())
            .collect()
    }
}

/// Ranking metric of a [`Gate::MinRankAgreement`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RankMetric {
    Pearson,
    Spearman,
    Kendall,
}

impl RankMetric {
    pub fn name(self) -> &'static str {
        match self {
            RankMetric::Pearson => "pearson",
            RankMetric::Spearman => "spearman",
            RankMetric::Kendall => "kendall",
        }
    }
}

/// A CI gate, evaluated when a run has finished every item.
#[derive(Debug, Clone, PartialEq)]
pub enum Gate {
    /// Fails when the candidate's estimated success is lower than the baseline's with
    /// `confidence`, by a one-sided exact McNemar test over the shared conditions (see
    /// `runs::gates`).
    NoRegression {
        candidate: usize,
        baseline: usize,
        confidence: f64,
    },
    /// Fails when the metric is below `min` or undefined.
    MinRankAgreement { metric: RankMetric, min: f64 },
    /// Fails when MMRV is above `max`.
    MaxMmrv { max: f64 },
    /// Fails when the policy's estimated success rate is below `min`.
    MinSuccess { policy: usize, min: f64 },
}

impl Gate {
    pub fn kind(&self) -> &'static str {
        match self {
            Gate::NoRegression { .. } => "no_regression",
            Gate::MinRankAgreement { .. } => "min_rank_agreement",
            Gate::MaxMmrv { .. } => "max_mmrv",
            Gate::MinSuccess { .. } => "min_success",
        }
    }
}

/// A named gate.
#[derive(Debug, Clone, PartialEq)]
pub struct SuiteGate {
    pub name: String,
    pub gate: Gate,
}
