//! Rasterizer primitives, the skeleton renderer and the PNG / GIF writers.

use pelican_embodiment::layout::UNIFIED_DIM;
use pelican_embodiment::motions::{PANDA_HOME, bimanual_wave, panda_pick};
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_embodiment::render::{GripperState, Part};
use pelican_embodiment::{
    ActionRows, Camera, Canvas, Clamp, Registry, RenderStyle, SkeletonRenderer,
    render_action_video, render_overlay, render_to_dir,
};

fn px(canvas: &Canvas, x: usize, y: usize) -> [u8; 3] {
    let i = (y * canvas.width() as usize + x) * 3;
    let d = canvas.data();
    [d[i], d[i + 1], d[i + 2]]
}

fn registry() -> Registry {
    Registry::load(&bundled_robots_dir()).expect("registry")
}

#[test]
fn line_coverage_has_a_one_pixel_ramp() {
    let mut canvas = Canvas::new(64, 32).expect("canvas");
    canvas.line([10.0, 10.25], [50.0, 10.25], 3.0, [255, 255, 255]);
    assert_eq!(px(&canvas, 30, 10), [255; 3], "on the line");
    assert_eq!(
        px(&canvas, 30, 11),
        [255; 3],
        "0.75 px from the centre line: covered"
    );
    // coverage = 1.5 + 0.5 - d; on black p' = (255 a) >> 8 with a = round(256 coverage)
    assert_eq!(
        px(&canvas, 30, 9),
        [191; 3],
        "d = 1.25 -> coverage 0.75, a = 192"
    );
    assert_eq!(
        px(&canvas, 30, 12),
        [63; 3],
        "d = 1.75 -> coverage 0.25, a = 64"
    );
    assert_eq!(px(&canvas, 30, 13), [0; 3], "beyond the ramp");
    // round cap: d = |(1, -0.25)| = 1.0308 -> coverage 0.969 -> a = 248 -> 247
    assert_eq!(px(&canvas, 51, 10), [247; 3]);
    // a steep line is scanned by columns and must give the transposed coverage
    let mut steep = Canvas::new(32, 64).expect("canvas");
    steep.line([10.25, 10.0], [10.25, 50.0], 3.0, [255, 255, 255]);
    for (x, v) in [(10, 255), (11, 255), (9, 191), (12, 63), (13, 0)] {
        assert_eq!(px(&steep, x, 30), [v; 3], "column {x}");
    }
    assert_eq!(px(&canvas, 52, 10), [0; 3]);
}

#[test]
fn disc_is_symmetric_and_antialiased() {
    let mut canvas = Canvas::new(32, 32).expect("canvas");
    canvas.disc(16.0, 16.0, 4.0, [200, 100, 50]);
    assert_eq!(px(&canvas, 16, 16), [200, 100, 50]);
    assert_eq!(
        px(&canvas, 20, 16),
        [100, 50, 25],
        "d = 4 -> coverage 0.5, a = 128"
    );
    for (dx, dy) in [(3, 2), (2, 3)] {
        assert_eq!(px(&canvas, 16 + dx, 16 + dy), px(&canvas, 16 - dx, 16 - dy));
    }
    assert_eq!(px(&canvas, 21, 16), [0; 3]);
}

#[test]
fn clear_restores_black_after_random_primitives() {
    let mut canvas = Canvas::new(97, 61).expect("canvas");
    let mut state = 12345u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 33) as f32 / (1u64 << 31) as f32) * 140.0 - 20.0
    };
    for frame in 0..20 {
        for _ in 0..15 {
            canvas.line(
                [next(), next()],
                [next(), next()],
                1.0 + (frame % 4) as f32,
                [255, 10, 20],
            );
            canvas.disc(next(), next(), 0.5 + (frame % 6) as f32, [1, 255, 3]);
        }
        assert!(canvas.data().iter().any(|&v| v != 0), "something was drawn");
        canvas.clear();
        assert!(
            canvas.data().iter().all(|&v| v == 0),
            "frame {frame}: dirty tracking missed pixels"
        );
    }
}

#[test]
fn gripper_state_thresholds() {
    assert_eq!(GripperState::from_opening(0.0), GripperState::Closed);
    assert_eq!(GripperState::from_opening(0.249), GripperState::Closed);
    assert_eq!(GripperState::from_opening(0.25), GripperState::Transitional);
    assert_eq!(GripperState::from_opening(0.75), GripperState::Transitional);
    assert_eq!(GripperState::from_opening(0.751), GripperState::Open);
}

fn count(frame: &image::RgbImage, colour: [u8; 3]) -> usize {
    frame.pixels().filter(|p| p.0 == colour).count()
}

#[test]
fn panda_frames_are_deterministic_and_coloured_by_opening() {
    let reg = registry();
    let panda = reg.get("franka_panda").expect("panda");
    let camera = panda.camera("front").expect("camera");
    let style = RenderStyle::for_size(camera.width(), camera.height());
    let mut open = PANDA_HOME.to_vec();
    let mut closed = open.clone();
    closed[7] = 0.0;
    let mut half = open.clone();
    half[7] = 0.02;
    open[7] = 0.04;
    let rows = vec![open, half, closed];
    let frames = render_action_video(panda, camera, ActionRows::Native(&rows), Clamp::Reject)
        .expect("render");
    let again = render_action_video(panda, camera, ActionRows::Native(&rows), Clamp::Reject)
        .expect("render");
    assert_eq!(frames, again, "deterministic");
    assert_eq!(frames[0].dimensions(), (640, 480));
    let states = [(style.open, 0), (style.transitional, 1), (style.closed, 2)];
    for (colour, k) in states {
        assert!(
            count(&frames[k], colour) > 10,
            "frame {k} shows its gripper state"
        );
        for (other, j) in states {
            if j != k {
                assert_eq!(
                    count(&frames[k], other),
                    0,
                    "frame {k} has no {other:?} pixels"
                );
            }
        }
    }
    assert!(count(&frames[0], style.left_arm) > 100, "arm edges");
    assert_eq!(
        count(&frames[0], style.right_arm),
        0,
        "single-arm robot on the left side"
    );
}

#[test]
fn joint_discs_sit_on_projected_link_origins() {
    let reg = registry();
    let panda = reg.get("franka_panda").expect("panda");
    let camera = panda.camera("front").expect("camera");
    let style = RenderStyle::for_size(camera.width(), camera.height());
    let mut renderer = SkeletonRenderer::new(panda, camera, style.clone());
    let mut canvas = Canvas::new(camera.width(), camera.height()).expect("canvas");
    renderer
        .render_native(&PANDA_HOME, &mut canvas)
        .expect("render");
    let link4 = panda.model().link_index("panda_link4").expect("link4");
    assert_eq!(
        renderer.parts()[link4],
        Part::Arm(pelican_embodiment::Side::Left)
    );
    let poses = panda.model().forward(&PANDA_HOME).expect("fk");
    let t = poses[link4].translation.vector;
    let [u, v] = camera.project(&[[t.x, t.y, t.z]])[0].expect("in front of the camera");
    assert_eq!(
        px(&canvas, u.round() as usize, v.round() as usize),
        style.joint
    );
    let finger = panda.model().link_index("panda_finger1").expect("finger");
    assert_eq!(
        renderer.parts()[finger],
        Part::Gripper(pelican_embodiment::Side::Left)
    );
}

#[test]
fn bimanual_robot_draws_both_arms() {
    let reg = registry();
    let piper = reg.get("piper_bimanual").expect("piper");
    let camera = piper.camera("front").expect("camera");
    let style = RenderStyle::for_size(camera.width(), camera.height());
    let rows = bimanual_wave(piper, 8).expect("motion");
    let frames = render_action_video(piper, camera, ActionRows::Unified(&rows), Clamp::Reject)
        .expect("render");
    assert_eq!(frames.len(), 8);
    for frame in &frames {
        assert!(count(frame, style.left_arm) > 50 && count(frame, style.right_arm) > 50);
    }
    let mut bad = rows[0];
    bad[6] = 0.1; // 7th arm slot of a 6-DoF arm
    let err =
        render_action_video(piper, camera, ActionRows::Unified(&[bad]), Clamp::Reject).unwrap_err();
    assert!(err.to_string().contains("left.arm[6]"), "{err}");
    assert_eq!(rows[0].len(), UNIFIED_DIM);
}

#[test]
fn points_behind_the_camera_are_not_drawn() {
    let reg = registry();
    let panda = reg.get("franka_panda").expect("panda");
    // camera 3 m in front of the robot looking away from it
    let camera: Camera = serde_json::from_value(serde_json::json!({
        "fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480,
        "T_cam": [0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.5, 1.0, 0.0, 0.0, -3.0, 0.0, 0.0, 0.0, 1.0]
    }))
    .expect("camera");
    let frames = render_action_video(
        panda,
        &camera,
        ActionRows::Native(&[PANDA_HOME.to_vec()]),
        Clamp::Reject,
    )
    .expect("render");
    assert!(frames[0].as_raw().iter().all(|&v| v == 0));
}

#[test]
fn overlay_keeps_the_background_away_from_the_skeleton() {
    let reg = registry();
    let panda = reg.get("franka_panda").expect("panda");
    let camera = panda.camera("front").expect("camera");
    let background = image::RgbImage::from_pixel(640, 480, image::Rgb([10, 20, 30]));
    let rows = vec![PANDA_HOME.to_vec()];
    let out = render_overlay(
        panda,
        camera,
        ActionRows::Native(&rows),
        std::slice::from_ref(&background),
        Clamp::Reject,
    )
    .expect("overlay");
    let plain = render_action_video(panda, camera, ActionRows::Native(&rows), Clamp::Reject)
        .expect("render");
    for (o, p) in out[0].pixels().zip(plain[0].pixels()) {
        if p.0 == [0, 0, 0] {
            assert_eq!(o.0, [10, 20, 30]);
        }
    }
    assert!(out[0].pixels().filter(|p| p.0 != [10, 20, 30]).count() > 500);
    let err =
        render_overlay(panda, camera, ActionRows::Native(&rows), &[], Clamp::Reject).unwrap_err();
    assert!(err.to_string().contains("backgrounds"), "{err}");
}

#[test]
fn render_to_dir_writes_png_frames_and_a_gif() {
    let reg = registry();
    let panda = reg.get("franka_panda").expect("panda");
    let camera = panda.camera("front").expect("camera");
    let rows: Vec<Vec<f64>> = panda_pick(panda)
        .expect("pick")
        .rows
        .into_iter()
        .step_by(10)
        .collect();
    let dir = tempfile::tempdir().expect("tempdir");
    let out = render_to_dir(
        panda,
        camera,
        ActionRows::Native(&rows),
        Clamp::Reject,
        dir.path(),
        10.0,
    )
    .expect("write");
    assert_eq!(out.frames.len(), rows.len());
    let expected = render_action_video(panda, camera, ActionRows::Native(&rows), Clamp::Reject)
        .expect("render");
    let png = image::open(&out.frames[1]).expect("png").to_rgb8();
    assert_eq!(png, expected[1], "PNG is lossless");
    let file = std::fs::File::open(&out.gif).expect("gif");
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(file).expect("gif header");
    assert_eq!((decoder.width(), decoder.height()), (640, 480));
    let mut frames = 0;
    while decoder.read_next_frame().expect("gif frame").is_some() {
        frames += 1;
    }
    assert_eq!(frames, rows.len());
    let err = render_to_dir(
        panda,
        camera,
        ActionRows::Native(&rows),
        Clamp::Reject,
        dir.path(),
        0.0,
    )
    .unwrap_err();
    assert!(err.to_string().contains("fps"), "{err}");
}

/// Brute-force coverage of every pixel: clamp(r + 0.5 - distance to the segment, 0, 1).
fn reference_coverage(x: f64, y: f64, a: [f64; 2], b: [f64; 2], radius: f64) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let t = (((x - a[0]) * dx + (y - a[1]) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
    let (px, py) = (a[0] + t * dx - x, a[1] + t * dy - y);
    (radius + 0.5 - (px * px + py * py).sqrt()).clamp(0.0, 1.0)
}

#[test]
fn lines_match_brute_force_coverage_in_every_direction() {
    let mut state = 99u64;
    let mut next = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 33) as f64 / (1u64 << 31) as f64
    };
    for case in 0..60 {
        let a = [next() * 90.0 - 5.0, next() * 70.0 - 5.0];
        let b = [next() * 90.0 - 5.0, next() * 70.0 - 5.0];
        let width = 1.0 + (case % 5) as f64;
        let mut canvas = Canvas::new(80, 60).expect("canvas");
        canvas.line(
            [a[0] as f32, a[1] as f32],
            [b[0] as f32, b[1] as f32],
            width as f32,
            [255, 255, 255],
        );
        for y in 0..60 {
            for x in 0..80 {
                let expected =
                    (255.0 * reference_coverage(x as f64, y as f64, a, b, width / 2.0)).floor();
                let got = f64::from(px(&canvas, x, y)[0]);
                assert!(
                    (got - expected).abs() <= 2.0,
                    "case {case} ({a:?} -> {b:?}, width {width}) pixel ({x}, {y}): {got} vs {expected}"
                );
            }
        }
    }
}
