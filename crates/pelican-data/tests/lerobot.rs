//! The LeRobot readers against LeRobot itself: the fixtures under fixtures/lerobot/ were
//! written by lerobot 0.4.4 (v3.0) and 0.3.3 (v2.1) with their own writers, AV1 (LeRobot's
//! default, libsvtav1) and H.264, and `expected.json` / `frames.safetensors` hold what
//! `LeRobotDataset` returned when it read them back (tools/fixtures/lerobot/). Rows and episode
//! boundaries must agree exactly; decoded frames within the tolerance stated below.

use std::path::{Path, PathBuf};

use pelican_data::lerobot::{Layout, LeRobotDataset, ReadOptions};
use serde_json::Value;

/// Largest per-channel difference allowed between our decode and LeRobot's (u8 levels).
const FRAME_MAX_DIFF: u8 = 1;
/// Largest mean absolute difference allowed (u8 levels).
const FRAME_MEAN_DIFF: f64 = 0.05;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/lerobot")
        .join(name)
}

fn expected(name: &str) -> Value {
    let text = std::fs::read_to_string(fixture(name).join("expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// LeRobot's decoded frames per key: (u8 data [N, H, W, 3], shape).
fn lerobot_frames(name: &str, key: &str) -> (Vec<u8>, Vec<usize>) {
    let bytes = std::fs::read(fixture(name).join("frames.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let t = st.tensor(key).unwrap();
    (t.data().to_vec(), t.shape().to_vec())
}

/// JSON numbers as the f32 the dataset stores (serde_json's default float parsing may be one
/// f64 ulp off Python's repr; the values are f32, compared exactly as f32).
fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

fn as_f32(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

/// Checks one fixture; returns (max, mean) frame differences over every camera.
fn check(name: &str, layout: Layout, codec: &str) -> (u8, f64) {
    let exp = expected(name);
    let ds = LeRobotDataset::open(&fixture(name).join("dataset")).unwrap();
    assert_eq!(ds.layout(), layout);
    assert_eq!(
        ds.info().codebase_version,
        exp["codebase_version"].as_str().unwrap()
    );
    assert_eq!(ds.info().fps, exp["fps"].as_f64().unwrap());
    for (key, c) in exp["video_codecs"].as_object().unwrap() {
        assert_eq!(
            c.as_str().unwrap(),
            codec,
            "{name}: LeRobot's video {key} is {c}"
        );
    }
    // episode boundaries, exactly
    let eps = exp["episodes"].as_array().unwrap();
    assert_eq!(ds.episodes().len(), eps.len());
    for (e, x) in ds.episodes().iter().zip(eps) {
        assert_eq!(e.index, x["episode_index"].as_u64().unwrap());
        assert_eq!(e.length as u64, x["length"].as_u64().unwrap());
        assert_eq!(
            e.from_index,
            x["from_index"].as_u64().unwrap(),
            "{name} ep {}",
            e.index
        );
        assert_eq!(
            e.to_index,
            x["to_index"].as_u64().unwrap(),
            "{name} ep {}",
            e.index
        );
        let tasks: Vec<&str> = x["tasks"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_str().unwrap())
            .collect();
        assert_eq!(e.tasks, tasks);
    }
    let cameras = ds.info().video_keys();
    assert!(!cameras.is_empty());
    let options = ReadOptions {
        cameras: cameras.clone(),
        finite: vec!["action".into(), "observation.state".into()],
        ..ReadOptions::default()
    };
    let rows = exp["rows"].as_array().unwrap();
    let mut row = 0usize;
    let (mut max, mut sum, mut count) = (0u8, 0f64, 0usize);
    let refs: Vec<(Vec<u8>, Vec<usize>)> =
        cameras.iter().map(|k| lerobot_frames(name, k)).collect();
    for episode in ds.iter_episodes(&options) {
        let episode = episode.unwrap();
        for k in 0..episode.meta.length {
            let x = &rows[row];
            assert_eq!(episode.index[k], x["index"].as_u64().unwrap());
            assert_eq!(episode.meta.index, x["episode_index"].as_u64().unwrap());
            assert_eq!(
                episode.timestamp[k] as f32,
                x["timestamp"].as_f64().unwrap() as f32,
                "{name} row {row}"
            );
            assert_eq!(
                ds.tasks()[&episode.task_index[k]],
                x["task"].as_str().unwrap(),
                "{name} row {row}"
            );
            for col in ["action", "observation.state", "next.success"] {
                assert_eq!(
                    as_f32(episode.columns[col].row(k)),
                    floats(&x[col]),
                    "{name} row {row} column {col}"
                );
            }
            for (c, key) in cameras.iter().enumerate() {
                let (data, shape) = &refs[c];
                let (h, w) = (shape[1], shape[2]);
                let ours = &episode.frames[key][k];
                assert_eq!((ours.width() as usize, ours.height() as usize), (w, h));
                let theirs = &data[row * h * w * 3..(row + 1) * h * w * 3];
                for (a, b) in ours.as_raw().iter().zip(theirs) {
                    let d = a.abs_diff(*b);
                    max = max.max(d);
                    sum += d as f64;
                    count += 1;
                }
            }
            row += 1;
        }
    }
    assert_eq!(row, rows.len(), "{name}: every row LeRobot read");
    let mean = sum / count as f64;
    eprintln!("{name}: frames vs LeRobot's decode: max |diff| {max}, mean {mean:.4} (u8 levels)");
    assert!(max <= FRAME_MAX_DIFF, "{name}: max frame difference {max}");
    assert!(
        mean <= FRAME_MEAN_DIFF,
        "{name}: mean frame difference {mean}"
    );
    (max, mean)
}

#[test]
fn v30_av1_matches_lerobot() {
    check("v30_av1", Layout::V3, "libdav1d");
}

#[test]
fn v30_h264_matches_lerobot() {
    check("v30_h264", Layout::V3, "h264");
}

#[test]
fn v21_av1_matches_lerobot() {
    check("v21_av1", Layout::V2, "libdav1d");
}

#[test]
fn v21_h264_matches_lerobot() {
    check("v21_h264", Layout::V2, "h264");
}

#[test]
fn frames_resize_to_the_model_input() {
    let ds = LeRobotDataset::open(&fixture("v30_av1").join("dataset")).unwrap();
    let key = "observation.images.wrist";
    let native = ds
        .read_episode(
            1,
            &ReadOptions {
                cameras: vec![key.into()],
                ..ReadOptions::default()
            },
        )
        .unwrap();
    let small = ds
        .read_episode(
            1,
            &ReadOptions {
                cameras: vec![key.into()],
                size: Some((32, 24)),
                ..ReadOptions::default()
            },
        )
        .unwrap();
    let (a, b) = (&native.frames[key], &small.frames[key]);
    assert_eq!(a.len(), 7);
    assert_eq!(b.len(), 7);
    assert_eq!((a[0].width(), a[0].height()), (64, 48));
    assert_eq!((b[0].width(), b[0].height()), (32, 24));
    // the half-size frame is the 2x2 average of the native one, up to the filter's weights
    let mut sum = 0.0;
    for (fa, fb) in a.iter().zip(b) {
        for y in 0..24 {
            for x in 0..32 {
                for c in 0..3 {
                    let avg = (0..4)
                        .map(|i| fa.get_pixel(2 * x + i % 2, 2 * y + i / 2)[c] as f64)
                        .sum::<f64>()
                        / 4.0;
                    sum += (avg - fb.get_pixel(x, y)[c] as f64).abs();
                }
            }
        }
    }
    let mean = sum / (7.0 * 24.0 * 32.0 * 3.0);
    assert!(mean < 4.0, "mean difference to the 2x2 average: {mean}");
}

#[test]
fn mapping_puts_lerobot_columns_into_the_unified_layout() {
    use pelican_data::lerobot::Mapping;
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot/ur5e_mapping.toml");
    let mapping = Mapping::read(&path).unwrap();
    let exp = expected("v30_av1");
    let ds = LeRobotDataset::open(&fixture("v30_av1").join("dataset")).unwrap();
    mapping.check(&path, &ds).unwrap();
    let rows = exp["rows"].as_array().unwrap();
    let mut row = 0;
    let mut successes = Vec::new();
    for i in 0..ds.episodes().len() {
        let m = mapping.read_episode(&ds, i, Some((32, 32)), 1e-4).unwrap();
        assert_eq!(m.instruction, rows[row]["task"].as_str().unwrap());
        assert_eq!(m.frames.len(), 1);
        assert_eq!(m.frames[0].len(), m.actions.len());
        assert_eq!((m.frames[0][0].width(), m.frames[0][0].height()), (32, 32));
        for (k, (a, s)) in m.actions.iter().zip(m.states.as_ref().unwrap()).enumerate() {
            let x = &rows[row + k];
            for (unified, col) in [(a, "action"), (s, "observation.state")] {
                let v: Vec<f64> = x[col]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap() as f32 as f64)
                    .collect();
                for j in 0..6 {
                    assert_eq!(unified[j] as f32, v[j] as f32, "{col} joint {j}");
                }
                assert_eq!(unified[6], 0.0, "the UR5e's 7th arm slot stays 0");
                assert!(
                    (unified[7] - (v[6] + 1.5) / 3.0).abs() < 1e-12,
                    "{col} gripper opening"
                );
                assert!(
                    unified[8..].iter().all(|&u| u == 0.0),
                    "hand and right side stay 0"
                );
            }
        }
        // next.success of the last frame: LeRobot's rows say which
        let last = &rows[row + m.actions.len() - 1];
        assert_eq!(
            m.success,
            Some(last["next.success"][0].as_f64().unwrap() == 1.0)
        );
        successes.push(m.success.unwrap());
        row += m.actions.len();
    }
    assert_eq!(successes, [true, false, true]);
}
