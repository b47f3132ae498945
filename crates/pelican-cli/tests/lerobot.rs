//! LeRobot datasets through the CLI (docs/lerobot.md): `pelican sim generate --format lerobot`
//! writes a v3.0 dataset holding the same episodes as the episodes-v1 folder of the same seeds,
//! atomically; `pelican train evaluator --lerobot DIR --mapping FILE` imports it back into an
//! episodes-v1 folder whose unified rows and labels are the simulator's, and trains on it.

use std::path::Path;
use std::process::{Command, Output};

use pelican_data::episodes::EpisodeDataset;
use pelican_data::lerobot::{LeRobotDataset, ReadOptions, slot_name};
use pelican_train::evaluator::{EvaluatorTrainConfig, ModelSpec};

const EPISODES: &str = "4";

fn pelican(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pelican"));
    cmd.args(args);
    for (flag, path) in paths {
        cmd.arg(flag).arg(path);
    }
    cmd.output().unwrap()
}

fn ok(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(stdout.lines().last().unwrap()).unwrap()
}

fn generate(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "sim",
        "generate",
        "--episodes",
        EPISODES,
        "--split",
        "test",
        "--policy",
        "all",
    ];
    args.extend_from_slice(extra);
    pelican(&args, &[("--out", out)])
}

/// The mapping of a pelican export of the franka_panda tasks: `action` holds the unified rows
/// (element names = slot names), the arm's 7 slots and the gripper's opening are used.
fn franka_mapping(dir: &Path) -> std::path::PathBuf {
    let names: Vec<String> = (0..28).map(slot_name).collect();
    let slots: Vec<String> = (0..28)
        .map(|i| if i < 8 { slot_name(i) } else { String::new() })
        .collect();
    let text = format!(
        "robot = \"franka_panda\"\n\n[actions]\ncolumn = \"action\"\njoints = {names:?}\nslots = {slots:?}\n\
         gripper = {{ closed = 0.0, open = 1.0 }}\n\n[[cameras]]\nkey = \"observation.images.tabletop\"\n\
         camera = \"tabletop\"\n\n[success]\nsource = \"episode\"\nfield = \"success\"\n"
    );
    let path = dir.join("mapping.toml");
    std::fs::write(&path, text).unwrap();
    path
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

#[test]
fn sim_generate_exports_lerobot_and_train_imports_it() {
    let tmp = tempfile::tempdir().unwrap();
    let episodes = tmp.path().join("episodes");
    let lerobot = tmp.path().join("lerobot");
    ok(&generate(&episodes, &[]));
    let summary = ok(&generate(&lerobot, &["--format", "lerobot"]));
    assert_eq!(summary["format"], "lerobot-v3.0");
    // nothing but the two datasets: the staging folder is gone
    let mut names: Vec<String> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    names.sort();
    assert_eq!(names, ["episodes", "lerobot"]);

    // the same episodes: unified rows exactly (f32), labels, frames within the codec's loss
    let source = EpisodeDataset::load(&episodes).unwrap();
    let ds = LeRobotDataset::open(&lerobot).unwrap();
    assert_eq!(ds.episodes().len(), source.episodes);
    assert_eq!(ds.info().fps, 4.0);
    let key = "observation.images.tabletop";
    for i in 0..source.episodes {
        let e = ds
            .read_episode(
                i,
                &ReadOptions {
                    cameras: vec![key.into()],
                    ..ReadOptions::default()
                },
            )
            .unwrap();
        assert_eq!(e.meta.length, source.frames);
        assert_eq!(e.meta.fields["success"], f64::from(source.success[i]));
        assert_eq!(e.meta.fields["seed"], source.seed[i] as f64);
        let f = source.frames;
        let unified = &source.unified[i * f * 28..(i + 1) * f * 28];
        let ours: Vec<f32> = e.columns["action"]
            .values
            .iter()
            .map(|&v| v as f32)
            .collect();
        assert_eq!(ours, unified, "episode {i}: action = unified rows");
        for (t, frame) in e.frames[key].iter().enumerate() {
            let p = psnr(frame.as_raw(), source.rgb_frame(i, t).unwrap());
            assert!(p > 30.0, "episode {i} frame {t}: PSNR {p:.1} dB");
        }
    }

    // a second export onto the same folder is refused and leaves it as it was
    let again = generate(&lerobot, &["--format", "lerobot"]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
    assert!(LeRobotDataset::open(&lerobot).is_ok());

    // `pelican lerobot import --whole-episodes`: one clip per episode for a suite, the
    // dataset's labels as the reference, the recorded seeds as the initial-condition ids
    let mapping = franka_mapping(tmp.path());
    let suite_data = tmp.path().join("suite-data");
    let imported = ok(&pelican(
        &["lerobot", "import", "--whole-episodes"],
        &[
            ("--lerobot", &lerobot),
            ("--mapping", &mapping),
            ("--out", &suite_data),
        ],
    ));
    assert_eq!(imported["clips"], source.episodes);
    let whole = EpisodeDataset::load(&suite_data).unwrap();
    assert_eq!(whole.success, source.success);
    assert_eq!(whole.unified, source.unified);
    assert_eq!(
        whole.seed, source.seed,
        "the recorded `seed` field is the condition id"
    );

    // train the evaluator on it through the mapping: the import is the simulator's data
    let cfg_path = tmp.path().join("train.json");
    let cfg = EvaluatorTrainConfig {
        model: ModelSpec::tiny(),
        ..EvaluatorTrainConfig::default()
    };
    std::fs::write(&cfg_path, serde_json::to_string(&cfg).unwrap()).unwrap();
    let model = tmp.path().join("evaluator");
    let trained = ok(&pelican(
        &["train", "evaluator", "--steps", "2", "--batch", "2"],
        &[
            ("--lerobot", &lerobot),
            ("--mapping", &mapping),
            ("--out", &model),
            ("--config", &cfg_path),
        ],
    ));
    assert!(trained.is_object(), "{trained}");
    let imported = EpisodeDataset::load(&model.join("lerobot/lerobot-0")).unwrap();
    assert_eq!(
        imported.episodes, source.episodes,
        "one 17-frame clip per 17-frame episode"
    );
    assert_eq!(imported.success, source.success);
    assert_eq!(
        imported.manifest.task.instruction,
        source.manifest.task.instruction
    );
    assert_eq!(
        imported.unified, source.unified,
        "unified rows survive export and import"
    );
    for (a, b) in imported.joints.iter().zip(&source.joints) {
        assert!((a - b).abs() < 1e-5, "URDF joints through Psi: {a} vs {b}");
    }
    // the skeleton videos are re-rendered through the registry camera at the same size
    let p = psnr(&imported.action_video, &source.action_video);
    assert!(p > 30.0, "action video PSNR {p:.1} dB");
}

#[test]
fn mapping_errors_reach_the_command_line() {
    let tmp = tempfile::tempdir().unwrap();
    let lerobot = tmp.path().join("lerobot");
    ok(&generate(&lerobot, &["--format", "lerobot"]));
    let mapping = tmp.path().join("bad.toml");
    std::fs::write(
        &mapping,
        "robot = \"franka_panda\"\n[actions]\ncolumn = \"action\"\njoints = [\"a\"]\nslots = [\"left.arm[0]\"]\n",
    )
    .unwrap();
    let out = pelican(
        &["train", "evaluator", "--steps", "1"],
        &[
            ("--lerobot", &lerobot),
            ("--mapping", &mapping),
            ("--out", &tmp.path().join("m")),
        ],
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("actions.joints")
            && err.contains("[28]")
            && err.contains("expected shape [1]"),
        "{err}"
    );
}
