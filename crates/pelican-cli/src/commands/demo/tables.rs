//! The demo's measured tables, computed from the raw per-condition records with pelican-stats,
//! and written as JSON (every number) and Markdown (the report's tables).

use pelican_proto::v1;
use pelican_report::{
    Bar, BarChart, BarGroup, Figure, Interval, Report, ScatterPlot, ScatterPoint, Section, Table,
};
use pelican_stats::{
    BootstrapConfig, SelectionTrial, calibration, paired_difference_interval, selection_metrics,
    spearman, wilson_interval,
};
use serde::Serialize;

use super::policy_eval::{ConditionOutcome, Fidelity, PolicyEvaluation};
use super::selection::SelectionState;
use crate::error::CliError;

fn stats(e: pelican_stats::StatsError) -> CliError {
    CliError::Model(format!("statistics: {e}"))
}

#[derive(Debug, Clone, Serialize)]
pub struct Rate {
    pub value: f64,
    pub lower: f64,
    pub upper: f64,
    pub successes: u64,
    pub trials: u64,
}

fn rate(successes: u64, trials: u64) -> Result<Rate, CliError> {
    let i = wilson_interval(successes, trials, 0.95).map_err(stats)?;
    Ok(Rate {
        value: successes as f64 / trials.max(1) as f64,
        lower: i.lower,
        upper: i.upper,
        successes,
        trials,
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct PolicyRow {
    pub policy: String,
    pub simulator: Rate,
    pub estimated: Rate,
    /// Success decisions of the evaluator on the simulator's own videos.
    pub evaluator_on_simulator_video: Rate,
    pub mean_q: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Metric {
    pub value: Option<f64>,
    pub p_value: Option<f64>,
    pub ci: Option<(f64, f64)>,
}

/// Agreement of one set of estimates with the simulator's success rates.
#[derive(Debug, Clone, Serialize)]
pub struct Agreement {
    pub pearson: Metric,
    pub spearman: Metric,
    pub kendall: Metric,
    pub mmrv: Metric,
    pub mae_pp: Metric,
}

impl Agreement {
    fn of(ranking: &v1::RankPoliciesResponse) -> Self {
        let m = ranking.metrics.unwrap_or_default();
        let ci = m.intervals.unwrap_or_default();
        let defined = |v: f64| v.is_finite().then_some(v);
        Self {
            pearson: metric(m.pearson.as_ref(), None, ci.pearson.as_ref()),
            spearman: metric(m.spearman.as_ref(), None, ci.spearman.as_ref()),
            kendall: metric(m.kendall.as_ref(), None, ci.kendall.as_ref()),
            mmrv: metric(None, defined(m.mmrv), ci.mmrv.as_ref()),
            mae_pp: metric(None, defined(m.mae_pp), ci.mae_pp.as_ref()),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct PolicyTable {
    pub rows: Vec<PolicyRow>,
    pub conditions: usize,
    /// World model + evaluator (the product's estimate).
    #[serde(flatten)]
    pub estimated: Agreement,
    /// The evaluator alone, on the simulator's videos.
    pub evaluator_on_simulator_video: Agreement,
    pub seconds: f64,
}

fn metric(
    c: Option<&v1::Correlation>,
    plain: Option<f64>,
    ci: Option<&v1::MetricInterval>,
) -> Metric {
    Metric {
        value: c.map(|c| c.value).or(plain),
        p_value: c.map(|c| c.p_value),
        ci: ci
            .and_then(|i| i.interval.as_ref())
            .map(|i| (i.lower, i.upper)),
    }
}

pub fn policy_table(
    names: &[String],
    eval: &PolicyEvaluation,
    conditions: usize,
) -> Result<PolicyTable, CliError> {
    let mut rows = Vec::with_capacity(names.len());
    for (k, name) in names.iter().enumerate() {
        let of: Vec<&ConditionOutcome> = eval.outcomes.iter().filter(|o| o.policy == k).collect();
        let n = of.len() as u64;
        let count =
            |f: &dyn Fn(&ConditionOutcome) -> bool| of.iter().filter(|o| f(o)).count() as u64;
        rows.push(PolicyRow {
            policy: name.clone(),
            simulator: rate(count(&|o| o.true_success), n)?,
            estimated: rate(count(&|o| o.imagined.success), n)?,
            evaluator_on_simulator_video: rate(count(&|o| o.real.success), n)?,
            mean_q: of.iter().map(|o| o.imagined.q).sum::<f64>() / n.max(1) as f64,
        });
    }
    Ok(PolicyTable {
        rows,
        conditions,
        estimated: Agreement::of(&eval.ranking),
        evaluator_on_simulator_video: Agreement::of(&eval.ranking_on_simulator_video),
        seconds: eval.seconds,
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct ValidationRow {
    pub videos: String,
    pub n: usize,
    pub accuracy: f64,
    pub balanced_accuracy: f64,
    pub f1: Option<f64>,
    pub auroc: Option<f64>,
    pub ece: f64,
    /// Mean |4 p - true level| in progress levels (0..4).
    pub progress_mae_levels: f64,
    pub progress_spearman: Option<f64>,
}

fn validation_row(
    name: &str,
    outcomes: &[ConditionOutcome],
    imagined: bool,
) -> Result<ValidationRow, CliError> {
    let pick = |o: &ConditionOutcome| {
        if imagined {
            o.imagined.clone()
        } else {
            o.real.clone()
        }
    };
    let labels: Vec<bool> = outcomes.iter().map(|o| o.true_success).collect();
    let q: Vec<f64> = outcomes.iter().map(|o| pick(o).q).collect();
    let report = calibration(&labels, &q, 0.5).map_err(stats)?;
    let p: Vec<f64> = outcomes.iter().map(|o| pick(o).p).collect();
    let level: Vec<f64> = outcomes
        .iter()
        .map(|o| f64::from(o.true_progress))
        .collect();
    let mae = p
        .iter()
        .zip(&level)
        .map(|(p, l)| (4.0 * p - l).abs())
        .sum::<f64>()
        / p.len().max(1) as f64;
    Ok(ValidationRow {
        videos: name.to_string(),
        n: outcomes.len(),
        accuracy: report.accuracy,
        balanced_accuracy: report.balanced_accuracy,
        f1: report.f1,
        auroc: report.auroc,
        ece: report.ece,
        progress_mae_levels: mae,
        progress_spearman: spearman(&p, &level).map_err(stats)?.map(|c| c.value),
    })
}

pub fn validation_table(eval: &PolicyEvaluation) -> Result<Vec<ValidationRow>, CliError> {
    Ok(vec![
        validation_row("simulator videos", &eval.outcomes, false)?,
        validation_row("world-model videos", &eval.outcomes, true)?,
    ])
}

#[derive(Debug, Clone, Serialize)]
pub struct SelectionRow {
    pub method: String,
    pub success: Rate,
    /// Success minus the single-sample success, in percentage points, with a 95 % paired
    /// bootstrap interval over states.
    pub gain_pp: f64,
    pub gain_ci_pp: (f64, f64),
    pub oracle_gap_pp: f64,
    pub selection_recall: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ScalingRow {
    pub m: usize,
    pub success: Rate,
    pub any_success: f64,
    pub seconds_per_decision: f64,
    pub slowdown_vs_m1: f64,
}

/// Paired bootstrap (resampling states) of mean(chosen - single), 95 % percentile interval in
/// percentage points, seeded: pelican-stats' paired bootstrap (2,000 resamples).
fn paired_gain_ci(chosen: &[bool], single: &[bool], seed: u64) -> Result<(f64, f64), CliError> {
    let as_f64 = |v: &[bool]| -> Vec<f64> { v.iter().map(|&x| f64::from(u8::from(x))).collect() };
    let config = BootstrapConfig {
        resamples: 2000,
        confidence: 0.95,
        seed,
    };
    let i = paired_difference_interval(&as_f64(chosen), &as_f64(single), &config).map_err(stats)?;
    Ok((100.0 * i.lower, 100.0 * i.upper))
}

/// How a method picks a candidate from a state's pool.
type Chooser = dyn Fn(&SelectionState) -> usize;

pub fn selection_tables(
    states: &[SelectionState],
    pool: usize,
    seed: u64,
) -> Result<(Vec<SelectionRow>, Vec<ScalingRow>), CliError> {
    let oracle_choice =
        |s: &SelectionState| s.candidate_success.iter().position(|&x| x).unwrap_or(0);
    let methods: [(&str, &Chooser); 6] = [
        ("single sample", &|_| 0),
        ("random of M", &|s| s.random_choice),
        ("VLM-direct (no rollout)", &|s| s.vlm_direct_choice),
        ("pelican (world model + evaluator)", &|s| s.pelican_choice),
        ("evaluator on simulator video (no world model)", &|s| {
            s.simulator_video_choice
        }),
        ("oracle best of M", &oracle_choice),
    ];
    let trials_of = |choose: &Chooser| -> Vec<SelectionTrial> {
        states
            .iter()
            .map(|s| SelectionTrial {
                candidate_success: s.candidate_success.clone(),
                chosen: choose(s),
            })
            .collect()
    };
    let single = selection_metrics(&trials_of(&|_| 0)).map_err(stats)?;
    let single_success: Vec<bool> = states.iter().map(|s| s.candidate_success[0]).collect();
    let mut rows = Vec::new();
    for (name, choose) in methods {
        let trials = trials_of(choose);
        let m = selection_metrics(&trials).map_err(stats)?;
        let chosen: Vec<bool> = trials
            .iter()
            .map(|t| t.candidate_success[t.chosen])
            .collect();
        let successes = chosen.iter().filter(|&&x| x).count() as u64;
        rows.push(SelectionRow {
            method: name.to_string(),
            success: rate(successes, states.len() as u64)?,
            gain_pp: 100.0 * (m.success_rate - single.success_rate),
            gain_ci_pp: paired_gain_ci(&chosen, &single_success, seed)?,
            oracle_gap_pp: 100.0 * m.oracle_gap,
            selection_recall: m.selection_recall,
        });
    }
    let m_values: Vec<usize> = states
        .first()
        .map(|s| s.scaling.iter().map(|p| p.m).collect())
        .unwrap_or_default();
    let mut scaling = Vec::new();
    let mut base_seconds = None;
    for (j, &m) in m_values.iter().enumerate() {
        // The first M candidates of each pool and pelican's choice among them.
        let trials: Vec<SelectionTrial> = states
            .iter()
            .map(|s| SelectionTrial {
                candidate_success: s.candidate_success[..m.min(pool)].to_vec(),
                chosen: s.scaling[j].choice,
            })
            .collect();
        let metrics = selection_metrics(&trials).map_err(stats)?;
        let successes = trials
            .iter()
            .filter(|t| t.candidate_success[t.chosen])
            .count() as u64;
        let seconds =
            states.iter().map(|s| s.scaling[j].seconds).sum::<f64>() / states.len().max(1) as f64;
        let base = *base_seconds.get_or_insert(seconds);
        scaling.push(ScalingRow {
            m,
            success: rate(successes, states.len() as u64)?,
            any_success: metrics.any_success,
            seconds_per_decision: seconds,
            slowdown_vs_m1: seconds / base.max(1e-9),
        });
    }
    Ok((rows, scaling))
}

fn pct(r: &Rate) -> String {
    format!(
        "{:.1} % [{:.1}, {:.1}]",
        100.0 * r.value,
        100.0 * r.lower,
        100.0 * r.upper
    )
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or(pelican_report::format::UNDEFINED.to_string(), |v| {
        format!("{v:.digits$}")
    })
}

fn metric_row(name: &str, m: &Metric, digits: usize) -> Vec<String> {
    let ci =
        m.ci.map_or(pelican_report::format::UNDEFINED.into(), |(l, u)| {
            format!("[{l:.digits$}, {u:.digits$}]")
        });
    let p = m
        .p_value
        .map_or(String::new(), pelican_report::format::p_value);
    vec![name.to_string(), opt(m.value, digits), p, ci]
}

fn interval(r: &Rate) -> Option<Interval> {
    Some(Interval::new(r.lower, r.upper))
}

/// Everything the demo measured, as one report document (Markdown, HTML with SVG plots, JSON).
pub struct Tables<'a> {
    pub policy: &'a PolicyTable,
    pub validation: &'a [ValidationRow],
    pub fidelity: &'a Fidelity,
    pub selection: &'a [SelectionRow],
    pub scaling: &'a [ScalingRow],
    /// GIF strips (relative paths) of predicted beside simulated rollouts.
    pub strips: &'a [String],
}

pub fn document(title: &str, intro: &str, t: &Tables<'_>) -> Report {
    let mut policy_table = Table::new([
        "checkpoint",
        "simulator success",
        "estimated (world model + evaluator)",
        "evaluator on simulator video",
        "mean q",
    ]);
    for r in &t.policy.rows {
        policy_table.push_row([
            r.policy.clone(),
            pct(&r.simulator),
            pct(&r.estimated),
            pct(&r.evaluator_on_simulator_video),
            format!("{:.3}", r.mean_q),
        ]);
    }
    let mut agreement = Table::new([
        "metric",
        "world model + evaluator",
        "p-value",
        "95 % CI",
        "evaluator on simulator video",
        "p-value",
        "95 % CI",
    ])
    .with_caption(
        "Ranking agreement of the estimates with the simulator (paired bootstrap over \
         conditions, 1,000 resamples)",
    );
    let (e, r) = (&t.policy.estimated, &t.policy.evaluator_on_simulator_video);
    for (name, a, b, digits) in [
        ("Pearson r", &e.pearson, &r.pearson, 3),
        ("Spearman rho", &e.spearman, &r.spearman, 3),
        ("Kendall tau-b", &e.kendall, &r.kendall, 3),
        ("MMRV", &e.mmrv, &r.mmrv, 3),
        ("MAE (pp)", &e.mae_pp, &r.mae_pp, 1),
    ] {
        let mut row = metric_row(name, a, digits);
        row.extend(metric_row(name, b, digits).into_iter().skip(1));
        agreement.push_row(row);
    }
    let scatter = Figure::Scatter(ScatterPlot {
        title: "Estimated vs simulator success per checkpoint".into(),
        x_label: "simulator success".into(),
        y_label: "estimated success".into(),
        x_range: (0.0, 1.0),
        y_range: (0.0, 1.0),
        diagonal: true,
        points: t
            .policy
            .rows
            .iter()
            .map(|r| ScatterPoint {
                label: r.policy.clone(),
                x: r.simulator.value,
                y: r.estimated.value,
                x_interval: interval(&r.simulator),
                y_interval: interval(&r.estimated),
            })
            .collect(),
    });
    let policy = Section::new(format!(
        "Policy evaluation ({} test conditions per checkpoint)",
        t.policy.conditions
    ))
    .text(
        "Simulator = ground truth of the reference world; estimated = the evaluator's success \
         decisions (q >= tau_succ) on world-model rollouts of the same actions. Intervals are \
         95 % Wilson intervals.",
    )
    .table(policy_table)
    .table(agreement)
    .figure(scatter);

    let mut validation = Table::new([
        "videos",
        "n",
        "accuracy",
        "balanced acc.",
        "F1",
        "AUROC",
        "ECE",
        "progress MAE (levels)",
        "progress Spearman",
    ]);
    for v in t.validation {
        validation.push_row([
            v.videos.clone(),
            v.n.to_string(),
            format!("{:.3}", v.accuracy),
            format!("{:.3}", v.balanced_accuracy),
            opt(v.f1, 3),
            opt(v.auroc, 3),
            format!("{:.3}", v.ece),
            format!("{:.2}", v.progress_mae_levels),
            opt(v.progress_spearman, 3),
        ]);
    }
    let validation = Section::new("Evaluator validation")
        .text("Labels from the simulator; decision threshold 0.5.")
        .table(validation);

    let f = t.fidelity;
    let fidelity = Section::new(format!(
        "World-model fidelity ({} clips, predicted frames 1..F against the simulator)",
        f.clips
    ))
    .table(
        Table::new(["predictor", "PSNR (dB)", "SSIM"])
            .row([
                "world model (action values + action video)".to_string(),
                format!("{:.2}", f.psnr_db),
                format!("{:.3}", f.ssim),
            ])
            .row([
                "copy the first frame".to_string(),
                format!("{:.2}", f.copy_first_psnr_db),
                format!("{:.3}", f.copy_first_ssim),
            ]),
    )
    .text(format!(
        "PSNR by predicted frame (dB): {}",
        f.psnr_by_frame
            .iter()
            .map(|v| format!("{v:.1}"))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    let fidelity = t.strips.iter().fold(fidelity, |s, file| {
        s.strip(
            file.clone(),
            format!("`{file}`: world model (left) beside the simulator (right)"),
            ["world model (prediction)", "simulator (ground truth)"],
        )
    });

    let mut selection = Table::new([
        "method",
        "success",
        "gain (pp, 95 % CI)",
        "oracle gap (pp)",
        "selection recall",
    ]);
    for r in t.selection {
        selection.push_row([
            r.method.clone(),
            pct(&r.success),
            format!(
                "{:+.1} [{:+.1}, {:+.1}]",
                r.gain_pp, r.gain_ci_pp.0, r.gain_ci_pp.1
            ),
            format!("{:.1}", r.oracle_gap_pp),
            r.selection_recall
                .map_or(pelican_report::format::UNDEFINED.into(), |v| {
                    format!("{:.1} %", 100.0 * v)
                }),
        ]);
    }
    let bars = Figure::Bars(BarChart {
        title: "Best-of-N success by method".into(),
        y_label: "success".into(),
        y_range: (0.0, 1.0),
        series: vec!["success".into()],
        groups: t
            .selection
            .iter()
            .map(|r| BarGroup {
                label: r.method.clone(),
                bars: vec![Some(Bar {
                    value: r.success.value,
                    interval: interval(&r.success),
                })],
            })
            .collect(),
    });
    let selection = Section::new("Action selection")
        .text(
            "Success of the executed candidate; gain over the single sample with a 95 % paired \
             bootstrap interval over states; selection recall = success among states whose pool \
             holds a success.",
        )
        .table(selection)
        .figure(bars);

    let mut scaling = Table::new([
        "M",
        "pelican success",
        "any success in the first M",
        "seconds per decision",
        "x M=1",
    ]);
    for s in t.scaling {
        scaling.push_row([
            s.m.to_string(),
            pct(&s.success),
            format!("{:.1} %", 100.0 * s.any_success),
            format!("{:.2}", s.seconds_per_decision),
            format!("{:.2}", s.slowdown_vs_m1),
        ]);
    }
    let max_seconds = t
        .scaling
        .iter()
        .map(|s| s.seconds_per_decision)
        .fold(0.0, f64::max);
    let scaling_bars = Figure::Bars(BarChart {
        title: "Success and seconds per decision against M".into(),
        y_label: "success / seconds (scaled to the slowest)".into(),
        y_range: (0.0, 1.0),
        series: vec!["success".into(), "seconds / max".into()],
        groups: t
            .scaling
            .iter()
            .map(|s| BarGroup {
                label: format!("M = {}", s.m),
                bars: vec![
                    Some(Bar {
                        value: s.success.value,
                        interval: interval(&s.success),
                    }),
                    Some(Bar {
                        value: s.seconds_per_decision / max_seconds.max(1e-9),
                        interval: None,
                    }),
                ],
            })
            .collect(),
    });
    let scaling = Section::new("Test-time scaling")
        .table(scaling)
        .figure(scaling_bars);

    let mut report = Report::new(title)
        .with_section(Section::new("About this run").text(intro))
        .with_section(policy)
        .with_section(validation)
        .with_section(fidelity)
        .with_section(selection)
        .with_section(scaling);
    report.subtitle = Some("pelican demo on the embedded default models".into());
    report
}
