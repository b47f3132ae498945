//! Action-video rendering speed (report Sec. 3.2 rasterizer) against a pinocchio + OpenCV
//! baseline doing the same work (tools/fixtures/embodiment/bench_render_baseline.py), run on
//! the same machine by this bench. Prints frames per second per core (one thread each) and
//! the ratio for 480x640 videos of the Panda pick and the bimanual Piper robot.
//!
//! `cargo bench -p pelican-embodiment --bench render`
//! Python: `$PELICAN_BENCH_PYTHON` or `/work/venvs/embodiment/bin/python` (pins in
//! tools/fixtures/embodiment/requirements.txt); without it only the Rust figures print.
//! `PELICAN_BENCH_KEEP=1` keeps the workload JSON and the baseline's last frame (PNG).

use std::path::{Path, PathBuf};
use std::process::Command;

use pelican_embodiment::layout::{GRIPPER_OFFSET, SlotTarget};
use pelican_embodiment::motions::{bimanual_wave, panda_pick};
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_embodiment::render::Part;
use pelican_embodiment::{Canvas, Clamp, Registry, RenderStyle, Robot, Side, SkeletonRenderer};
use serde_json::json;

const FRAMES_RUST: usize = 20_000;
const FRAMES_PYTHON: usize = 2_000;

fn part_name(part: Part) -> String {
    match part {
        Part::Base => "base".into(),
        Part::Arm(side) => format!("{}_arm", side.name()),
        Part::Gripper(side) => format!("gripper_{}", side.name()),
    }
}

fn workload(
    robot: &Robot,
    rows: &[Vec<f64>],
    renderer: &SkeletonRenderer<'_>,
    style: &RenderStyle,
) -> serde_json::Value {
    let model = robot.model();
    let parts = renderer.parts();
    let mut grippers = serde_json::Map::new();
    for side in [Side::Left, Side::Right] {
        if let Some(SlotTarget::Gripper {
            actuated,
            closed,
            open,
        }) = robot.mapping().slot(side.offset() + GRIPPER_OFFSET)
        {
            grippers.insert(
                side.name().into(),
                json!({"index": actuated, "closed": closed, "open": open}),
            );
        }
    }
    json!({
        "urdf": robot.urdf_path().canonicalize().unwrap_or_else(|_| robot.urdf_path().to_path_buf()),
        "joints": model.actuated_joint_names(),
        "links": model.link_names(),
        "camera": robot.camera("front").expect("front camera").spec(),
        "rows": rows,
        "frames": FRAMES_PYTHON,
        "edges": renderer.edges().iter().map(|&(a, b)| json!([a, b, part_name(parts[b])])).collect::<Vec<_>>(),
        "discs": renderer.discs().iter().map(|&l| json!([l, part_name(parts[l])])).collect::<Vec<_>>(),
        "grippers": grippers,
        "style": {
            "line_width": style.line_width,
            "disc_radius": style.disc_radius,
            "colours": {
                "base": style.base, "left_arm": style.left_arm, "right_arm": style.right_arm,
                "joint": style.joint, "closed": style.closed, "transitional": style.transitional,
                "open": style.open,
            }
        }
    })
}

fn python() -> Option<PathBuf> {
    let path = std::env::var_os("PELICAN_BENCH_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/work/venvs/embodiment/bin/python"));
    path.exists().then_some(path)
}

/// Baseline frames per second per core: (full frames, FK + projection only).
fn run_baseline(python: &Path, work: &Path, png: &Path) -> Option<(f64, f64)> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tools/fixtures/embodiment/bench_render_baseline.py");
    let out = Command::new(python)
        .arg(script)
        .arg(work)
        .arg(png)
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!("baseline failed: {}", String::from_utf8_lossy(&out.stderr));
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    Some((v["fps"].as_f64()?, v["geometry_fps"].as_f64()?))
}

/// CPU time of this thread [s] (Linux schedstat, nanoseconds on CPU), so that frames per second
/// per core do not depend on other load on the machine; wall clock elsewhere.
fn thread_cpu_seconds() -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .map(|ns| ns as f64 * 1e-9)
        .unwrap_or_else(|| {
            static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
            START
                .get_or_init(std::time::Instant::now)
                .elapsed()
                .as_secs_f64()
        })
}

/// Intersection over union of the non-black pixels of two frames.
fn mask_iou(a: &[u8], b: &[u8]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (pa, pb) in a.chunks_exact(3).zip(b.chunks_exact(3)) {
        let (ma, mb) = (pa.iter().any(|&v| v > 0), pb.iter().any(|&v| v > 0));
        inter += usize::from(ma && mb);
        union += usize::from(ma || mb);
    }
    inter as f64 / union.max(1) as f64
}

fn main() {
    let registry = Registry::load(&bundled_robots_dir()).expect("registry");
    let tmp = std::env::temp_dir().join(format!("pelican-render-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("tmp dir");
    let python = python();
    let panda = registry.get("franka_panda").expect("panda");
    let piper = registry.get("piper_bimanual").expect("piper");
    let panda_rows = panda_pick(panda).expect("pick").rows;
    let piper_rows = piper
        .mapping()
        .unpack(
            piper.model(),
            &bimanual_wave(piper, 60).expect("wave"),
            Clamp::Reject,
        )
        .expect("unpack");
    println!(
        "action-video rendering, 480x640, one thread each; frames per second per core from thread CPU time"
    );
    for (robot, rows) in [(panda, panda_rows), (piper, piper_rows)] {
        let camera = robot.camera("front").expect("camera");
        let style = RenderStyle::for_size(camera.width(), camera.height());
        let mut renderer = SkeletonRenderer::new(robot, camera, style.clone());
        let mut canvas = Canvas::new(camera.width(), camera.height()).expect("canvas");
        for row in rows.iter().take(5) {
            renderer.render_native(row, &mut canvas).expect("render");
        }
        let start = thread_cpu_seconds();
        let mut checksum = 0u64;
        for k in 0..FRAMES_RUST {
            renderer
                .render_native(&rows[k % rows.len()], &mut canvas)
                .expect("render");
            checksum =
                checksum.wrapping_add(u64::from(canvas.data()[(k * 7919) % canvas.data().len()]));
        }
        let rust_fps = FRAMES_RUST as f64 / (thread_cpu_seconds() - start);
        let start = thread_cpu_seconds();
        for k in 0..FRAMES_RUST {
            let pixels = renderer
                .project_native(&rows[k % rows.len()])
                .expect("project");
            checksum = checksum.wrapping_add(u64::from(pixels[k % pixels.len()].is_some()));
        }
        let rust_geometry_fps = FRAMES_RUST as f64 / (thread_cpu_seconds() - start);
        renderer
            .render_native(rows.last().expect("rows"), &mut canvas)
            .expect("render");
        println!("{} (checksum {checksum})", robot.name());
        let _ = pelican_embodiment::write_png(
            &tmp.join(format!("{}_rust.png", robot.name())),
            &canvas.to_image(),
        );
        println!(
            "  rust              full frame {rust_fps:>9.0} fps   FK + projection {rust_geometry_fps:>9.0} fps"
        );
        let Some(py) = python.as_deref() else {
            println!("  baseline skipped (no Python with pinocchio + OpenCV)");
            continue;
        };
        let work = tmp.join(format!("{}.json", robot.name()));
        let png = tmp.join(format!("{}_baseline.png", robot.name()));
        std::fs::write(&work, workload(robot, &rows, &renderer, &style).to_string())
            .expect("write workload");
        match run_baseline(py, &work, &png) {
            Some((py_fps, py_geometry_fps)) => {
                let iou = image::open(&png)
                    .map(|im| mask_iou(canvas.data(), im.to_rgb8().as_raw()))
                    .unwrap_or(f64::NAN);
                println!(
                    "  pinocchio+OpenCV  full frame {py_fps:>9.0} fps   FK + projection {py_geometry_fps:>9.0} fps"
                );
                println!(
                    "  ratio             full frame {:>8.1}x     FK + projection {:>8.1}x   (last-frame drawn-pixel IoU {iou:.3})",
                    rust_fps / py_fps,
                    rust_geometry_fps / py_geometry_fps
                );
            }
            None => println!("  baseline failed"),
        }
    }
    if std::env::var_os("PELICAN_BENCH_KEEP").is_some() {
        println!("workloads and baseline frames kept in {}", tmp.display());
    } else {
        let _ = std::fs::remove_dir_all(&tmp);
    }
}
