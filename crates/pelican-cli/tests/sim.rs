//! `pelican sim generate` and `pelican sim policies` run as the built binary: the dataset
//! folder follows the episode format (`pelican_data::episodes`) and reads back with `EpisodeDataset::load`.

use std::path::Path;
use std::process::Command;

fn pelican(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args(args)
        .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
        .output()
        .expect("run pelican");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn generate_writes_the_episode_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("pick_place");
    let out_s = out.to_str().unwrap();
    let (code, stdout, stderr) = pelican(&[
        "sim",
        "generate",
        "--task",
        "pick_place",
        "--episodes",
        "8",
        "--split",
        "test",
        "--seed-offset",
        "3",
        "--out",
        out_s,
    ]);
    assert_eq!(code, 0, "{stderr}");
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(summary["episodes"], 8);
    assert_eq!(summary["seeds"], serde_json::json!([2_000_003, 2_000_011]));

    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["format"], pelican_data::episodes::FORMAT);
    assert_eq!(manifest["task"]["name"], "pick_place");
    assert_eq!(
        manifest["task"]["instruction"],
        "put the red cube on the plate"
    );
    assert!(
        manifest["task"]["checklist"]["success"]
            .as_array()
            .unwrap()
            .len()
            >= 2
    );
    assert_eq!(manifest["robot"], "franka_panda");
    assert_eq!(manifest["camera"], "tabletop");
    assert_eq!(manifest["camera_spec"]["width"], 64);
    assert_eq!(
        (manifest["width"].clone(), manifest["frames"].clone()),
        (64.into(), 17.into())
    );
    assert_eq!(manifest["split"], "test");
    assert_eq!(manifest["policies"].as_array().unwrap().len(), 7);
    assert_eq!(manifest["successes"], summary["successes"]);

    let ds = pelican_sim::EpisodeDataset::load(&out).unwrap();
    assert_eq!(ds.episodes, 8);
    assert_eq!(ds.rgb.len(), 8 * 17 * 64 * 64 * 3);
    assert_eq!(ds.action_video.len(), ds.rgb.len());
    assert_eq!(ds.unified.len(), 8 * 17 * 28);
    assert_eq!(ds.joints.len(), 8 * 17 * 8);
    assert_eq!(ds.seed[0], 2_000_003);
    assert!(ds.progress.iter().all(|&p| p <= 4));
    for i in 0..8 {
        let folder = out.join("episodes").join(format!("{i:06}"));
        for file in ["rgb.png", "action_video.png", "episode.json"] {
            assert!(
                folder.join(file).is_file(),
                "{}",
                folder.join(file).display()
            );
        }
    }
    // the same command again refuses to overwrite the dataset
    let (code, _, stderr) = pelican(&["sim", "generate", "--episodes", "1", "--out", out_s]);
    assert_eq!(code, 2);
    assert!(stderr.contains("already holds a dataset"), "{stderr}");
}

#[test]
fn generate_one_policy_at_another_resolution() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("lift");
    let (code, _, stderr) = pelican(&[
        "sim",
        "generate",
        "--task",
        "lift",
        "--episodes",
        "2",
        "--policy",
        "ckpt_5",
        "--width",
        "32",
        "--height",
        "48",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    let ds = pelican_sim::EpisodeDataset::load(&out).unwrap();
    assert_eq!((ds.width, ds.height), (32, 48));
    assert_eq!(ds.manifest.policies, vec!["ckpt_5".to_string()]);
    assert_eq!(ds.manifest.camera_spec.as_ref().unwrap()["width"], 32);
}

#[test]
fn bad_flags_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x");
    let out = out.to_str().unwrap();
    for (args, needle) in [
        (vec!["--task", "juggle"], "unknown task"),
        (vec!["--split", "dev"], "--split"),
        (vec!["--policy", "ckpt_9"], "unknown policy"),
        (vec!["--width", "0"], "width"),
    ] {
        let mut all = vec!["sim", "generate", "--episodes", "1", "--out", out];
        all.extend(args);
        let (code, _, stderr) = pelican(&all);
        assert_eq!(code, 2, "{all:?}");
        assert!(stderr.contains(needle), "{all:?}: {stderr}");
    }
}

#[test]
fn policies_prints_success_rates() {
    let (code, stdout, stderr) = pelican(&[
        "sim",
        "policies",
        "--task",
        "pick_place",
        "--episodes",
        "20",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["split"], "test");
    for name in ["ckpt_1", "ckpt_5", "candidate_sampler", "near_miss"] {
        let rate = v["policies"][name]["success_rate"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&rate), "{name}: {rate}");
    }
    assert!(
        v["policies"]["ckpt_5"]["success_rate"].as_f64().unwrap()
            > v["policies"]["ckpt_1"]["success_rate"].as_f64().unwrap()
    );
}
