//! Bad LeRobot data is refused with an error naming the file, the episode and the field:
//! each test damages a copy of a fixture LeRobot wrote (tools/fixtures/lerobot/) in one way.

use std::path::{Path, PathBuf};

use pelican_data::lerobot::{LeRobotDataset, LeRobotError, Mapping, ReadOptions};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/lerobot")
        .join(name)
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// A writable copy of a fixture's dataset.
fn copy_of(name: &str) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("dataset");
    copy_dir(&fixture(name).join("dataset"), &dir);
    (tmp, dir)
}

fn edit_info(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("meta/info.json");
    let mut info: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut info);
    std::fs::write(&path, serde_json::to_string(&info).unwrap()).unwrap();
}

fn all(ds: &LeRobotDataset) -> ReadOptions {
    ReadOptions {
        cameras: ds.info().video_keys(),
        finite: vec!["action".into(), "observation.state".into()],
        ..ReadOptions::default()
    }
}

#[test]
fn unknown_codebase_version_is_refused_naming_it() {
    let (_tmp, dir) = copy_of("v30_h264");
    edit_info(&dir, |i| i["codebase_version"] = "v9.9".into());
    let err = LeRobotDataset::open(&dir).unwrap_err();
    assert!(
        matches!(err, LeRobotError::UnknownVersion { ref found, .. } if found == "v9.9"),
        "{err}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("meta/info.json") && msg.contains("v9.9"),
        "{msg}"
    );
}

#[test]
fn missing_data_file_names_file_and_episode() {
    let (_tmp, dir) = copy_of("v21_h264");
    let data = dir.join("data/chunk-000/episode_000001.parquet");
    std::fs::remove_file(&data).unwrap();
    let ds = LeRobotDataset::open(&dir).unwrap();
    ds.read_episode(0, &all(&ds)).unwrap();
    let err = ds.read_episode(1, &all(&ds)).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, LeRobotError::Episode { episode: 1, .. }),
        "{msg}"
    );
    assert!(
        msg.contains("episode_000001.parquet") && msg.contains("episode 1"),
        "{msg}"
    );
}

#[test]
fn missing_metadata_file_names_it() {
    let (_tmp, dir) = copy_of("v30_h264");
    std::fs::remove_file(dir.join("meta/tasks.parquet")).unwrap();
    let msg = LeRobotDataset::open(&dir).unwrap_err().to_string();
    assert!(msg.contains("meta/tasks.parquet"), "{msg}");
}

#[test]
fn truncated_parquet_names_file_and_episode() {
    let (_tmp, dir) = copy_of("v30_h264");
    let data = dir.join("data/chunk-000/file-000.parquet");
    let bytes = std::fs::read(&data).unwrap();
    std::fs::write(&data, &bytes[..bytes.len() / 2]).unwrap();
    let ds = LeRobotDataset::open(&dir).unwrap();
    let err = ds.read_episode(2, &all(&ds)).unwrap_err();
    assert!(
        matches!(
            err,
            LeRobotError::Parquet {
                episode: Some(2),
                ..
            }
        ),
        "{err}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("file-000.parquet") && msg.contains("episode 2"),
        "{msg}"
    );
}

#[test]
fn truncated_episodes_metadata_is_refused() {
    let (_tmp, dir) = copy_of("v30_av1");
    let meta = dir.join("meta/episodes/chunk-000/file-000.parquet");
    let bytes = std::fs::read(&meta).unwrap();
    std::fs::write(&meta, &bytes[..100]).unwrap();
    let err = LeRobotDataset::open(&dir).unwrap_err();
    assert!(
        matches!(err, LeRobotError::Parquet { episode: None, .. }),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("meta/episodes/chunk-000/file-000.parquet"),
        "{err}"
    );
}

#[test]
fn video_shorter_than_its_episode_names_video_episode_and_key() {
    // v2.1: one MP4 per episode; episode 0 (4 frames) put in place of episode 1 (7 frames)
    let (_tmp, dir) = copy_of("v21_h264");
    let videos = dir.join("videos/chunk-000/observation.images.front");
    std::fs::copy(
        videos.join("episode_000000.mp4"),
        videos.join("episode_000001.mp4"),
    )
    .unwrap();
    let ds = LeRobotDataset::open(&dir).unwrap();
    let err = ds.read_episode(1, &all(&ds)).unwrap_err();
    assert!(
        matches!(err, LeRobotError::Video { episode: 1, ref key, .. } if key == "observation.images.front"),
        "{err}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("episode_000001.mp4") && msg.contains("shorter than the episode"),
        "{msg}"
    );
}

#[test]
fn missing_video_names_it() {
    let (_tmp, dir) = copy_of("v30_av1");
    std::fs::remove_file(dir.join("videos/observation.images.wrist/chunk-000/file-000.mp4"))
        .unwrap();
    let ds = LeRobotDataset::open(&dir).unwrap();
    let err = ds.read_episode(0, &all(&ds)).unwrap_err();
    assert!(
        matches!(err, LeRobotError::Video { episode: 0, ref key, .. } if key == "observation.images.wrist"),
        "{err}"
    );
    assert!(err.to_string().contains("missing"), "{err}");
}

#[test]
fn shape_mismatch_names_column_and_expected_shape() {
    let (_tmp, dir) = copy_of("v30_h264");
    edit_info(&dir, |i| {
        i["features"]["action"]["shape"] = serde_json::json!([8]);
        i["features"]["action"]["names"] = serde_json::Value::Null;
    });
    let ds = LeRobotDataset::open(&dir).unwrap();
    let err = ds.read_episode(0, &all(&ds)).unwrap_err();
    assert!(
        matches!(err, LeRobotError::Column { episode: 0, ref column, .. } if column == "action"),
        "{err}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("expected shape [8]") && msg.contains("7 values"),
        "{msg}"
    );
}

#[test]
fn episode_length_disagreeing_with_rows_is_refused() {
    let (_tmp, dir) = copy_of("v21_h264");
    let path = dir.join("meta/episodes.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<String> = text
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            if v["episode_index"] == 1 {
                v["length"] = 8.into();
            }
            v.to_string()
        })
        .collect();
    std::fs::write(&path, lines.join("\n")).unwrap();
    edit_info(&dir, |i| i["total_frames"] = 17.into());
    let ds = LeRobotDataset::open(&dir).unwrap();
    let err = ds.read_episode(1, &all(&ds)).unwrap_err();
    let msg = err.to_string();
    assert!(
        matches!(err, LeRobotError::Episode { episode: 1, .. }),
        "{msg}"
    );
    assert!(msg.contains("7 rows") && msg.contains("length 8"), "{msg}");
}

#[test]
fn nan_action_names_file_episode_column_frame_and_element() {
    // written by LeRobot itself with a NaN at episode 1, frame 2, element 3 of `action`
    let ds = LeRobotDataset::open(&fixture("v30_nan").join("dataset")).unwrap();
    let options = all(&ds);
    ds.read_episode(0, &options).unwrap();
    let err = ds.read_episode(1, &options).unwrap_err();
    let LeRobotError::NotFinite {
        episode,
        column,
        frame,
        element,
        value,
        path,
    } = &err
    else {
        panic!("expected NotFinite, got {err}");
    };
    assert_eq!(
        (*episode, column.as_str(), *frame, *element),
        (1, "action", 2, 3)
    );
    assert!(value.is_nan());
    assert!(path.ends_with("data/chunk-000/file-000.parquet"));
    // the same column without the finiteness check reads (a caller that wants raw values)
    let raw = ReadOptions::default();
    assert!(ds.read_episode(1, &raw).unwrap().columns["action"].row(2)[3].is_nan());
}

#[test]
fn mapping_errors_name_the_column_and_expected_shape() {
    let ds = LeRobotDataset::open(&fixture("v30_h264").join("dataset")).unwrap();
    let good = std::fs::read_to_string(fixture("ur5e_mapping.toml")).unwrap();
    let check = |text: &str| -> String {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("mapping.toml");
        std::fs::write(&path, text).unwrap();
        match Mapping::read(&path) {
            Ok(m) => m
                .check(&path, &ds)
                .map(|_| String::new())
                .unwrap_or_else(|e| e.to_string()),
            Err(e) => e.to_string(),
        }
    };
    assert_eq!(check(&good), "");
    // six joints for a 7-wide column
    let six = good
        .replacen(", \"gripper\"]", "]", 1)
        .replacen(", \"left.gripper\"]", "]", 1);
    let msg = check(&six);
    assert!(
        msg.contains("actions.joints")
            && msg.contains("`action`")
            && msg.contains("[7]")
            && msg.contains("expected shape [6]"),
        "{msg}"
    );
    let msg = check(&good.replace("column = \"action\"", "column = \"action.missing\""));
    assert!(
        msg.contains("actions.column") && msg.contains("`action.missing`"),
        "{msg}"
    );
    let msg = check(&good.replacen("\"left.arm[5]\"", "\"left.arm[9]\"", 1));
    assert!(
        msg.contains("actions.slots") && msg.contains("left.arm[9]"),
        "{msg}"
    );
    let msg = check(&good.replacen("\"wrist_3\"", "\"wrist_three\"", 1));
    assert!(
        msg.contains("actions.joints") && msg.contains("wrist_3"),
        "{msg}"
    );
    let msg = check(&good.replace(
        "key = \"observation.images.front\"",
        "key = \"observation.images.top\"",
    ));
    assert!(
        msg.contains("cameras[0].key") && msg.contains("observation.images.top"),
        "{msg}"
    );
    let msg = check(&good.replace("column = \"next.success\"", "column = \"action\""));
    assert!(
        msg.contains("success.column") && msg.contains("expected shape [1]"),
        "{msg}"
    );
    let msg = check(&good.replace("robot = \"ur5e\"", ""));
    assert!(msg.contains("`robot`"), "{msg}");
    let msg = check(&format!("{good}\nunknown_key = 1\n"));
    assert!(msg.contains("unknown_key"), "{msg}");
}

#[test]
fn gripper_outside_the_mapped_range_is_refused_not_clamped() {
    let ds = LeRobotDataset::open(&fixture("v30_h264").join("dataset")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("mapping.toml");
    let text = std::fs::read_to_string(fixture("ur5e_mapping.toml"))
        .unwrap()
        .replacen(
            "gripper = { closed = -1.5, open = 1.5 }",
            "gripper = { closed = 0.0, open = 1.0 }",
            1,
        );
    std::fs::write(&path, text).unwrap();
    let mapping = Mapping::read(&path).unwrap();
    mapping.check(&path, &ds).unwrap();
    let msg = mapping
        .read_episode(&ds, 0, None, 1e-4)
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("`action`") && msg.contains("gripper value") && msg.contains("episode 0"),
        "{msg}"
    );
}
