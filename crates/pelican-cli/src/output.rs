//! Rendering of results as JSON (for CI jobs and scripts) or as a table (for people).
//! Undefined statistics are `null` in JSON and "undefined" in tables, never 0.

use pelican_engine::ranking::RankingReport;
use pelican_stats::{CalibrationReport, Correlation, Interval, MetricInterval};
use serde_json::{Value, json};

fn correlation(c: &Option<Correlation>) -> Value {
    match c {
        Some(c) => json!({"value": c.value, "p_value": c.p_value}),
        None => Value::Null,
    }
}

fn interval(i: &Option<Interval>) -> Value {
    match i {
        Some(i) => json!([i.lower, i.upper]),
        None => Value::Null,
    }
}

fn metric_interval(m: &MetricInterval) -> Value {
    json!({"interval": interval(&m.interval), "defined_resamples": m.defined_resamples})
}

pub fn ranking_json(report: &RankingReport) -> String {
    let m = &report.metrics;
    let intervals = match &report.intervals {
        Some(i) => json!({
            "pearson": metric_interval(&i.pearson),
            "spearman": metric_interval(&i.spearman),
            "kendall": metric_interval(&i.kendall),
            "mmrv": metric_interval(&i.mmrv),
            "mae_pp": metric_interval(&i.mae_pp),
            "resamples": report.bootstrap.resamples,
            "confidence": report.bootstrap.confidence,
            "seed": report.bootstrap.seed,
        }),
        None => Value::Null,
    };
    let policies: Vec<Value> = report
        .policies
        .iter()
        .map(|p| {
            json!({
                "name": p.name,
                "estimated_success_rate": p.estimated_success_rate,
                "reference_success_rate": p.reference_success_rate,
                "estimated_rank": p.estimated_rank,
                "reference_rank": p.reference_rank,
                "estimated_wilson": interval(&p.estimated_wilson),
            })
        })
        .collect();
    let value = json!({
        "pearson": correlation(&m.pearson),
        "spearman": correlation(&m.spearman),
        "kendall": correlation(&m.kendall),
        "mmrv": m.mmrv,
        "mae_pp": m.mae_pp,
        "intervals": intervals,
        "policies": policies,
    });
    serde_json::to_string_pretty(&value).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
}

fn fmt_correlation(c: &Option<Correlation>) -> String {
    match c {
        Some(c) => format!("{:>8.4}  (p = {:.4})", c.value, c.p_value),
        None => "undefined (constant input)".to_string(),
    }
}

fn fmt_interval(i: &Option<Interval>) -> String {
    match i {
        Some(i) => format!("[{:.4}, {:.4}]", i.lower, i.upper),
        None => "-".to_string(),
    }
}

pub fn ranking_table(report: &RankingReport) -> String {
    let m = &report.metrics;
    let mut out = String::new();
    out.push_str(&format!(
        "{:<24} {:>10} {:>10} {:>8} {:>8}  {}\n",
        "policy", "estimated", "reference", "est.rank", "ref.rank", "wilson (estimate)"
    ));
    for p in &report.policies {
        out.push_str(&format!(
            "{:<24} {:>10.4} {:>10.4} {:>8.1} {:>8.1}  {}\n",
            p.name,
            p.estimated_success_rate,
            p.reference_success_rate,
            p.estimated_rank,
            p.reference_rank,
            fmt_interval(&p.estimated_wilson)
        ));
    }
    out.push('\n');
    let rows: [(&str, String, Option<&MetricInterval>); 5] = [
        (
            "Pearson r",
            fmt_correlation(&m.pearson),
            report.intervals.as_ref().map(|i| &i.pearson),
        ),
        (
            "Spearman rho",
            fmt_correlation(&m.spearman),
            report.intervals.as_ref().map(|i| &i.spearman),
        ),
        (
            "Kendall tau-b",
            fmt_correlation(&m.kendall),
            report.intervals.as_ref().map(|i| &i.kendall),
        ),
        (
            "MMRV",
            format!("{:>8.4}", m.mmrv),
            report.intervals.as_ref().map(|i| &i.mmrv),
        ),
        (
            "MAE (pp)",
            format!("{:>8.2}", m.mae_pp),
            report.intervals.as_ref().map(|i| &i.mae_pp),
        ),
    ];
    for (name, value, ci) in rows {
        match ci {
            Some(ci) => out.push_str(&format!(
                "{name:<14} {value:<30} {:.0}% CI {}\n",
                report.bootstrap.confidence * 100.0,
                fmt_interval(&ci.interval)
            )),
            None => out.push_str(&format!("{name:<14} {value}\n")),
        }
    }
    out.trim_end().to_string()
}

fn opt(v: Option<f64>) -> Value {
    v.map_or(Value::Null, |x| json!(x))
}

pub fn calibration_json(report: &CalibrationReport, threshold: f64, n: usize) -> String {
    let value = json!({
        "auroc": opt(report.auroc),
        "accuracy": report.accuracy,
        "balanced_accuracy": report.balanced_accuracy,
        "f1": opt(report.f1),
        "ece": report.ece,
        "best_threshold": opt(report.best_threshold),
        "threshold": threshold,
        "n": n,
    });
    serde_json::to_string_pretty(&value).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
}

pub fn calibration_table(report: &CalibrationReport, threshold: f64, n: usize) -> String {
    let f = |v: Option<f64>| v.map_or("undefined".to_string(), |x| format!("{x:.4}"));
    [
        format!("samples            {n}"),
        format!("threshold          {threshold}"),
        format!("accuracy           {:.4}", report.accuracy),
        format!("balanced accuracy  {:.4}", report.balanced_accuracy),
        format!("F1                 {}", f(report.f1)),
        format!("AUROC              {}", f(report.auroc)),
        format!("ECE (10 bins)      {:.4}", report.ece),
        format!("best threshold     {}", f(report.best_threshold)),
    ]
    .join("\n")
}
