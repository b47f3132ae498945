//! The v3.0 writer: what it writes reads back exactly (our reader), loads in LeRobot itself
//! (fixtures/lerobot/roundtrip/: a dataset this writer produced, `expected.json` and
//! `frames.safetensors` what lerobot 0.4.4's `LeRobotDataset` read from it, recorded by
//! tools/fixtures/lerobot/gen_lerobot_fixtures.py --roundtrip), and a failed export leaves
//! nothing behind.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use image::RgbImage;
use pelican_data::lerobot::{
    CameraFeature, EncodeOptions, EpisodeInput, LeRobotDataset, LeRobotWriter, NumericDtype,
    NumericFeature, ReadOptions, VideoCodec, WriterSpec,
};
use serde_json::Value;

const CAMERA: &str = "observation.images.front";
const LENGTHS: [usize; 3] = [5, 3, 6];
const TASKS: [&str; 2] = ["put the red cube on the plate", "stack the cubes"];
const JOINTS: usize = 7;
/// Smallest PSNR (dB) of the exported frames against their source, H.264 at crf 18.
const MIN_PSNR_DB: f64 = 30.0;

fn roundtrip_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot/roundtrip")
}

fn spec(codec: VideoCodec) -> WriterSpec {
    let num = |name: &str, width: usize, dtype| NumericFeature {
        name: name.to_string(),
        width,
        names: (width > 1).then(|| (0..width).map(|j| format!("joint_{j}")).collect()),
        dtype,
    };
    WriterSpec {
        fps: 4,
        robot_type: Some("franka_panda".into()),
        features: vec![
            num("action", JOINTS, NumericDtype::Float32),
            num("observation.state", JOINTS, NumericDtype::Float32),
            num("pelican.q", 1, NumericDtype::Float32),
            num("next.success", 1, NumericDtype::Bool),
        ],
        cameras: vec![CameraFeature {
            key: CAMERA.into(),
            width: 64,
            height: 48,
        }],
        episode_fields: vec!["success".into(), "seed".into()],
        encode: EncodeOptions {
            codec,
            ..EncodeOptions::default()
        },
        info_extra: BTreeMap::new(),
    }
}

fn value(e: usize, t: usize, j: usize) -> f32 {
    ((0.31 * t as f64 + 0.7 * j as f64 + e as f64).sin() * 1.5) as f32
}

fn frame(e: usize, t: usize) -> RgbImage {
    RgbImage::from_fn(64, 48, |x, y| {
        let inside =
            (x as usize).abs_diff(8 + 6 * t + 5 * e) < 6 && (y as usize).abs_diff(20 + 2 * t) < 6;
        if inside {
            image::Rgb([220, 50 + 60 * e as u8, 40])
        } else {
            image::Rgb([(40 + 2 * x) as u8, (50 + 3 * y) as u8, 100 + 40 * e as u8])
        }
    })
}

struct Ep {
    task: &'static str,
    columns: BTreeMap<String, Vec<f32>>,
    frames: BTreeMap<String, Vec<RgbImage>>,
    fields: BTreeMap<String, f64>,
}

fn episodes() -> Vec<Ep> {
    LENGTHS
        .iter()
        .enumerate()
        .map(|(e, &n)| {
            let mut columns = BTreeMap::new();
            columns.insert(
                "action".to_string(),
                (0..n)
                    .flat_map(|t| (0..JOINTS).map(move |j| value(e, t + 1, j)))
                    .collect(),
            );
            columns.insert(
                "observation.state".to_string(),
                (0..n)
                    .flat_map(|t| (0..JOINTS).map(move |j| value(e, t, j)))
                    .collect(),
            );
            columns.insert(
                "pelican.q".to_string(),
                (0..n).map(|t| 0.1 * t as f32 + 0.25 * e as f32).collect(),
            );
            let success = e != 1;
            columns.insert(
                "next.success".to_string(),
                (0..n)
                    .map(|t| f32::from(u8::from(success && t == n - 1)))
                    .collect(),
            );
            let frames =
                BTreeMap::from([(CAMERA.to_string(), (0..n).map(|t| frame(e, t)).collect())]);
            let fields = BTreeMap::from([
                ("success".to_string(), f64::from(u8::from(success))),
                ("seed".to_string(), 1000.0 + e as f64),
            ]);
            Ep {
                task: TASKS[e % 2],
                columns,
                frames,
                fields,
            }
        })
        .collect()
}

fn write(dir: &Path, codec: VideoCodec) -> PathBuf {
    let mut w = LeRobotWriter::create(dir, spec(codec)).unwrap();
    for ep in episodes() {
        w.add_episode(&EpisodeInput {
            task: ep.task,
            length: ep.columns["pelican.q"].len(),
            columns: &ep.columns,
            frames: &ep.frames,
            fields: &ep.fields,
        })
        .unwrap();
    }
    w.finish().unwrap()
}

fn psnr(a: &[u8], b: &[u8]) -> f64 {
    let mse = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

/// Our reading of a written dataset agrees with what was written.
fn check_readback(dir: &Path) {
    let ds = LeRobotDataset::open(dir).unwrap();
    assert_eq!(ds.info().codebase_version, "v3.0");
    let inputs = episodes();
    assert_eq!(ds.episodes().len(), inputs.len());
    let mut from = 0u64;
    for (i, ep) in inputs.iter().enumerate() {
        let n = LENGTHS[i];
        let meta = &ds.episodes()[i];
        assert_eq!(
            (meta.from_index, meta.to_index, meta.length),
            (from, from + n as u64, n)
        );
        assert_eq!(meta.tasks, [ep.task]);
        assert_eq!(meta.fields["success"], ep.fields["success"]);
        assert_eq!(meta.fields["seed"], ep.fields["seed"]);
        let read = ds
            .read_episode(
                i,
                &ReadOptions {
                    cameras: vec![CAMERA.into()],
                    ..ReadOptions::default()
                },
            )
            .unwrap();
        for (name, values) in &ep.columns {
            let ours: Vec<f32> = read.columns[name]
                .values
                .iter()
                .map(|&v| v as f32)
                .collect();
            assert_eq!(&ours, values, "episode {i} column {name}");
        }
        for (k, (got, want)) in read.frames[CAMERA]
            .iter()
            .zip(&ep.frames[CAMERA])
            .enumerate()
        {
            let p = psnr(got.as_raw(), want.as_raw());
            assert!(p > MIN_PSNR_DB, "episode {i} frame {k}: PSNR {p:.1} dB");
        }
        from += n as u64;
    }
}

#[test]
fn h264_export_reads_back_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write(&tmp.path().join("out"), VideoCodec::H264);
    check_readback(&dir);
    // nothing else beside it
    let names: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["out"]);
}

#[test]
fn av1_export_reads_back_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = write(&tmp.path().join("out"), VideoCodec::Av1);
    check_readback(&dir);
    let info: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("meta/info.json")).unwrap())
            .unwrap();
    assert_eq!(info["features"][CAMERA]["info"]["video.codec"], "av1");
}

#[test]
fn lerobot_loads_what_pelican_wrote() {
    let dir = roundtrip_dir();
    let exp: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap();
    assert_eq!(exp["lerobot"], "0.4.4");
    assert_eq!(exp["codebase_version"], "v3.0");
    let inputs = episodes();
    // episode boundaries and tasks, exactly
    let eps = exp["episodes"].as_array().unwrap();
    assert_eq!(eps.len(), LENGTHS.len());
    let mut from = 0;
    for (i, e) in eps.iter().enumerate() {
        assert_eq!(e["length"].as_u64().unwrap() as usize, LENGTHS[i]);
        assert_eq!(e["from_index"].as_u64().unwrap(), from);
        assert_eq!(e["to_index"].as_u64().unwrap(), from + LENGTHS[i] as u64);
        assert_eq!(e["tasks"][0], inputs[i].task);
        from += LENGTHS[i] as u64;
    }
    // every row LeRobot returned, exactly
    let rows = exp["rows"].as_array().unwrap();
    assert_eq!(rows.len(), LENGTHS.iter().sum::<usize>());
    let bytes = std::fs::read(dir.join("frames.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let theirs = st.tensor(CAMERA).unwrap();
    assert_eq!(theirs.shape(), [rows.len(), 48, 64, 3]);
    let ours = LeRobotDataset::open(&dir.join("dataset")).unwrap();
    let size = 48 * 64 * 3;
    let mut r = 0;
    for (i, ep) in inputs.iter().enumerate() {
        let read = ours
            .read_episode(
                i,
                &ReadOptions {
                    cameras: vec![CAMERA.into()],
                    ..ReadOptions::default()
                },
            )
            .unwrap();
        for t in 0..LENGTHS[i] {
            let x = &rows[r];
            assert_eq!(x["episode_index"].as_u64().unwrap() as usize, i);
            assert_eq!(x["frame_index"].as_u64().unwrap() as usize, t);
            assert_eq!(x["timestamp"].as_f64().unwrap() as f32, t as f32 / 4.0);
            assert_eq!(x["task"], ep.task);
            for name in ["action", "observation.state", "pelican.q", "next.success"] {
                let w = ep.columns[name].len() / LENGTHS[i];
                let want = &ep.columns[name][t * w..(t + 1) * w];
                let got: Vec<f32> = x[name]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_f64().unwrap() as f32)
                    .collect();
                assert_eq!(got, want, "row {r} column {name}");
            }
            // LeRobot's decode of the committed file against ours, and against the source
            let lerobot = &theirs.data()[r * size..(r + 1) * size];
            let max = lerobot
                .iter()
                .zip(read.frames[CAMERA][t].as_raw())
                .map(|(a, b)| a.abs_diff(*b))
                .max()
                .unwrap();
            assert!(
                max <= 1,
                "row {r}: LeRobot's frame differs from ours by {max}"
            );
            let p = psnr(lerobot, ep.frames[CAMERA][t].as_raw());
            assert!(
                p > MIN_PSNR_DB,
                "row {r}: PSNR {p:.1} dB against the source"
            );
            r += 1;
        }
    }
}

#[test]
fn refused_episode_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().unwrap();
    let target = tmp.path().join("out");
    let mut inputs = episodes();
    inputs[1].columns.get_mut("action").unwrap()[2 * JOINTS + 4] = f32::NAN;
    let mut w = LeRobotWriter::create(&target, spec(VideoCodec::H264)).unwrap();
    let mut errors = Vec::new();
    for ep in &inputs {
        let r = w.add_episode(&EpisodeInput {
            task: ep.task,
            length: ep.columns["pelican.q"].len(),
            columns: &ep.columns,
            frames: &ep.frames,
            fields: &ep.fields,
        });
        if let Err(e) = r {
            errors.push(e.to_string());
            break;
        }
    }
    drop(w);
    assert_eq!(errors.len(), 1);
    assert!(
        errors[0].contains("episode 1")
            && errors[0].contains("`action`")
            && errors[0].contains("frame 2, element 4"),
        "{}",
        errors[0]
    );
    assert_eq!(
        std::fs::read_dir(tmp.path()).unwrap().count(),
        0,
        "no partial folder left"
    );
}

#[test]
fn shapes_and_targets_are_checked() {
    let tmp = tempfile::tempdir().unwrap();
    std::fs::create_dir(tmp.path().join("exists")).unwrap();
    let msg = LeRobotWriter::create(&tmp.path().join("exists"), spec(VideoCodec::H264))
        .unwrap_err()
        .to_string();
    assert!(msg.contains("already exists"), "{msg}");
    let mut w = LeRobotWriter::create(&tmp.path().join("out"), spec(VideoCodec::H264)).unwrap();
    let mut ep = episodes().remove(0);
    ep.frames.get_mut(CAMERA).unwrap().pop();
    let msg = w
        .add_episode(&EpisodeInput {
            task: ep.task,
            length: 5,
            columns: &ep.columns,
            frames: &ep.frames,
            fields: &ep.fields,
        })
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains(CAMERA) && msg.contains("4 frames for an episode of length 5"),
        "{msg}"
    );
    let mut ep = episodes().remove(0);
    ep.columns.get_mut("observation.state").unwrap().pop();
    let msg = w
        .add_episode(&EpisodeInput {
            task: ep.task,
            length: 5,
            columns: &ep.columns,
            frames: &ep.frames,
            fields: &ep.fields,
        })
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("observation.state") && msg.contains("expected shape [5, 7]"),
        "{msg}"
    );
}

/// Writes the dataset of fixtures/lerobot/roundtrip/dataset (run by hand, then
/// `gen_lerobot_fixtures.py --roundtrip` records LeRobot's reading of it).
#[test]
#[ignore = "writes the committed round-trip fixture"]
fn write_roundtrip_fixture() {
    let target = roundtrip_dir().join("dataset");
    if target.exists() {
        std::fs::remove_dir_all(&target).unwrap();
    }
    write(&target, VideoCodec::H264);
}

#[test]
fn episodes_v1_exports_as_lerobot_v30() {
    use pelican_data::Checklist;
    use pelican_data::episodes::{
        DatasetWriter, EpisodeRecord, Manifest, ManifestTask, UNIFIED_DIM,
    };
    use pelican_data::lerobot::{episodes_to_lerobot, slot_name};
    const F: usize = 5;
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("episodes");
    let n = 3;
    let mut writer = DatasetWriter::create(&src, n, F, 16, 16, 2).unwrap();
    let frames_of = |i: usize, k: u8| -> Vec<RgbImage> {
        (0..F)
            .map(|t| {
                RgbImage::from_fn(16, 16, |x, y| {
                    image::Rgb([(8 * x) as u8 + k, (8 * y) as u8, (40 * i + 20 * t) as u8])
                })
            })
            .collect()
    };
    let unified_of = |i: usize| -> Vec<[f64; UNIFIED_DIM]> {
        (0..F)
            .map(|t| {
                let mut row = [0.0; UNIFIED_DIM];
                for (s, v) in row.iter_mut().enumerate().take(8) {
                    *v = f64::from(value(i, t, s));
                }
                row
            })
            .collect()
    };
    for i in 0..n {
        let joints: Vec<Vec<f64>> = (0..F)
            .map(|t| vec![t as f64 * 0.5, i as f64 - 0.25])
            .collect();
        let (rgb, video) = (frames_of(i, 0), frames_of(i, 30));
        writer
            .write(
                i,
                &EpisodeRecord {
                    seed: 77 + i as u64,
                    policy: (i % 2) as u32,
                    policy_name: ["a", "b"][i % 2],
                    rgb: &rgb,
                    action_video: &video,
                    joints: &joints,
                    unified: &unified_of(i),
                    success: i != 1,
                    progress: if i != 1 { 4 } else { 2 },
                    valid: 1,
                },
            )
            .unwrap();
    }
    writer
        .finish(Manifest {
            format: String::new(),
            task: ManifestTask {
                name: "pick".into(),
                instruction: "pick up the cube".into(),
                checklist: Checklist::default(),
            },
            robot: "franka_panda".into(),
            camera: "tabletop".into(),
            camera_spec: None,
            width: 16,
            height: 16,
            frames: F,
            fps: Some(4.0),
            split: Some("test".into()),
            seeds: Some([77, 80]),
            policies: vec!["a".into(), "b".into()],
            episodes: 0,
            successes: 0,
            generator: "pelican-data tests".into(),
            // as `pelican imagine --evaluator` records them
            extra: serde_json::json!({"evaluator_scores": [
                {"q": 0.9, "p": 1.0, "a": 0.95, "u": 0.92},
                {"q": 0.1, "p": 0.5, "a": 0.8, "u": 0.3},
                {"q": 0.7, "p": 0.75, "a": 0.9, "u": 0.66},
            ]})
            .as_object()
            .unwrap()
            .clone(),
        })
        .unwrap();
    let out = tmp.path().join("lerobot");
    let summary = episodes_to_lerobot(&src, &out, EncodeOptions::default(), None).unwrap();
    assert_eq!((summary.episodes, summary.frames), (3, 15));
    let ds = LeRobotDataset::open(&out).unwrap();
    assert_eq!(ds.info().robot_type.as_deref(), Some("franka_panda"));
    assert_eq!(
        ds.info().features["action"].name_list().unwrap()[7],
        slot_name(7)
    );
    assert_eq!(
        ds.info().extra["pelican"]["policies"],
        serde_json::json!(["a", "b"])
    );
    let key = "observation.images.tabletop";
    for i in 0..n {
        let e = ds
            .read_episode(
                i,
                &ReadOptions {
                    cameras: vec![key.into(), "pelican.action_video".into()],
                    ..ReadOptions::default()
                },
            )
            .unwrap();
        assert_eq!(e.meta.tasks, ["pick up the cube"]);
        assert_eq!(e.meta.fields["seed"], 77.0 + i as f64);
        assert_eq!(e.meta.fields["policy"], (i % 2) as f64);
        assert_eq!(e.meta.fields["success"], f64::from(u8::from(i != 1)));
        let q = [0.9, 0.1, 0.7][i];
        assert_eq!(e.meta.fields["evaluator.q"], q);
        assert_eq!(e.meta.fields["evaluator.u"], [0.92, 0.3, 0.66][i]);
        let unified = unified_of(i);
        for (t, row) in unified.iter().enumerate() {
            let want: Vec<f64> = row.iter().map(|&v| v as f32 as f64).collect();
            assert_eq!(e.columns["action"].row(t), want.as_slice());
            assert_eq!(
                e.columns["observation.joints"].row(t),
                [t as f64 * 0.5, i as f64 - 0.25]
            );
            assert_eq!(
                e.columns["next.success"].row(t)[0],
                f64::from(u8::from(i != 1 && t == F - 1))
            );
        }
        for (got, want) in e.frames[key].iter().zip(frames_of(i, 0)) {
            assert!(psnr(got.as_raw(), want.as_raw()) > MIN_PSNR_DB);
        }
        for (got, want) in e.frames["pelican.action_video"]
            .iter()
            .zip(frames_of(i, 30))
        {
            assert!(psnr(got.as_raw(), want.as_raw()) > MIN_PSNR_DB);
        }
    }
    // scores that do not fit the episodes are refused before anything is written
    let manifest_path = src.join("manifest.json");
    let text = std::fs::read_to_string(&manifest_path).unwrap();
    std::fs::write(&manifest_path, text.replace("\"q\": 0.7", "\"q\": null")).unwrap();
    let other = tmp.path().join("lerobot-bad-scores");
    let err = episodes_to_lerobot(&src, &other, EncodeOptions::default(), None).unwrap_err();
    assert!(
        err.to_string().contains("episode 2: no finite `q`"),
        "{err}"
    );
    assert!(!other.exists());
    std::fs::write(&manifest_path, text).unwrap();
    // a second export to the same folder is refused, the first left intact
    let err = episodes_to_lerobot(&src, &out, EncodeOptions::default(), None).unwrap_err();
    assert!(err.to_string().contains("already exists"), "{err}");
    assert!(LeRobotDataset::open(&out).is_ok());
}
