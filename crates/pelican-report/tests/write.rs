//! `write_report` end to end: every file is written, the manifest hashes what is on disk, the
//! HTML page needs no other file, and report.json round-trips to the same Report.

use pelican_report::{
    Bar, BarChart, BarGroup, Figure, Interval, Manifest, ModelEntry, Report, ScatterPlot,
    ScatterPoint, Section, SuiteEntry, Table, write_gif_strip, write_report,
};
use sha2::{Digest, Sha256};

fn report() -> Report {
    let mut report = Report::new("Evaluation run run-1");
    report.subtitle = Some("suite demo".into());
    report.data = serde_json::json!({"policies": [{"name": "a", "estimated": 0.5}]});
    report
        .with_section(
            Section::new("Per policy")
                .table(Table::new(["policy", "estimated"]).row(["a", "0.500"]))
                .figure(Figure::Scatter(ScatterPlot {
                    title: "Estimated vs reference".into(),
                    x_label: "reference".into(),
                    y_label: "estimated".into(),
                    x_range: (0.0, 1.0),
                    y_range: (0.0, 1.0),
                    diagonal: true,
                    points: vec![ScatterPoint {
                        label: "a".into(),
                        x: 0.4,
                        y: 0.5,
                        x_interval: None,
                        y_interval: Some(Interval::new(0.3, 0.7)),
                    }],
                })),
        )
        .with_section(
            Section::new("Per task")
                .figure(Figure::Bars(BarChart {
                    title: "pick".into(),
                    y_label: "success".into(),
                    y_range: (0.0, 1.0),
                    series: vec!["estimated".into()],
                    groups: vec![BarGroup {
                        label: "a".into(),
                        bars: vec![Some(Bar {
                            value: 0.5,
                            interval: None,
                        })],
                    }],
                }))
                .image("strips/a.gif", "a: predicted | truth"),
        )
}

#[test]
fn writes_every_file_with_hashes() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("strips")).unwrap();
    let frames: Vec<image::RgbImage> = (0..2).map(|_| image::RgbImage::new(4, 4)).collect();
    write_gif_strip(&dir.path().join("strips/a.gif"), &frames, &frames).unwrap();

    let mut manifest = Manifest::now();
    manifest.run_id = Some("run-1".into());
    manifest.suite = Some(SuiteEntry {
        name: "demo".into(),
        sha256: "ab".repeat(32),
    });
    manifest.models.push(ModelEntry {
        component: "evaluator".into(),
        name: "tiny".into(),
        sha256: "cd".repeat(32),
        folders: Vec::new(),
        files: Vec::new(),
    });
    manifest.seeds.insert("suite".into(), 7);
    let report = report();
    let written = write_report(dir.path(), &report, &manifest).unwrap();
    assert_eq!(written.figures.len(), 2);

    let json = std::fs::read_to_string(&written.json).unwrap();
    let back: Report = serde_json::from_str(&json).unwrap();
    assert_eq!(back, report);

    let md = std::fs::read_to_string(&written.markdown).unwrap();
    assert!(md.contains("![Estimated vs reference](figures/figure_01.svg)"));
    assert!(md.contains("![pick](figures/figure_02.svg)"));
    assert!(
        md.contains("![a: predicted \\| truth](strips/a.gif)") || md.contains("(strips/a.gif)")
    );

    let html = std::fs::read_to_string(&written.html).unwrap();
    assert_eq!(html.matches("<svg ").count(), 2);
    assert!(html.contains("data:image/gif;base64,R0lGOD"));
    assert!(!html.contains("src=\"strips/"), "no external references");

    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&written.manifest).unwrap()).unwrap();
    assert_eq!(manifest["run_id"], "run-1");
    assert_eq!(manifest["seeds"]["suite"], 7);
    let files = manifest["files"].as_array().unwrap();
    let names: Vec<&str> = files.iter().map(|f| f["path"].as_str().unwrap()).collect();
    for expected in [
        "figures/figure_01.svg",
        "figures/figure_02.svg",
        "report.json",
        "report.md",
        "report.html",
        "strips/a.gif",
    ] {
        assert!(names.contains(&expected), "{expected} in {names:?}");
    }
    for file in files {
        let bytes = std::fs::read(dir.path().join(file["path"].as_str().unwrap())).unwrap();
        assert_eq!(file["bytes"], bytes.len() as u64);
        assert_eq!(file["sha256"], hex::encode(Sha256::digest(&bytes)));
    }
}
