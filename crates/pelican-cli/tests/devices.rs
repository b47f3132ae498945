//! `--device` / `--dtype` on every command that builds a model backend (docs/ARCHITECTURE.md,
//! "Backends"): shown in the help, read from the config keys, and a device this build lacks
//! fails at once with a message naming it.

use std::path::Path;
use std::process::Command;

fn pelican(args: &[&str], env: &[(&str, &str)]) -> (i32, String, String) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pelican"));
    cmd.args(args)
        .env_remove("PELICAN_DEVICE")
        .env_remove("PELICAN_DTYPE");
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("run pelican");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

const COMMANDS: [&[&str]; 10] = [
    &["serve"],
    &["worker"],
    &["demo"],
    &["eval"],
    &["rollout"],
    &["imagine"],
    &["train", "world-model"],
    &["train", "evaluator"],
    &["evaluator", "score"],
    &["evaluator", "forward"],
];

#[test]
fn every_backend_command_shows_the_flags() {
    for command in COMMANDS {
        let mut args = command.to_vec();
        args.push("--help");
        let (code, stdout, stderr) = pelican(&args, &[]);
        assert_eq!(code, 0, "{command:?}: {stderr}");
        for needle in [
            "--device <DEVICE>",
            "`cpu`, `cuda:N` or `metal`",
            "PELICAN_DEVICE",
            "--dtype <DTYPE>",
            "`f32`, `bf16` or `f16`",
            "PELICAN_DTYPE",
        ] {
            assert!(
                stdout.contains(needle),
                "{command:?} help lacks {needle}: {stdout}"
            );
        }
    }
}

/// The failure of a device this build lacks: exit 2, the device named with the reason.
fn assert_refused(result: (i32, String, String), device: &str) {
    let (code, _, stderr) = result;
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains(&format!("device {device}")), "{stderr}");
    assert!(stderr.contains("not built with"), "{stderr}");
}

#[test]
fn a_device_this_build_lacks_fails_before_any_work() {
    if cfg!(any(feature = "cuda", feature = "metal")) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing");
    let missing = missing.to_str().unwrap();
    let out = dir.path().join("out");
    let out = out.to_str().unwrap();
    // Every path names nothing: a command that got past the device would fail on them instead.
    assert_refused(
        pelican(
            &[
                "rollout",
                "--model",
                missing,
                "--frame",
                missing,
                "--instruction",
                "x",
                "--robot",
                "panda",
                "--camera",
                "front",
                "--actions",
                missing,
                "--out",
                out,
                "--device",
                "cuda:0",
            ],
            &[],
        ),
        "cuda:0",
    );
    assert_refused(
        pelican(
            &[
                "eval",
                "--suite",
                missing,
                "--out",
                out,
                "--world-model",
                missing,
            ],
            &[("PELICAN_DEVICE", "cuda:1")],
        ),
        "cuda:1",
    );
    assert_refused(
        pelican(
            &[
                "demo", "--models", missing, "--out", out, "--device", "metal",
            ],
            &[],
        ),
        "metal",
    );
    assert_refused(
        pelican(
            &[
                "serve",
                "--no-default-models",
                "--addr",
                "127.0.0.1:0",
                "--device",
                "cuda:0",
            ],
            &[],
        ),
        "cuda:0",
    );
    assert_refused(
        pelican(
            &[
                "train",
                "evaluator",
                "--data",
                missing,
                "--out",
                out,
                "--device",
                "cuda:0",
            ],
            &[],
        ),
        "cuda:0",
    );
}

#[test]
fn config_keys_choose_the_device_and_flags_override_them() {
    if cfg!(any(feature = "cuda", feature = "metal")) {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path.display().to_string()
    };
    let missing = dir.path().join("missing").display().to_string();
    let out = dir.path().join("out").display().to_string();
    let pixel = write(
        "pixel.json",
        r#"{"model": {"backbone": "pixel_unet"}, "steps": 1, "device": "cuda:2"}"#,
    );
    let train = |config: &str, extra: &[&str]| {
        let mut args = vec![
            "train",
            "world-model",
            "--config",
            config,
            "--episodes",
            &missing,
            "--out",
            &out,
        ];
        args.extend_from_slice(extra);
        pelican(&args, &[])
    };
    assert_refused(train(&pixel, &[]), "cuda:2");
    // The flag wins over the key: the run goes on to the (missing) episodes.
    let (code, _, stderr) = train(&pixel, &["--device", "cpu"]);
    assert_eq!(code, 2, "{stderr}");
    assert!(!stderr.contains("cuda"), "{stderr}");
    assert!(stderr.contains(&missing), "{stderr}");
    let dit = write(
        "dit.json",
        r#"{"model": {"preset": "tiny"}, "stages": [], "device": "metal"}"#,
    );
    assert_refused(train(&dit, &[]), "metal");
    let bad = write(
        "bad.json",
        r#"{"model": {"preset": "tiny"}, "device": "tpu"}"#,
    );
    let (code, _, stderr) = train(&bad, &[]);
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("`device`") && stderr.contains("tpu"),
        "{stderr}"
    );
    let evaluator = write("evaluator.json", r#"{"steps": 1, "device": "cuda:3"}"#);
    assert_refused(
        pelican(
            &[
                "train",
                "evaluator",
                "--data",
                &missing,
                "--out",
                &out,
                "--config",
                &evaluator,
            ],
            &[],
        ),
        "cuda:3",
    );
    // serve's config file: its keys are the flags' names.
    let serve = write(
        "serve.toml",
        "no_default_models = true\ndevice = \"cuda:4\"\n",
    );
    assert_refused(
        pelican(&["serve", "--config", &serve, "--addr", "127.0.0.1:0"], &[]),
        "cuda:4",
    );
    assert!(Path::new(&out).read_dir().is_err(), "nothing was written");
}

#[test]
fn reduced_precision_is_refused_with_its_reason() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing").display().to_string();
    for dtype in ["bf16", "f16"] {
        let (code, _, stderr) = pelican(
            &[
                "evaluator",
                "score",
                "--model",
                &missing,
                "--frames",
                &missing,
                "--instruction",
                "x",
                "--dtype",
                dtype,
            ],
            &[],
        );
        assert_eq!(code, 2, "{stderr}");
        assert!(stderr.contains(&format!("dtype {dtype}")), "{stderr}");
    }
}
