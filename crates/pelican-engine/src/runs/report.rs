//! A run's report (`pelican eval`, `pelican report`): per-policy estimates against references
//! with Wilson intervals, the ranking metrics with p-values and bootstrap intervals, per-task
//! numbers, gates, the suite and the models, as a `pelican_report::Report` whose `data` is the
//! [`RunSummary`] itself (so `report.json` is what CI scripts read).

use pelican_report::format::{self, UNDEFINED};
use pelican_report::{
    Bar, BarChart, BarGroup, Figure, Interval, Manifest, ModelEntry, Report, ScatterPlot,
    ScatterPoint, Section, SuiteEntry, Table,
};

use crate::runs::pairwise::PairwiseOutcome;
use crate::runs::summary::{ReferenceSource, RunStatistics, RunSummary};
use crate::suite::{PolicyDataset, ValidSuite};

fn interval(i: Option<pelican_stats::Interval>) -> Option<Interval> {
    i.map(|i| Interval::new(i.lower, i.upper))
}

/// The report and manifest of a run; `suite` (absent when only the server's summary is known)
/// adds the suite's settings.
pub fn run_report(summary: &RunSummary, suite: Option<&ValidSuite>) -> (Report, Manifest) {
    let stats = &summary.statistics;
    let level = format!("{:.0}%", stats.confidence * 100.0);
    let mut report = Report::new(format!(
        "Evaluation run {} — suite {}",
        summary.run_id, summary.suite_name
    ));
    report.subtitle = Some(format!(
        "{} · {}/{} items · suite sha256 {} · created {}",
        summary.state.as_str(),
        stats.completed,
        stats.total,
        short(&summary.suite_sha256),
        format::utc_timestamp(summary.created)
    ));
    report.data = serde_json::to_value(summary).unwrap_or(serde_json::Value::Null);

    // Summary.
    let mut overview = Section::new("Summary");
    let gates_line = if stats.gates.is_empty() {
        if stats.complete {
            "No gates are defined.".to_string()
        } else {
            "Gates are evaluated when every item has finished.".to_string()
        }
    } else {
        let passed = stats.gates.iter().filter(|g| g.passed).count();
        format!(
            "Gates: {passed} of {} passed{}.",
            stats.gates.len(),
            if stats.gates_passed() {
                ""
            } else {
                " — the run FAILS its gates"
            }
        )
    };
    overview = overview.text(format!(
        "State {}; {} of {} (policy, condition) items finished. {gates_line}",
        summary.state.as_str(),
        stats.completed,
        stats.total
    ));
    if let Some(error) = &summary.error {
        overview = overview.text(format!("Error: {error}"));
    }
    overview = overview.text(format!(
        "Estimated success of a policy is the mean of the evaluator's decisions \
         z = 1[q >= tau_succ] over its imagined rollouts (tau_succ = {}, lambda = {}); \
         intervals are Wilson score intervals at {level}.",
        format::opt3(stats.tau_succ),
        format::opt3(stats.lambda)
    ));
    report = report.with_section(overview);

    // Per policy.
    let mut table = Table::new([
        "policy",
        "conditions",
        "estimated",
        &format!("Wilson {level}"),
        "reference",
        "reference from",
        "est. rank",
        "ref. rank",
        "mean q",
        "mean p",
        "mean u",
    ])
    .left(&[5])
    .with_caption("Estimated vs reference success per policy");
    let mut points = Vec::new();
    for p in &stats.policies {
        table.push_row([
            p.name.clone(),
            p.conditions.to_string(),
            format::opt3(p.estimated_success_rate),
            format::interval(interval(p.estimated_wilson)),
            format::opt3(p.reference_success_rate),
            match p.reference_source {
                ReferenceSource::Suite => "suite".to_string(),
                ReferenceSource::Episodes => "ground truth".to_string(),
            },
            p.estimated_rank
                .map_or(UNDEFINED.to_string(), |r| format!("{r}")),
            p.reference_rank
                .map_or(UNDEFINED.to_string(), |r| format!("{r}")),
            format::opt3(p.mean_q),
            format::opt3(p.mean_p),
            format::opt3(p.mean_u),
        ]);
        if let (Some(est), Some(reference)) = (p.estimated_success_rate, p.reference_success_rate) {
            points.push(ScatterPoint {
                label: p.name.clone(),
                x: reference,
                y: est,
                x_interval: None,
                y_interval: interval(p.estimated_wilson),
            });
        }
    }
    let mut policies = Section::new("Policies").table(table);
    if !points.is_empty() {
        policies = policies.figure(Figure::Scatter(ScatterPlot {
            title: "Estimated vs reference success".into(),
            x_label: "reference success rate".into(),
            y_label: "estimated success rate".into(),
            x_range: (0.0, 1.0),
            y_range: (0.0, 1.0),
            diagonal: true,
            points,
        }));
    }
    report = report.with_section(policies);

    // Ranking.
    let mut ranking = Section::new("Ranking agreement");
    match &stats.ranking {
        Some(r) => {
            let m = &r.metrics;
            let ci = |mi: Option<pelican_stats::MetricInterval>| {
                mi.map_or((UNDEFINED.to_string(), UNDEFINED.to_string()), |mi| {
                    (
                        format::interval(interval(mi.interval)),
                        mi.defined_resamples.to_string(),
                    )
                })
            };
            let ints = r.intervals.as_ref();
            let mut t = Table::new([
                "metric",
                "value",
                "p-value",
                &format!("bootstrap {level}"),
                "defined resamples",
            ])
            .with_caption("Estimated vs reference across policies");
            for (name, corr, mi) in [
                ("Pearson r", m.pearson, ints.map(|i| i.pearson)),
                ("Spearman rho", m.spearman, ints.map(|i| i.spearman)),
                ("Kendall tau-b", m.kendall, ints.map(|i| i.kendall)),
            ] {
                let (ci, n) = ci(mi);
                t.push_row([
                    name.to_string(),
                    corr.map_or(UNDEFINED.to_string(), |c| format!("{:.4}", c.value)),
                    corr.map_or(UNDEFINED.to_string(), |c| format::p_value(c.p_value)),
                    ci,
                    n,
                ]);
            }
            let (mmrv_ci, mmrv_n) = ci(ints.map(|i| i.mmrv));
            t.push_row([
                "MMRV".to_string(),
                format!("{:.4}", m.mmrv),
                UNDEFINED.to_string(),
                mmrv_ci,
                mmrv_n,
            ]);
            let (mae_ci, mae_n) = ci(ints.map(|i| i.mae_pp));
            t.push_row([
                "MAE (pp)".to_string(),
                format::pp(m.mae_pp),
                UNDEFINED.to_string(),
                mae_ci,
                mae_n,
            ]);
            ranking = ranking.table(t);
            ranking = ranking.text(match &r.bootstrap {
                Some(b) => format!(
                    "Paired bootstrap over conditions: {} resamples, seed {}; undefined \
                     correlations (a constant side) are shown as {UNDEFINED}, never as 0.",
                    b.resamples, b.seed
                ),
                None => {
                    "Bootstrap intervals are computed once every item has finished.".to_string()
                }
            });
        }
        None => {
            ranking = ranking
                .text("Ranking metrics need at least two policies with finished conditions.");
        }
    }
    ranking = ranking.text(if stats.ranking_unresolved {
        let pairs: Vec<String> = stats
            .unresolved_pairs
            .iter()
            .map(|p| format!("{} / {}", p.higher, p.lower))
            .collect();
        format!(
            "Ranking unresolved: the {level} Wilson intervals of neighbouring policies overlap \
             for {}; more conditions are needed to order them.",
            pairs.join(", ")
        )
    } else {
        format!("Ranking resolved: no neighbouring {level} Wilson intervals overlap.")
    });
    report = report.with_section(ranking);
    report = report.with_section(pairwise_section(stats));

    // Per task.
    if stats.tasks.iter().any(|t| !t.is_empty())
        && stats.policies.iter().any(|p| !p.tasks.is_empty())
    {
        let mut section = Section::new("Per task");
        let mut t = Table::new([
            "policy",
            "task",
            "conditions",
            "estimated",
            "Wilson",
            "ground truth",
        ])
        .left(&[1]);
        for p in &stats.policies {
            for task in &p.tasks {
                t.push_row([
                    p.name.clone(),
                    task.task.clone(),
                    task.conditions.to_string(),
                    format::opt3(task.estimated_success_rate),
                    format::interval(interval(task.estimated_wilson)),
                    format::opt3(task.reference_success_rate),
                ]);
            }
        }
        section = section.table(t);
        for (j, name) in stats.tasks.iter().enumerate() {
            let groups = stats
                .policies
                .iter()
                .map(|p| {
                    let task = p.tasks.get(j);
                    BarGroup {
                        label: p.name.clone(),
                        bars: vec![
                            task.and_then(|t| t.estimated_success_rate).map(|v| Bar {
                                value: v,
                                interval: interval(task.and_then(|t| t.estimated_wilson)),
                            }),
                            task.and_then(|t| t.reference_success_rate).map(|v| Bar {
                                value: v,
                                interval: None,
                            }),
                        ],
                    }
                })
                .collect();
            section = section.figure(Figure::Bars(BarChart {
                title: format!("Task {}", if name.is_empty() { "?" } else { name }),
                y_label: "success rate".into(),
                y_range: (0.0, 1.0),
                series: vec!["estimated".into(), "ground truth".into()],
                groups,
            }));
        }
        report = report.with_section(section);
    }

    // Gates.
    let mut gates = Section::new("Gates");
    if stats.gates.is_empty() {
        gates = gates.text(if stats.complete {
            "No gates are defined."
        } else {
            "Gates are evaluated when every item has finished."
        });
    } else {
        let mut t = Table::new(["gate", "kind", "result", "detail"]).left(&[1, 2, 3]);
        for g in &stats.gates {
            t.push_row([
                g.name.clone(),
                g.kind.clone(),
                if g.passed { "pass" } else { "FAIL" }.to_string(),
                g.detail.clone(),
            ]);
        }
        gates = gates.table(t);
    }
    report = report.with_section(gates);

    // Suite and models.
    let mut setup = Section::new("Suite and models");
    if let Some(suite) = suite {
        if let Some(d) = suite.description() {
            setup = setup.text(d.to_string());
        }
        let b = suite.bootstrap();
        setup = setup.table(
            Table::new(["setting", "value"])
                .left(&[1])
                .row(["suite", suite.name()])
                .row(["sha256", suite.sha256()])
                .row(["robot", suite.robot()])
                .row(["conditions per dataset", &suite.conditions().to_string()])
                .row([
                    "datasets per policy",
                    &suite.datasets_per_policy().to_string(),
                ])
                .row(["seed", &suite.seed().to_string()])
                .row(["sampling steps", &suite.sampling_steps().to_string()])
                .row([
                    "bootstrap",
                    &format!("{} resamples, seed {}", b.resamples, b.seed),
                ])
                .row(["pairwise tie margin", &suite.tie_margin().to_string()]),
        );
        let mut datasets = Table::new(["policy", "episodes"]).left(&[1]);
        for p in suite.policies() {
            let dirs: Vec<String> = p
                .datasets
                .iter()
                .map(|d| match d {
                    PolicyDataset::Episodes(dir) => dir.display().to_string(),
                    PolicyDataset::LeRobot { dir, mapping, .. } => {
                        format!("{} (LeRobot, mapping {})", dir.display(), mapping.display())
                    }
                })
                .collect();
            datasets.push_row([p.name.clone(), dirs.join(", ")]);
        }
        setup = setup.table(datasets);
    }
    let mut models = Table::new(["component", "name", "sha256"]).left(&[1, 2]);
    for m in &summary.models {
        models.push_row([m.component.clone(), m.name.clone(), m.sha256.clone()]);
    }
    report = report.with_section(setup.table(models));

    // Manifest.
    let mut manifest = Manifest::now();
    manifest.run_id = Some(summary.run_id.clone());
    manifest.suite = Some(SuiteEntry {
        name: summary.suite_name.clone(),
        sha256: summary.suite_sha256.clone(),
    });
    manifest.models = summary
        .models
        .iter()
        .map(|m| ModelEntry {
            component: m.component.clone(),
            name: m.name.clone(),
            sha256: m.sha256.clone(),
            folders: Vec::new(),
            files: Vec::new(),
        })
        .collect();
    let settings = &mut manifest.settings;
    settings.insert("state".into(), summary.state.as_str().into());
    if !summary.inputs_sha256.is_empty() {
        settings.insert("inputs_sha256".into(), summary.inputs_sha256.clone().into());
    }
    settings.insert("completed".into(), stats.completed.into());
    settings.insert("total".into(), stats.total.into());
    settings.insert("confidence".into(), stats.confidence.into());
    if let Some(l) = stats.lambda {
        settings.insert("lambda".into(), l.into());
    }
    if let Some(t) = stats.tau_succ {
        settings.insert("tau_succ".into(), t.into());
    }
    if let Some(suite) = suite {
        manifest.seeds.insert("suite".into(), suite.seed());
        manifest
            .seeds
            .insert("bootstrap".into(), suite.bootstrap().seed);
        settings.insert("conditions".into(), suite.conditions().into());
        settings.insert("resamples".into(), suite.bootstrap().resamples.into());
        settings.insert("sampling_steps".into(), suite.sampling_steps().into());
        settings.insert("tie_margin".into(), suite.tie_margin().into());
    }
    (report, manifest)
}

/// Title of the pairwise section (docs/ARCHITECTURE.md, "Reward, GRPO and Bradley-Terry").
pub const PAIRWISE_SECTION: &str = "Pairwise (Bradley-Terry) ranking";

/// The Bradley-Terry ranking beside the success-rate ranking, with Kendall's tau-b between them.
fn pairwise_section(stats: &RunStatistics) -> Section {
    let section = Section::new(PAIRWISE_SECTION);
    let Some(pw) = stats.pairwise.as_ref() else {
        return section.text(if stats.complete {
            "The pairwise ranking needs at least two policies."
        } else {
            "The pairwise ranking is fitted once every item has finished."
        });
    };
    let level = format!("{:.0}%", pw.confidence * 100.0);
    let mut section = section.text(format!(
        "At every condition each pair of policies is judged on the evaluator's q: a win when \
         the difference exceeds the tie margin {}, a tie otherwise ({} judgements: {} decisive, \
         {} tied).",
        pw.tie_margin, pw.judgements, pw.decisive, pw.ties
    ));
    match &pw.outcome {
        PairwiseOutcome::NotRankable { reason } => {
            section = section.text(format!("Not rankable: {reason}."));
        }
        PairwiseOutcome::Ranked(r) => {
            let mut t = Table::new([
                "BT rank",
                "policy",
                "log-strength",
                "SE",
                &format!("Wald {level}"),
                "rank range",
                "estimated",
                "est. rank",
                "reference",
                "ref. rank",
            ])
            .left(&[1])
            .with_caption(PAIRWISE_SECTION);
            for p in &r.policies {
                let rates = stats.policies.iter().find(|s| s.name == p.name);
                let rank = |r: Option<f64>| r.map_or(UNDEFINED.to_string(), |r| format!("{r}"));
                t.push_row([
                    p.rank.to_string(),
                    p.name.clone(),
                    format!("{:.4}", p.log_strength),
                    format!("{:.4}", p.standard_error),
                    format!("[{:.4}, {:.4}]", p.interval.lower, p.interval.upper),
                    if p.best_rank == p.worst_rank {
                        p.best_rank.to_string()
                    } else {
                        format!("{}–{}", p.best_rank, p.worst_rank)
                    },
                    format::opt3(rates.and_then(|s| s.estimated_success_rate)),
                    rank(rates.and_then(|s| s.estimated_rank)),
                    format::opt3(rates.and_then(|s| s.reference_success_rate)),
                    rank(rates.and_then(|s| s.reference_rank)),
                ]);
            }
            section = section.table(t);
            let model = match r.model {
                pelican_stats::PairwiseModel::BradleyTerry => "Bradley-Terry (no ties)".to_string(),
                pelican_stats::PairwiseModel::Davidson => format!(
                    "Bradley-Terry with Davidson's ties (nu = {})",
                    format::opt3(r.tie_parameter)
                ),
            };
            let tau = |c: Option<pelican_stats::Correlation>| {
                c.map_or(UNDEFINED.to_string(), |c| {
                    format!("{:.4} (p = {})", c.value, format::p_value(c.p_value))
                })
            };
            section = section.text(format!(
                "Model: {model}, fitted by maximum likelihood; log-strengths sum to 0 and the \
                 intervals are Wald intervals at {level}, with the ranks they allow. Kendall \
                 tau-b between the log-strengths and the estimated success rates: {}; and the \
                 reference success rates: {}.",
                tau(r.kendall_estimated),
                tau(r.kendall_reference)
            ));
        }
    }
    section
}

fn short(sha: &str) -> &str {
    &sha[..sha.len().min(12)]
}
