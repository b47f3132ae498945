//! report.md / report.json of `pelican improve`, with the learning curves as an SVG line chart.

use std::fmt::Write as _;
use std::path::Path;

use pelican_engine::model_version::ModelVersion;
use pelican_report::{Report, Section, Table};
use pelican_stats::bootstrap::{BootstrapConfig, paired_difference_interval};
use pelican_stats::intervals::wilson_interval;
use pelican_train::plan_policy::UpdateConfig;
use serde::Serialize;

use super::methods::{Budget, CurvePoint};
use crate::error::CliError;

/// One compared policy.
#[derive(Debug, Clone, Serialize)]
pub struct PolicyRow {
    pub method: String,
    pub label: String,
    /// 1 / 0 per held-out test episode (the same starts and noise for every row).
    pub test_success: Vec<f64>,
    pub curve: Vec<CurvePoint>,
    pub seconds: f64,
    /// Exploration spread of the grasp decision at the end (m, per axis).
    pub grasp_sigma: [f64; 2],
    /// GIF strips of the final policy's imagined rollouts beside the simulator's.
    pub strips: Vec<Strip>,
}

/// One GIF strip: imagined | simulator.
#[derive(Debug, Clone, Serialize)]
pub struct Strip {
    pub file: String,
    pub caption: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    /// Where the initial policy came from.
    pub initial: String,
    pub budget: Budget,
    pub update: UpdateConfig,
    pub test_episodes: usize,
    pub seed: u64,
    pub parameters: usize,
    /// RMSE of the cloned means against the demonstrations (grasp, place), when cloned here.
    pub clone_rmse_mm: Option<[f64; 2]>,
    pub wall_seconds: f64,
    pub command: String,
}

pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

fn pct(v: f64) -> String {
    format!("{:.1}", 100.0 * v)
}

pub fn write(
    out: &Path,
    rows: &[PolicyRow],
    settings: &Settings,
    models: &[ModelVersion],
) -> Result<(), CliError> {
    let mut table = Table::new([
        "policy",
        "simulator success, held-out (%)",
        "95 % CI",
        "vs initial (pp)",
        "95 % CI (paired bootstrap)",
        "grasp sigma (mm)",
        "wall (s)",
    ])
    .left(&[0]);
    let initial = &rows[0].test_success;
    let mut comparison = Vec::new();
    for row in rows {
        let n = row.test_success.len() as u64;
        let successes = row.test_success.iter().filter(|&&s| s > 0.5).count() as u64;
        let ci = wilson_interval(successes, n, 0.95)?;
        let (diff, diff_ci) = if row.method == "initial" {
            ("-".to_string(), "-".to_string())
        } else {
            let d = mean(&row.test_success) - mean(initial);
            let ci = paired_difference_interval(
                &row.test_success,
                initial,
                &BootstrapConfig {
                    seed: settings.seed,
                    ..BootstrapConfig::default()
                },
            )?;
            comparison.push(serde_json::json!({
                "method": row.method, "difference": d, "interval": [ci.lower, ci.upper],
            }));
            (
                format!("{:+.1}", 100.0 * d),
                format!("[{:+.1}, {:+.1}]", 100.0 * ci.lower, 100.0 * ci.upper),
            )
        };
        table.push_row([
            row.label.clone(),
            format!("{} ({successes}/{n})", pct(mean(&row.test_success))),
            format!("[{}, {}]", pct(ci.lower), pct(ci.upper)),
            diff,
            diff_ci,
            format!(
                "{:.1}",
                1e3 * (row.grasp_sigma[0] + row.grasp_sigma[1]) / 2.0
            ),
            format!("{:.0}", row.seconds),
        ]);
    }

    let curves_file = "learning_curves.svg";
    std::fs::create_dir_all(out).map_err(|source| CliError::Write {
        path: out.to_path_buf(),
        source,
    })?;
    let svg_path = out.join(curves_file);
    std::fs::write(&svg_path, curves_svg(rows)).map_err(|source| CliError::Write {
        path: svg_path.clone(),
        source,
    })?;

    let mut curve_table = Table::new(
        std::iter::once("iteration (rollouts)".to_string())
            .chain(rows.iter().skip(1).map(|r| r.method.clone())),
    );
    let iterations = rows.iter().map(|r| r.curve.len()).max().unwrap_or(0);
    for it in 0..iterations {
        let rollouts = rows
            .iter()
            .skip(1)
            .find_map(|r| r.curve.get(it))
            .map_or(0, |p| p.rollouts);
        let mut cells = vec![format!("{it} ({rollouts})")];
        for r in rows.iter().skip(1) {
            cells.push(r.curve.get(it).map_or("-".into(), |p| pct(p.success)));
        }
        curve_table.push_row(cells);
    }

    let mut detail = Table::new([
        "method",
        "iteration",
        "mean return",
        "rollouts' true success (%)",
        "used",
        "left out",
        "grasp sigma (mm)",
        "median grasp miss (mm)",
        "s",
    ])
    .left(&[0]);
    for r in rows.iter().skip(1) {
        for p in r.curve.iter().skip(1) {
            detail.push_row([
                r.method.clone(),
                p.iteration.to_string(),
                p.mean_return.map_or("-".into(), |v| format!("{v:.3}")),
                p.rollout_true_success.map_or("-".into(), pct),
                p.used.to_string(),
                p.left_out.to_string(),
                format!("{:.1}", 1e3 * p.grasp_sigma),
                format!("{:.1}", 1e3 * p.grasp_miss),
                format!("{:.0}", p.seconds),
            ]);
        }
    }

    let b = &settings.budget;
    let setup = format!(
        "Task `pick_place` of the built-in reference world. The policy ({} parameters) reads the \
         64x64 camera frame and picks a grasp point from frame 0 and a place point from frame 8, \
         each Gaussian in metres; a fixed controller turns each point into an 8-row chunk \
         (`pelican_sim::targeted`). The initial policy was {}{}. Every method then had the same \
         budget: {} iterations x {} start states x {} rollouts = {} rollouts, {} gradient \
         steps per iteration at learning rate {} (GRPO clip {} / {}). Imagined rollouts run \
         in the world model through imagination sessions, so the policy's place decision sees \
         an imagined frame; the oracle's run in the simulator. Success below is the \
         simulator's, closed loop on {} held-out test-split starts with the same exploration \
         noise for every policy; learning curves on {} validation-split starts. Seed {}; the \
         whole run took {:.0} s.",
        settings.parameters,
        settings.initial,
        settings.clone_rmse_mm.map_or(String::new(), |r| format!(
            " (RMSE of its means against them: {:.1} mm grasp, {:.1} mm place)",
            r[0], r[1]
        )),
        b.iterations,
        b.groups,
        b.group_size,
        b.iterations * b.groups * b.group_size,
        settings.update.epochs,
        settings.update.lr,
        settings.update.eps_low,
        settings.update.eps_high,
        settings.test_episodes,
        b.curve_episodes,
        settings.seed,
        settings.wall_seconds,
    );
    let report = Report::new("Policy improvement in imagination")
        .with_section(
            Section::new("Simulator success of each policy")
                .text(setup)
                .table(table),
        )
        .with_section(
            Section::new("Learning curves")
                .text(
                    "Simulator success (%) of each method's stochastic policy on the \
                     validation starts after each iteration.",
                )
                .image(curves_file, "validation success per iteration")
                .table(curve_table),
        )
        .with_section(
            Section::new("Per iteration")
                .text(
                    "Mean return: of the iteration's rollouts under the method's own reward \
                     (`a_J q`, the dense return, 1/0 for the oracle, `a_J q` for Iter-SFT). \
                     Rollouts' true success: the simulator's verdict on the very rows those \
                     rollouts commanded. Used: groups in the GRPO update (Iter-SFT: rollouts \
                     kept); left out: groups flagged for resampling (too few valid rollouts or \
                     no spread of returns).",
                )
                .table(detail),
        )
        .with_section({
            let mut section = Section::new("What the world model showed the policy").text(
                "Each method's final policy from the first held-out test starts: left, the \
                 world model's rollout the policy acted in (its place decision saw the \
                 imagined frame 8); right, the simulator executing the same 16 rows.",
            );
            for strip in rows.iter().flat_map(|r| &r.strips) {
                section = section.strip(
                    strip.file.clone(),
                    strip.caption.clone(),
                    ["world model", "simulator"],
                );
            }
            section
        })
        .with_section(Section::new("Command").text(format!("`{}`", settings.command)));
    let mut report = report;
    report.data = serde_json::json!({
        "settings": settings,
        "policies": rows,
        "differences": comparison,
    });
    let mut manifest = pelican_report::Manifest::now();
    manifest.models = models
        .iter()
        .map(|m| pelican_report::ModelEntry {
            component: m.component.clone(),
            name: m.name.clone(),
            sha256: m.sha256.clone(),
            folders: Vec::new(),
            files: Vec::new(),
        })
        .collect();
    manifest.seeds.insert("improve".into(), settings.seed);
    let written = pelican_report::write_report(out, &report, &manifest)
        .map_err(|e| CliError::Model(format!("writing the report: {e}")))?;
    let md = std::fs::read_to_string(&written.markdown).map_err(|source| CliError::Read {
        path: written.markdown.clone(),
        source,
    })?;
    println!("{md}");
    Ok(())
}

const COLOURS: [&str; 5] = ["#444444", "#1b9e77", "#d95f02", "#7570b3", "#e7298a"];

/// A line per method: validation success against rollouts spent.
fn curves_svg(rows: &[PolicyRow]) -> String {
    let (w, h, left, right, top, bottom) = (640.0, 360.0, 60.0, 220.0, 20.0, 50.0);
    let max_x = rows
        .iter()
        .flat_map(|r| r.curve.iter().map(|p| p.rollouts))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let px = |x: f64| left + (w - left - right) * x / max_x;
    let py = |y: f64| top + (h - top - bottom) * (1.0 - y);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = write!(s, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    for k in 0..=5 {
        let y = k as f64 / 5.0;
        let _ = write!(
            s,
            r##"<line x1="{l}" y1="{yy}" x2="{r}" y2="{yy}" stroke="#dddddd"/><text x="{tx}" y="{ty}" text-anchor="end">{v:.0}</text>"##,
            l = left,
            r = w - right,
            yy = py(y),
            tx = left - 6.0,
            ty = py(y) + 4.0,
            v = 100.0 * y
        );
    }
    let _ = write!(
        s,
        r#"<text x="{x}" y="{y}" text-anchor="middle">rollouts spent</text><text x="14" y="{ym}" transform="rotate(-90 14 {ym})" text-anchor="middle">validation success (%)</text>"#,
        x = (left + w - right) / 2.0,
        y = h - 12.0,
        ym = (top + h - bottom) / 2.0
    );
    let _ = write!(
        s,
        r#"<text x="{x}" y="{y}" text-anchor="end">{max_x:.0}</text><text x="{left}" y="{y}" text-anchor="middle">0</text>"#,
        x = w - right,
        y = h - bottom + 16.0
    );
    let initial = rows
        .first()
        .and_then(|r| r.curve.first())
        .map(|p| p.success);
    for (i, row) in rows.iter().enumerate().skip(1) {
        let colour = COLOURS[i % COLOURS.len()];
        let points: Vec<String> = row
            .curve
            .iter()
            .map(|p| format!("{:.1},{:.1}", px(p.rollouts as f64), py(p.success)))
            .collect();
        let _ = write!(
            s,
            r#"<polyline fill="none" stroke="{colour}" stroke-width="2" points="{}"/>"#,
            points.join(" ")
        );
        let ly = top + 18.0 * i as f64;
        let _ = write!(
            s,
            r#"<line x1="{x1}" y1="{ly}" x2="{x2}" y2="{ly}" stroke="{colour}" stroke-width="2"/><text x="{tx}" y="{ty}">{}</text>"#,
            pelican_report::svg::escape(&row.method),
            x1 = w - right + 12.0,
            x2 = w - right + 32.0,
            tx = w - right + 38.0,
            ty = ly + 4.0
        );
    }
    if let Some(y) =
        initial.or_else(|| rows.get(1).and_then(|r| r.curve.first()).map(|p| p.success))
    {
        let _ = write!(
            s,
            r##"<line x1="{l}" y1="{yy}" x2="{r}" y2="{yy}" stroke="#444444" stroke-dasharray="4 3"/>"##,
            l = left,
            r = w - right,
            yy = py(y)
        );
    }
    s.push_str("</svg>");
    s
}
