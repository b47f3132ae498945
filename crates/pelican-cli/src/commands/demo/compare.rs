//! `pelican demo --compare DIR`: the figures that decide (ranking, selection, the evaluator on
//! the world model's videos, the cube's position, fidelity, cost) of this run beside those of
//! other demo runs at the same sizes and seed, typically the same command on another
//! world-model backbone (`--world-model world_model_dit`). Both sides are read from the same
//! `report.json` data by the same code, so a row means the same thing in every column
//! (docs/ARCHITECTURE.md, "World-model backbones").

use std::path::{Path, PathBuf};

use pelican_report::{Block, Section, Table};
use serde_json::Value;

use crate::error::CliError;

/// Another run: its folder and its report's `data`.
#[derive(Debug, Clone)]
pub struct OtherRun {
    pub dir: PathBuf,
    pub data: Value,
}

/// Reads `DIR/report.json` of another demo run.
pub fn load(dir: &Path) -> Result<OtherRun, CliError> {
    let path = dir.join("report.json");
    let text = std::fs::read_to_string(&path).map_err(|source| CliError::Read {
        path: path.clone(),
        source,
    })?;
    let report: Value = serde_json::from_str(&text).map_err(|e| CliError::Input {
        path: path.clone(),
        reason: format!("is not JSON: {e}"),
    })?;
    let data = report.get("data").cloned().ok_or_else(|| CliError::Input {
        path: path.clone(),
        reason: "holds no `data` (not a report written by `pelican demo`)".into(),
    })?;
    if data.get("policy_evaluation").is_none() || data.get("sizes").is_none() {
        return Err(CliError::Input {
            path,
            reason: "is not a `pelican demo` report (no policy_evaluation / sizes)".into(),
        });
    }
    Ok(OtherRun {
        dir: dir.to_path_buf(),
        data,
    })
}

/// One figure: its label and how to read it from a run's data.
struct Row {
    label: &'static str,
    read: fn(&Value) -> Option<String>,
}

fn num(v: &Value, path: &[&str]) -> Option<f64> {
    path.iter().try_fold(v, |v, k| v.get(k))?.as_f64()
}

fn fixed(x: Option<f64>, digits: usize) -> Option<String> {
    x.map(|x| format!("{x:.digits$}"))
}

fn selection_row<'a>(data: &'a Value, prefix: &str) -> Option<&'a Value> {
    data.get("action_selection")?.as_array()?.iter().find(|r| {
        r.get("method")
            .and_then(Value::as_str)
            .is_some_and(|m| m.starts_with(prefix))
    })
}

fn diagnostic_row<'a>(data: &'a Value, prefix: &str) -> Option<&'a Value> {
    data.get("diagnostics")?
        .get("rows")?
        .as_array()?
        .iter()
        .find(|r| {
            r.get("video")
                .and_then(Value::as_str)
                .is_some_and(|m| m.starts_with(prefix))
        })
}

const PELICAN: &str = "pelican (world model";
const WM_VIDEO: &str = "world model, the clip's own actions";

const ROWS: &[Row] = &[
    Row {
        label: "world model",
        read: |d| {
            let models = d.get("models")?.as_array()?;
            models.iter().find_map(|m| {
                let m = m.as_array()?;
                (m.first()?.as_str()? == "world_model").then(|| {
                    let sha = m.get(2).and_then(Value::as_str).unwrap_or("");
                    format!(
                        "`{}` {}",
                        m.get(1).and_then(Value::as_str).unwrap_or("?"),
                        &sha[..sha.len().min(12)]
                    )
                })
            })
        },
    },
    Row {
        label: "ranking Spearman rho",
        read: |d| fixed(num(d, &["policy_evaluation", "spearman", "value"]), 3),
    },
    Row {
        label: "ranking Pearson r",
        read: |d| fixed(num(d, &["policy_evaluation", "pearson", "value"]), 3),
    },
    Row {
        label: "ranking MMRV",
        read: |d| fixed(num(d, &["policy_evaluation", "mmrv", "value"]), 3),
    },
    Row {
        label: "success-rate MAE (pp)",
        read: |d| fixed(num(d, &["policy_evaluation", "mae_pp", "value"]), 1),
    },
    Row {
        label: "Best-of-N success",
        read: |d| {
            fixed(
                num(selection_row(d, PELICAN)?, &["success", "value"]).map(|v| 100.0 * v),
                1,
            )
            .map(|s| s + " %")
        },
    },
    Row {
        label: "gain over one sample, pp (95 % CI)",
        read: |d| {
            let r = selection_row(d, PELICAN)?;
            let ci = r.get("gain_ci_pp")?.as_array()?;
            Some(format!(
                "{:+.1} [{:+.1}, {:+.1}]",
                r.get("gain_pp")?.as_f64()?,
                ci.first()?.as_f64()?,
                ci.get(1)?.as_f64()?
            ))
        },
    },
    Row {
        label: "selection recall",
        read: |d| {
            fixed(
                num(selection_row(d, PELICAN)?, &["selection_recall"]).map(|v| 100.0 * v),
                1,
            )
            .map(|s| s + " %")
        },
    },
    Row {
        label: "evaluator AUROC on world-model video",
        read: |d| fixed(num(diagnostic_row(d, WM_VIDEO)?, &["auroc"]), 3),
    },
    Row {
        label: "cube position error, last frame (px)",
        read: |d| fixed(num(diagnostic_row(d, WM_VIDEO)?, &["cube_error_px"]), 2),
    },
    Row {
        label: "per-state AUROC (imagined vs simulated outcome)",
        read: |d| {
            fixed(
                num(d, &["diagnostics", "action_control", "per_state_auroc"]),
                3,
            )
        },
    },
    Row {
        label: "selection recall, shuffled actions (control)",
        read: |d| {
            fixed(
                num(
                    d,
                    &["diagnostics", "action_control", "shuffled_selection_recall"],
                )
                .map(|v| 100.0 * v),
                1,
            )
            .map(|s| s + " %")
        },
    },
    Row {
        label: "PSNR (dB) / SSIM vs simulator",
        read: |d| {
            Some(format!(
                "{:.2} / {:.3}",
                num(d, &["world_model_fidelity", "psnr_db"])?,
                num(d, &["world_model_fidelity", "ssim"])?
            ))
        },
    },
    Row {
        label: "seconds per Best-of-N decision (largest M)",
        read: |d| {
            let last = d.get("test_time_scaling")?.as_array()?.last()?;
            Some(format!(
                "{:.2} (M = {})",
                last.get("seconds_per_decision")?.as_f64()?,
                last.get("m")?.as_u64()?
            ))
        },
    },
];

/// The sizes and seed a comparison needs to be equal.
fn sizes(data: &Value) -> Option<(u64, u64, u64, u64)> {
    let s = data.get("sizes")?;
    Some((
        s.get("conditions")?.as_u64()?,
        s.get("states")?.as_u64()?,
        s.get("pool")?.as_u64()?,
        s.get("seed")?.as_u64()?,
    ))
}

/// The side-by-side section: this run's figures, then each other run's. Runs at other sizes
/// or seeds are refused (their numbers would not be comparable).
pub fn section(this: &Value, others: &[OtherRun]) -> Result<Section, CliError> {
    let own = sizes(this);
    for other in others {
        if sizes(&other.data) != own {
            return Err(CliError::Input {
                path: other.dir.join("report.json"),
                reason: format!(
                    "was run at other sizes or seed (conditions, states, pool, seed) = {:?}, \
                     this run {:?}; compare runs of the same `pelican demo` settings",
                    sizes(&other.data),
                    own
                ),
            });
        }
    }
    let mut section = Section::new("World-model backbones side by side");
    section.blocks.push(Block::Text(format!(
        "The same `pelican demo` figures (same sizes, seed, reference world and evaluator \
         settings) for this run and for {} other run(s) given with --compare, read from each \
         run's report.json. The first column is this report's world model.",
        others.len()
    )));
    let mut header = vec!["figure".to_string(), "this run".to_string()];
    header.extend(others.iter().map(|o| o.dir.display().to_string()));
    let mut table = Table::new(header);
    for row in ROWS {
        let mut cells = vec![row.label.to_string(), (row.read)(this).unwrap_or_default()];
        cells.extend(
            others
                .iter()
                .map(|o| (row.read)(&o.data).unwrap_or_default()),
        );
        table.push_row(cells);
    }
    section.blocks.push(Block::Table(table));
    Ok(section)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(spearman: f64, seed: u64) -> Value {
        serde_json::json!({
            "sizes": {"conditions": 30, "states": 30, "pool": 10, "seed": seed},
            "models": [["world_model", "world_model_dit", "0123456789abcdef"]],
            "policy_evaluation": {
                "spearman": {"value": spearman}, "pearson": {"value": 0.5},
                "mmrv": {"value": 0.25}, "mae_pp": {"value": 12.34}
            },
            "action_selection": [
                {"method": "single sample", "success": {"value": 0.4}},
                {"method": "pelican (world model + evaluator)", "success": {"value": 0.9},
                 "gain_pp": 43.3, "gain_ci_pp": [20.0, 66.7], "selection_recall": 0.9}
            ],
            "diagnostics": {
                "rows": [{"video": "world model, the clip's own actions", "auroc": 0.886,
                          "cube_error_px": 2.07}],
                "action_control": {"per_state_auroc": 0.845, "shuffled_selection_recall": 0.367}
            },
            "world_model_fidelity": {"psnr_db": 28.2, "ssim": 0.904},
            "test_time_scaling": [{"m": 1, "seconds_per_decision": 0.2},
                                  {"m": 10, "seconds_per_decision": 1.5}]
        })
    }

    #[test]
    fn figures_line_up_by_row_and_other_sizes_are_refused() {
        let other = OtherRun {
            dir: PathBuf::from("reports/demo_dit"),
            data: run(0.6, 0),
        };
        let built = section(&run(1.0, 0), std::slice::from_ref(&other)).unwrap();
        let Block::Table(t) = &built.blocks[1] else {
            panic!("no table");
        };
        assert_eq!(t.header, ["figure", "this run", "reports/demo_dit"]);
        let row = |label: &str| t.rows.iter().find(|r| r[0] == label).unwrap().clone();
        assert_eq!(row("ranking Spearman rho")[1..], ["1.000", "0.600"]);
        assert_eq!(row("success-rate MAE (pp)")[1], "12.3");
        assert_eq!(row("Best-of-N success")[1], "90.0 %");
        assert_eq!(
            row("gain over one sample, pp (95 % CI)")[1],
            "+43.3 [+20.0, +66.7]"
        );
        assert_eq!(row("evaluator AUROC on world-model video")[1], "0.886");
        assert_eq!(row("world model")[1], "`world_model_dit` 0123456789ab");
        assert_eq!(
            row("seconds per Best-of-N decision (largest M)")[1],
            "1.50 (M = 10)"
        );
        assert_eq!(row("PSNR (dB) / SSIM vs simulator")[2], "28.20 / 0.904");

        let other_seed = OtherRun {
            dir: PathBuf::from("x"),
            data: run(0.6, 1),
        };
        let err = section(&run(1.0, 0), &[other_seed])
            .unwrap_err()
            .to_string();
        assert!(err.contains("other sizes or seed"), "{err}");
    }

    #[test]
    fn a_folder_without_a_demo_report_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("report.json"), r#"{"data": {"x": 1}}"#).unwrap();
        let err = load(dir.path()).unwrap_err().to_string();
        assert!(err.contains("not a `pelican demo` report"), "{err}");
        let err = load(&dir.path().join("missing")).unwrap_err().to_string();
        assert!(err.contains("report.json"), "{err}");
    }
}
