//! The HTML report as a person sees it: a generated page is laid out by headless Chromium
//! (Debian package `chromium`), and a script measured in the page checks that every rollout
//! strip's panels are drawn at 256 px or more, nearest neighbour, and that no text of any SVG
//! plot reaches outside its `viewBox` (a label cut at the edge).
//!
//! Without a `chromium` binary on PATH (or at `$PELICAN_CHROMIUM`) the test prints why and
//! passes, unless `PELICAN_REQUIRE_BROWSER` is set (CI sets it, `.ci/run`), which makes a
//! missing browser a failure.

use std::path::{Path, PathBuf};
use std::process::Command;

use image::RgbImage;
use pelican_report::{
    Bar, BarChart, BarGroup, Figure, Interval, Manifest, Report, ScatterPlot, ScatterPoint,
    Section, Table, write_gif_strip, write_report,
};

/// The page's measurements, written into `<pre id="layout">` by [`MEASURE`].
const MEASURE: &str = r#"<script>
(function () {
  const out = { images: [], texts: [], overflow: [], code: 0, backticks: 0 };
  for (const img of document.querySelectorAll("img")) {
    const r = img.getBoundingClientRect();
    out.images.push({ alt: img.alt, width: r.width, height: r.height,
      natural_width: img.naturalWidth, natural_height: img.naturalHeight,
      rendering: getComputedStyle(img).imageRendering });
  }
  for (const svg of document.querySelectorAll("svg")) {
    const vb = svg.viewBox.baseVal;
    for (const t of svg.querySelectorAll("text")) {
      const b = t.getBBox();
      // A rotated label: measure its box in the SVG's coordinates.
      let box = { x: b.x, y: b.y, w: b.width, h: b.height };
      const m = t.getCTM() && svg.getCTM() ? svg.getCTM().inverse().multiply(t.getCTM()) : null;
      if (m) {
        const pts = [[b.x, b.y], [b.x + b.width, b.y], [b.x, b.y + b.height],
                     [b.x + b.width, b.y + b.height]].map(([x, y]) => {
          const p = svg.createSVGPoint(); p.x = x; p.y = y; return p.matrixTransform(m);
        });
        const xs = pts.map(p => p.x), ys = pts.map(p => p.y);
        box = { x: Math.min(...xs), y: Math.min(...ys),
                w: Math.max(...xs) - Math.min(...xs), h: Math.max(...ys) - Math.min(...ys) };
      }
      out.texts.push(t.textContent);
      if (box.x < vb.x - 0.5 || box.y < vb.y - 0.5 || box.x + box.w > vb.x + vb.width + 0.5 ||
          box.y + box.h > vb.y + vb.height + 0.5) {
        out.overflow.push({ text: t.textContent, box: box,
          view_box: [vb.x, vb.y, vb.width, vb.height] });
      }
    }
  }
  out.code = document.querySelectorAll("code").length;
  const body = document.body.cloneNode(true);
  for (const s of body.querySelectorAll("script, pre#layout")) s.remove();
  out.backticks = (body.textContent.match(/`/g) || []).length;
  const pre = document.createElement("pre");
  pre.id = "layout";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
})();
</script>"#;

fn chromium() -> Option<PathBuf> {
    if let Some(path) = std::env::var_os("PELICAN_CHROMIUM") {
        return Some(PathBuf::from(path));
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|dir| ["chromium", "chromium-browser"].map(|name| dir.join(name)))
        .find(|candidate| candidate.is_file())
}

/// A report like `pelican demo`'s: a rollout strip of 64 x 48 frames, a scatter plot with
/// points on the right edge and the top, bar charts with the demo's long method names, and
/// inline code in text, captions and cells.
fn write_sample(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir.join("rollouts")).unwrap();
    let frames = |shade: u8| -> Vec<RgbImage> {
        (0..4)
            .map(|t| {
                RgbImage::from_fn(64, 48, |x, y| {
                    image::Rgb([shade, (x * 4) as u8, (y * 5 + t * 20) as u8])
                })
            })
            .collect()
    };
    write_gif_strip(&dir.join("rollouts/strip_0.gif"), &frames(220), &frames(30)).unwrap();
    let methods = [
        "single sample",
        "random of M",
        "VLM-direct (no rollout)",
        "pelican (world model + evaluator)",
        "evaluator on simulator video (no world model)",
        "oracle best of M",
    ];
    let bars = Figure::Bars(BarChart {
        title: "Best-of-N success by method".into(),
        y_label: "success".into(),
        y_range: (0.0, 1.0),
        series: vec!["success".into()],
        groups: methods
            .iter()
            .enumerate()
            .map(|(i, m)| BarGroup {
                label: (*m).into(),
                bars: vec![Some(Bar {
                    value: 0.15 * i as f64,
                    interval: Some(Interval::new(0.1 * i as f64, 0.2 * i as f64)),
                })],
            })
            .collect(),
    });
    let scaling = Figure::Bars(BarChart {
        title: "Success and seconds per decision against M".into(),
        y_label: "success / seconds (scaled to the slowest)".into(),
        y_range: (0.0, 1.0),
        series: vec!["success".into(), "seconds / max".into()],
        groups: [1, 2, 4, 8, 10]
            .iter()
            .map(|m| BarGroup {
                label: format!("M = {m}"),
                bars: vec![
                    Some(Bar {
                        value: 0.5,
                        interval: None,
                    }),
                    Some(Bar {
                        value: f64::from(*m) / 10.0,
                        interval: None,
                    }),
                ],
            })
            .collect(),
    });
    let point = |label: &str, x: f64, y: f64| ScatterPoint {
        label: label.into(),
        x,
        y,
        x_interval: Some(Interval::new((x - 0.1).max(0.0), (x + 0.1).min(1.0))),
        y_interval: Some(Interval::new((y - 0.1).max(0.0), (y + 0.1).min(1.0))),
    };
    let scatter = Figure::Scatter(ScatterPlot {
        title: "Estimated vs simulator success per checkpoint".into(),
        x_label: "simulator success".into(),
        y_label: "estimated success".into(),
        x_range: (0.0, 1.0),
        y_range: (0.0, 1.0),
        diagonal: true,
        points: vec![
            point("scripted_expert", 1.0, 1.0),
            point("scripted_expert_copy", 1.0, 1.0),
            point("noisy_0.3", 0.9, 0.05),
            point("random_policy", 0.0, 0.0),
            point("scripted_late_grasp", 0.97, 0.6),
        ],
    });
    let report = Report::new("pelican demo report").with_section(
        Section::new("Sample")
            .text("Written by `pelican demo` on task `pick_place`; unpaired ` stays.")
            .table(
                Table::new(["checkpoint", "success"])
                    .with_caption("Rates of `scripted_expert`")
                    .row(["`scripted_expert`", "100.0 %"]),
            )
            .figure(scatter)
            .figure(bars)
            .figure(scaling)
            .strip(
                "rollouts/strip_0.gif",
                "`rollouts/strip_0.gif`: world model (left) beside the simulator (right)",
                ["world model (prediction)", "simulator (ground truth)"],
            ),
    );
    write_report(dir, &report, &Manifest::now()).unwrap().html
}

#[test]
fn report_page_lays_out_strips_at_256_px_and_keeps_plot_text_inside() {
    let Some(browser) = chromium() else {
        assert!(
            std::env::var_os("PELICAN_REQUIRE_BROWSER").is_none(),
            "PELICAN_REQUIRE_BROWSER is set but no chromium is on PATH (apt-get install chromium)"
        );
        println!("skipped: no chromium on PATH (set PELICAN_REQUIRE_BROWSER=1 to require it)");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let html = write_sample(dir.path());
    let page = std::fs::read_to_string(&html).unwrap();
    let measured = page.replacen("</body>", &format!("{MEASURE}</body>"), 1);
    let probe = dir.path().join("probe.html");
    std::fs::write(&probe, measured).unwrap();
    let profile = tempfile::tempdir().unwrap();
    let output = Command::new(&browser)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-dev-shm-usage",
            "--window-size=1280,2000",
            "--virtual-time-budget=5000",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg("--dump-dom")
        .arg(format!("file://{}", probe.display()))
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", browser.display()));
    let dom = String::from_utf8_lossy(&output.stdout);
    let start = dom.find("<pre id=\"layout\">").unwrap_or_else(|| {
        panic!(
            "no layout result in the DOM (status {}):\n{}\n{}",
            output.status,
            dom,
            String::from_utf8_lossy(&output.stderr)
        )
    }) + "<pre id=\"layout\">".len();
    let end = start + dom[start..].find("</pre>").unwrap();
    let json = dom[start..end]
        .replace("&quot;", "\"")
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&amp;", "&");
    let layout: serde_json::Value = serde_json::from_str(&json).unwrap();
    println!("{layout:#}");

    let images = layout["images"].as_array().unwrap();
    assert_eq!(images.len(), 1, "{layout}");
    let strip = &images[0];
    let (w, h) = (
        strip["width"].as_f64().unwrap(),
        strip["height"].as_f64().unwrap(),
    );
    assert_eq!(strip["natural_width"], 130, "{strip}");
    // Each of the two panels (64 px wide, 48 px tall) is drawn at >= 256 px both ways.
    let scale = w / 130.0;
    assert!(
        64.0 * scale >= 256.0 && h >= 256.0,
        "strip laid out at {w} x {h}"
    );
    assert!((h / 48.0 - scale).abs() < 1e-6, "aspect kept: {w} x {h}");
    assert_eq!(strip["rendering"], "pixelated", "{strip}");

    let overflow = layout["overflow"].as_array().unwrap();
    assert!(
        overflow.is_empty(),
        "SVG text outside its viewBox: {overflow:#?}"
    );
    assert!(layout["texts"].as_array().unwrap().len() > 40, "{layout}");
    assert_eq!(
        layout["code"], 5,
        "inline code rendered as <code>: {layout}"
    );
    assert_eq!(
        layout["backticks"], 1,
        "only the unpaired backtick is literal: {layout}"
    );
}
