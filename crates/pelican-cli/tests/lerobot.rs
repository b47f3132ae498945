//! LeRobot datasets through the CLI (docs/lerobot.md): `pelican sim generate --format lerobot`
//! writes a v3.0 dataset holding the same episodes as the episodes-v1 folder of the same seeds,
//! atomically; `pelican train evaluator --lerobot DIR --mapping FILE` imports it back into an
//! episodes-v1 folder whose unified rows and labels are the simulator's, and trains on it. A
//! mapping may name a URDF given with the dataset instead of a registry robot
//! (`fixtures/lerobot/lab_arm.urdf`: the Franka under names the registry does not know);
//! several `--lerobot` datasets train together; and an evaluation suite reading a LeRobot
//! dataset directly (`lerobot = { dir, mapping }`) gives the run a suite on its import gives.

use std::path::Path;
use std::process::{Command, Output};

use pelican_data::episodes::{EpisodeDataset, read_manifest};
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

/// The committed URDF mapping (`urdf = "lab_arm.urdf"`, relative to it).
fn urdf_mapping() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot/lab_arm_mapping.toml")
}

/// The URDF mapping with `edit` applied, written to `dir` with the URDF's path made absolute.
fn edited_urdf_mapping(
    dir: &Path,
    name: &str,
    edit: impl Fn(String) -> String,
) -> std::path::PathBuf {
    let fixture = urdf_mapping();
    let urdf = fixture.with_file_name("lab_arm.urdf");
    let text = std::fs::read_to_string(&fixture).unwrap().replace(
        "urdf = \"lab_arm.urdf\"",
        &format!("urdf = {:?}", urdf.display().to_string()),
    );
    let path = dir.join(name);
    std::fs::write(&path, edit(text)).unwrap();
    path
}

fn err(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "expected a refusal: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_urdf_mapping_maps_the_dataset_through_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let episodes = tmp.path().join("episodes");
    let lerobot = tmp.path().join("lerobot");
    ok(&generate(&episodes, &[]));
    ok(&generate(&lerobot, &["--format", "lerobot"]));
    let source = EpisodeDataset::load(&episodes).unwrap();

    let out = tmp.path().join("imported");
    let imported = ok(&pelican(
        &["lerobot", "import", "--whole-episodes"],
        &[
            ("--lerobot", &lerobot),
            ("--mapping", &urdf_mapping()),
            ("--out", &out),
        ],
    ));
    assert_eq!(imported["clips"], source.episodes);
    let urdf = EpisodeDataset::load(&out).unwrap();
    assert_eq!(
        urdf.manifest.robot, "urdf:lab_arm",
        "the URDF's robot, not a registry name"
    );
    assert_eq!(urdf.success, source.success);
    assert_eq!(urdf.seed, source.seed);
    // observation.joints in the URDF's order through the URDF's Psi: the simulator's rows
    assert_eq!(urdf.joints.len(), source.joints.len());
    for (a, b) in urdf.joints.iter().zip(&source.joints) {
        assert!((a - b).abs() < 1e-6, "URDF joints: {a} vs {b}");
    }
    // the same unified rows (arm slots exactly; the gripper opening through metres and back)
    assert_eq!(urdf.unified.len(), source.unified.len());
    for (i, (a, b)) in urdf.unified.iter().zip(&source.unified).enumerate() {
        assert!((a - b).abs() < 1e-5, "unified element {i}: {a} vs {b}");
    }
    // the skeleton drawn from the URDF's kinematics through the mapped camera numbers
    let p = psnr(&urdf.action_video, &source.action_video);
    assert!(p > 30.0, "action video PSNR {p:.1} dB");

    // the joints are checked against the file, each error naming the joint and the file
    let cases = [
        (
            "unknown.toml",
            Box::new(|t: String| t.replacen("\"j3\"", "\"elbow\"", 1))
                as Box<dyn Fn(String) -> String>,
            vec![
                "actions.joints",
                "`elbow`",
                "lab_arm.urdf",
                "not an actuated joint",
            ],
        ),
        (
            "missing.toml",
            Box::new(|t: String| t.replace("\"left.arm[6]\"", "\"\"")),
            vec![
                "actions.joints",
                "`j7`",
                "lab_arm.urdf",
                "every actuated joint",
            ],
        ),
        (
            "gap.toml",
            Box::new(|t: String| t.replace("\"left.arm[5]\"", "\"left.hand[0]\"")),
            vec![
                "actions.slots",
                "`left.arm[6]` is mapped but `left.arm[5]` is not",
                "from the first on",
            ],
        ),
        (
            "camera.toml",
            Box::new(|t: String| {
                let start = t.find("intrinsics").unwrap();
                let end = t.find("[success]").unwrap();
                format!("{}camera = \"tabletop\"\n\n{}", &t[..start], &t[end..])
            }),
            vec!["cameras[0].camera", "no registry cameras"],
        ),
    ];
    for (name, edit, needles) in cases {
        let mapping = edited_urdf_mapping(tmp.path(), name, edit);
        let e = err(&pelican(
            &["lerobot", "import"],
            &[
                ("--lerobot", &lerobot),
                ("--mapping", &mapping),
                ("--out", &tmp.path().join(name).with_extension("out")),
            ],
        ));
        for needle in needles {
            assert!(e.contains(needle), "{name}: `{needle}` missing from {e}");
        }
        assert!(
            !tmp.path()
                .join(name)
                .with_extension("out")
                .join("manifest.json")
                .exists()
        );
    }
}

/// The train summary's episode counts and the imported folders of `pelican train evaluator`.
fn train_evaluator(tmp: &Path, out: &Path, inputs: &[(&str, &Path)]) -> Output {
    let cfg_path = tmp.join("train.json");
    let cfg = EvaluatorTrainConfig {
        model: ModelSpec::tiny(),
        ..EvaluatorTrainConfig::default()
    };
    std::fs::write(&cfg_path, serde_json::to_string(&cfg).unwrap()).unwrap();
    let mut paths = inputs.to_vec();
    paths.push(("--out", out));
    paths.push(("--config", &cfg_path));
    pelican(
        &["train", "evaluator", "--steps", "2", "--batch", "2"],
        &paths,
    )
}

#[test]
fn several_lerobot_datasets_train_together_and_a_bad_one_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    // two datasets: four reference-world episodes through the registry's franka_panda, and
    // three others (other seeds) through the URDF fixture's joints and camera numbers
    let a = tmp.path().join("lerobot-a");
    let b = tmp.path().join("lerobot-b");
    ok(&generate(&a, &["--format", "lerobot"]));
    ok(&pelican(
        &[
            "sim",
            "generate",
            "--episodes",
            "3",
            "--split",
            "test",
            "--policy",
            "all",
            "--seed-offset",
            "40",
            "--format",
            "lerobot",
        ],
        &[("--out", &b)],
    ));
    let (seeds_a, seeds_b): (Vec<f64>, Vec<f64>) = {
        let seeds = |dir: &Path| -> Vec<f64> {
            let ds = LeRobotDataset::open(dir).unwrap();
            ds.episodes().iter().map(|e| e.fields["seed"]).collect()
        };
        (seeds(&a), seeds(&b))
    };
    assert_eq!((seeds_a.len(), seeds_b.len()), (4, 3));
    assert!(
        seeds_b.iter().all(|s| !seeds_a.contains(s)),
        "different seeds"
    );
    let franka = franka_mapping(tmp.path());
    let model = tmp.path().join("model");
    let trained = ok(&train_evaluator(
        tmp.path(),
        &model,
        &[
            ("--lerobot", &a),
            ("--lerobot", &b),
            ("--mapping", &franka),
            ("--mapping", &urdf_mapping()),
        ],
    ));
    // both were read: each its own import, and the trainer saw all seven clips
    let first = EpisodeDataset::load(&model.join("lerobot/lerobot-0")).unwrap();
    let second = EpisodeDataset::load(&model.join("lerobot/lerobot-1")).unwrap();
    assert_eq!((first.episodes, second.episodes), (4, 3));
    assert_eq!(first.manifest.robot, "franka_panda");
    assert_eq!(second.manifest.robot, "urdf:lab_arm");
    let as_f64 = |s: &[i64]| s.iter().map(|&v| v as f64).collect::<Vec<_>>();
    assert_eq!(as_f64(&first.seed), seeds_a);
    assert_eq!(as_f64(&second.seed), seeds_b);
    let seen =
        trained["train_episodes"].as_u64().unwrap() + trained["val_episodes"].as_u64().unwrap();
    assert_eq!(seen, 7, "{trained}");

    // a bad second dataset is named: a folder that is no dataset, then a mapping that does not
    // fit its URDF; nothing is trained
    let not_a_dataset = tmp.path().join("empty");
    std::fs::create_dir_all(&not_a_dataset).unwrap();
    let bad_mapping = edited_urdf_mapping(tmp.path(), "bad.toml", |t| {
        t.replacen("\"j5\"", "\"wrist\"", 1)
    });
    for (dir, mapping, needles) in [
        (&not_a_dataset, urdf_mapping(), vec!["info.json"]),
        (&b, bad_mapping, vec!["`wrist`", "lab_arm.urdf"]),
    ] {
        let out = tmp.path().join("refused");
        let e = err(&train_evaluator(
            tmp.path(),
            &out,
            &[
                ("--lerobot", &a),
                ("--lerobot", dir),
                ("--mapping", &franka),
                ("--mapping", &mapping),
            ],
        ));
        assert!(e.contains("--lerobot dataset 2 of 2"), "{e}");
        assert!(e.contains(&dir.display().to_string()), "{e}");
        assert!(e.contains(&mapping.display().to_string()), "{e}");
        for needle in needles {
            assert!(e.contains(needle), "`{needle}` missing from {e}");
        }
        assert!(!out.join("lerobot/lerobot-1/manifest.json").exists());
        // nothing but the imports: no training started
        let entries: Vec<String> = std::fs::read_dir(&out)
            .map(|d| {
                d.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        assert!(entries.iter().all(|e| e == "lerobot"), "{entries:?}");
        std::fs::remove_dir_all(&out).ok();
    }
}

/// Conditions per policy of the suite test: small, every item is a real rollout and score.
const SUITE_CONDITIONS: usize = 3;

/// Every stored result of the only run in `data`, ordered, floats bit-exact, and its inputs'
/// hash (timings left out: they are the only thing allowed to differ).
fn stored_results(data: &Path) -> (String, Vec<String>) {
    let db = rusqlite::Connection::open(data.join("runs.sqlite")).unwrap();
    let inputs: String = db
        .query_row("SELECT inputs_sha256 FROM runs", [], |r| r.get(0))
        .unwrap();
    let mut stmt = db
        .prepare(
            "SELECT policy, condition, task, seed, q, p, a, u, success, reference_success, \
             lambda, tau_succ FROM results ORDER BY policy, condition",
        )
        .unwrap();
    let rows = stmt
        .query_map([], |r| {
            let f = |i: usize| r.get::<_, f64>(i).map(|v| format!("{:x}", v.to_bits()));
            Ok(format!(
                "{} {} {} {} q{} p{} a{} u{} {} {} {} {}",
                r.get::<_, String>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, String>(2)?,
                r.get::<_, i64>(3)?,
                f(4)?,
                f(5)?,
                f(6)?,
                f(7)?,
                r.get::<_, i64>(8)?,
                r.get::<_, i64>(9)?,
                f(10)?,
                f(11)?
            ))
        })
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap();
    (inputs, rows)
}

#[test]
fn a_suite_on_a_lerobot_dataset_runs_as_a_suite_on_its_import() {
    use pelican_tests::fixtures::{
        TASKS, tiny_evaluator_paths, write_tiny_heads, write_tiny_world_model,
    };
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    write_tiny_world_model(&root.join("world_model"));
    std::fs::create_dir_all(root.join("heads")).unwrap();
    write_tiny_heads(&root.join("heads"));
    let mapping = franka_mapping(root);
    // two checkpoints' episodes on the same test seeds, as LeRobot datasets, and their imports
    for policy in ["ckpt_1", "ckpt_5"] {
        let dir = root.join("lerobot").join(policy);
        ok(&pelican(
            &[
                "sim",
                "generate",
                "--task",
                "pick_place",
                "--split",
                "test",
                "--episodes",
                &(SUITE_CONDITIONS + 1).to_string(),
                "--policy",
                policy,
                "--format",
                "lerobot",
            ],
            &[("--out", &dir)],
        ));
        ok(&pelican(
            &["lerobot", "import", "--whole-episodes"],
            &[
                ("--lerobot", &dir),
                ("--mapping", &mapping),
                ("--out", &root.join("imported").join(policy)),
            ],
        ));
    }
    let task = read_manifest(&root.join("imported/ckpt_1"))
        .unwrap()
        .task
        .name;
    let suite = |name: &str, data: &dyn Fn(&str) -> String| {
        let text = format!(
            "name = \"{name}\"\nrobot = \"franka_panda\"\ncamera = \"tabletop\"\n\
             conditions = {SUITE_CONDITIONS}\nseed = 5\n\n[bootstrap]\nresamples = 200\n\n\
             [[tasks]]\nname = \"{task}\"\ninstruction = \"{}\"\n\n\
             [[policies]]\nname = \"ckpt_1\"\n{}\n\n[[policies]]\nname = \"ckpt_5\"\n{}\n",
            TASKS[0],
            data("ckpt_1"),
            data("ckpt_5"),
        );
        let path = root.join(format!("{name}.toml"));
        std::fs::write(&path, text).unwrap();
        path
    };
    let imported = suite("imported", &|p| format!("episodes = \"imported/{p}\""));
    let direct = suite("direct", &|p| {
        format!("lerobot = {{ dir = \"lerobot/{p}\", mapping = \"mapping.toml\" }}")
    });
    let eval = |suite: &Path, tag: &str| {
        let evaluator = tiny_evaluator_paths(&root.join("heads"));
        let data = root.join(format!("store-{tag}"));
        let report = root.join(format!("report-{tag}"));
        let out = Command::new(env!("CARGO_BIN_EXE_pelican"))
            .arg("eval")
            .arg("--no-default-models")
            .arg("--world-model")
            .arg(root.join("world_model"))
            .arg("--evaluator")
            .arg(&evaluator.model_dir)
            .arg("--evaluator-adapter")
            .arg(evaluator.adapter_dir.as_ref().unwrap())
            .arg("--evaluator-heads")
            .arg(evaluator.heads_dir.as_ref().unwrap())
            .arg("--suite")
            .arg(suite)
            .arg("--data-dir")
            .arg(&data)
            .arg("--out")
            .arg(&report)
            .output()
            .unwrap();
        assert_eq!(
            out.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(report.join("report.json")).unwrap()).unwrap();
        (stored_results(&data), report)
    };
    let ((inputs_a, results_a), report_a) = eval(&imported, "imported");
    let ((inputs_b, results_b), report_b) = eval(&direct, "direct");
    assert_eq!(results_a.len(), 2 * SUITE_CONDITIONS);
    assert_eq!(results_a, results_b, "per-item results");
    assert_eq!(
        inputs_a, inputs_b,
        "the items' inputs (frames, rows, seeds, labels)"
    );
    let mut stats_a = report_a["data"]["statistics"].clone();
    let mut stats_b = report_b["data"]["statistics"].clone();
    for stats in [&mut stats_a, &mut stats_b] {
        // wall-clock figures are the only thing allowed to differ
        strip_timings(stats);
    }
    assert_eq!(stats_a, stats_b, "metrics");
    // the reference success rate is the dataset's own labels of the first conditions
    for (k, policy) in ["ckpt_1", "ckpt_5"].iter().enumerate() {
        let ds = LeRobotDataset::open(&root.join("lerobot").join(policy)).unwrap();
        let labels: f64 = ds.episodes()[..SUITE_CONDITIONS]
            .iter()
            .map(|e| e.fields["success"])
            .sum();
        let reference = stats_b["policies"][k]["reference_success_rate"]
            .as_f64()
            .unwrap();
        assert_eq!(reference, labels / SUITE_CONDITIONS as f64, "{policy}");
        assert_eq!(stats_b["policies"][k]["reference_source"], "episodes");
    }
}

/// Removes every key that holds a wall-clock time from a report's statistics.
fn strip_timings(value: &mut serde_json::Value) {
    match value {
        serde_json::Value::Object(map) => {
            map.retain(|k, _| {
                !(k.contains("elapsed") || k.contains("seconds") || k.ends_with("_ms"))
            });
            map.values_mut().for_each(strip_timings);
        }
        serde_json::Value::Array(items) => items.iter_mut().for_each(strip_timings),
        serde_json::Value::Null
        | serde_json::Value::Bool(_)
        | serde_json::Value::Number(_)
        | serde_json::Value::String(_) => {}
    }
}
