//! The episodes-v1 contract end to end: a folder written episode by episode reads back whole
//! and by selection, and a damaged folder is refused with the file named.

use image::RgbImage;
use pelican_data::episodes::{
    DatasetWriter, EpisodeDataset, EpisodeRecord, FORMAT, Manifest, ManifestTask, Selection,
    TENSORS_FILE, UNIFIED_DIM, load_selected, read_manifest,
};
use pelican_data::{Checklist, DataError};

const FRAMES: usize = 5;
const SIDE: u32 = 8;

fn manifest(policies: &[&str]) -> Manifest {
    Manifest {
        format: String::new(),
        task: ManifestTask {
            name: "pick".into(),
            instruction: "pick up the cube".into(),
            checklist: Checklist {
                success: vec!["the cube is lifted".into()],
                failure: vec![],
            },
        },
        robot: "franka_panda".into(),
        camera: "tabletop".into(),
        camera_spec: None,
        width: SIDE,
        height: SIDE,
        frames: FRAMES,
        fps: Some(4.0),
        split: Some("test".into()),
        seeds: Some([0, 6]),
        policies: policies.iter().map(|p| p.to_string()).collect(),
        episodes: 0,
        successes: 0,
        generator: "pelican-data tests".into(),
        extra: Default::default(),
    }
}

fn write(dir: &std::path::Path, n: usize) {
    let mut writer = DatasetWriter::create(dir, n, FRAMES, SIDE, SIDE, 2).unwrap();
    for i in 0..n {
        let frames: Vec<RgbImage> = (0..FRAMES)
            .map(|t| RgbImage::from_pixel(SIDE, SIDE, image::Rgb([10 * i as u8, t as u8, 0])))
            .collect();
        let joints: Vec<Vec<f64>> = (0..FRAMES)
            .map(|t| vec![t as f64 * 0.5, i as f64])
            .collect();
        let unified = vec![[0.25; UNIFIED_DIM]; FRAMES];
        let record = EpisodeRecord {
            seed: 2_000_000 + i as u64,
            policy: (i % 2) as u32,
            policy_name: ["a", "b"][i % 2],
            rgb: &frames,
            action_video: &frames,
            joints: &joints,
            unified: &unified,
            success: i % 3 == 0,
            progress: if i % 3 == 0 { 4 } else { 1 },
            valid: 1,
        };
        writer.write(i, &record).unwrap();
    }
    writer.finish(manifest(&["a", "b"])).unwrap();
}

#[test]
fn writes_and_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 6);
    let manifest = read_manifest(dir.path()).unwrap();
    assert_eq!(manifest.format, FORMAT);
    assert_eq!((manifest.episodes, manifest.successes), (6, 2));
    let ds = EpisodeDataset::load(dir.path()).unwrap();
    assert_eq!((ds.episodes, ds.frames, ds.joints_dim), (6, FRAMES, 2));
    assert_eq!(ds.rgb_frame(3, 2).unwrap()[..3], [30, 2, 0]);
    assert_eq!(ds.seed[5], 2_000_005);
    assert_eq!(ds.policy, vec![0, 1, 0, 1, 0, 1]);
    assert_eq!(ds.unified[0], 0.25);
    assert!(dir.path().join("episodes/000005/episode.json").exists());

    let b = load_selected(
        dir.path(),
        Selection {
            policy: Some("b"),
            limit: 2,
        },
    )
    .unwrap();
    let rows: Vec<usize> = b.episodes.iter().map(|e| e.index).collect();
    assert_eq!(rows, vec![1, 3]);
    assert!(b.episodes[1].success);
    assert_eq!(b.episodes[1].initial_frame.get_pixel(0, 0).0, [30, 0, 0]);
    assert_eq!(b.episodes[1].joints[4], vec![2.0, 3.0]);
    let err = load_selected(
        dir.path(),
        Selection {
            policy: Some("c"),
            limit: 1,
        },
    )
    .unwrap_err();
    assert!(err.to_string().contains("policy `c`"), "{err}");
}

#[test]
fn refuses_damaged_folders() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 2);
    assert!(DatasetWriter::create(dir.path(), 1, FRAMES, SIDE, SIDE, 2).is_err());
    std::fs::write(dir.path().join(TENSORS_FILE), b"short").unwrap();
    let err = EpisodeDataset::load(dir.path()).unwrap_err();
    assert!(err.to_string().contains("episodes.safetensors"), "{err}");
    let path = dir.path().join("manifest.json");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace(FORMAT, "other/v9");
    std::fs::write(&path, text).unwrap();
    let err = read_manifest(dir.path()).unwrap_err();
    assert!(matches!(err, DataError::Format { .. }), "{err}");
}

#[test]
fn unknown_manifest_keys_survive() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 1);
    let mut m = read_manifest(dir.path()).unwrap();
    m.extra
        .insert("source".into(), serde_json::json!({"kind": "imagined"}));
    pelican_data::episodes::write_manifest(dir.path(), &m).unwrap();
    assert_eq!(
        read_manifest(dir.path()).unwrap().extra["source"]["kind"],
        "imagined"
    );
}
