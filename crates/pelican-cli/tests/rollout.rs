//! `pelican rollout` on a tiny random world-model checkpoint built here (`DitConfig::tiny()`
//! with 28-d actions and a fitted patch tokenizer): frames and GIFs per candidate,
//! deterministic per seed.

use std::path::Path;
use std::process::Command;

use candle_core::{Device, Tensor};
use pelican_models::tokenizer::PatchTokenizer;
use pelican_models::tokenizer::patch::PatchTokenizerConfig;
use pelican_models::world_model::{DitConfig, Params, WorldModel};

const SIZE: usize = 64;
const ROWS: usize = 5;

fn write_checkpoint(dir: &Path) {
    let mut cfg = DitConfig::tiny();
    let action = cfg.action.as_mut().unwrap();
    action.action_dim = 28;
    action.delta_scale = vec![1.0; 28];
    let model = WorldModel::new(&cfg, &Params::new(5, &Device::Cpu)).unwrap();
    {
        // Non-zero values in the zero-initialised pathways, as after training.
        let data = model.params().varmap().data().lock().unwrap();
        for var in data.values() {
            let noise = Tensor::randn(0f32, 0.05, var.dims(), &Device::Cpu).unwrap();
            var.set(&(var.as_tensor() + noise).unwrap()).unwrap();
        }
    }
    pelican_train::world_model::save_model(dir, &model).unwrap();
    std::fs::write(
        dir.join("tasks.json"),
        r#"["pick up the cube", "open the drawer", "push the block"]"#,
    )
    .unwrap();
    let videos: Vec<Tensor> = (0..3)
        .map(|_| Tensor::rand(-1f32, 1f32, (1, 3, ROWS, SIZE, SIZE), &Device::Cpu).unwrap())
        .collect();
    PatchTokenizer::fit(
        PatchTokenizerConfig {
            latent_channels: cfg.latent_channels,
            ..PatchTokenizerConfig::default()
        },
        &videos,
    )
    .unwrap()
    .save(&dir.join("tokenizer"))
    .unwrap();
}

fn panda_rows(m: usize) -> Vec<Vec<f64>> {
    (0..ROWS)
        .map(|t| {
            let s = t as f64 * 0.05 * (1 + m) as f64;
            vec![s, -0.3, 0.0, -2.0 + s, 0.0, 1.8, 0.8, 0.03]
        })
        .collect()
}

#[test]
fn rollout_writes_frames_per_candidate_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("model");
    write_checkpoint(&model);
    let frame = dir.path().join("x0.png");
    image::RgbImage::from_fn(SIZE as u32, SIZE as u32, |x, y| {
        image::Rgb([(x * 4) as u8, (y * 4) as u8, 80])
    })
    .save(&frame)
    .unwrap();
    let camera = dir.path().join("camera.json");
    std::fs::write(
        &camera,
        r#"{"fx":60,"fy":60,"cx":32,"cy":32,"width":64,"height":64,
            "T_cam":[0,-1,0,0, 0,0,-1,0.5, 1,0,0,1.8, 0,0,0,1]}"#,
    )
    .unwrap();
    let actions = dir.path().join("actions.json");
    std::fs::write(
        &actions,
        serde_json::to_string(&vec![panda_rows(0), panda_rows(1)]).unwrap(),
    )
    .unwrap();
    let run = |out: &Path, seed: &str| {
        Command::new(env!("CARGO_BIN_EXE_pelican"))
            .arg("rollout")
            .arg("--model")
            .arg(&model)
            .arg("--frame")
            .arg(&frame)
            .args([
                "--instruction",
                "pick up the cube",
                "--robot",
                "franka_panda",
            ])
            .arg("--camera")
            .arg(&camera)
            .arg("--actions")
            .arg(&actions)
            .arg("--out")
            .arg(out)
            .args(["--seed", seed])
            .current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).join("../.."))
            .output()
            .unwrap()
    };
    let read = |out: &Path, m: usize, t: usize| {
        image::open(out.join(format!("candidate_{m:02}/frame_{t:04}.png")))
            .unwrap()
            .to_rgb8()
            .into_raw()
    };
    let a = dir.path().join("a");
    let result = run(&a, "7");
    assert!(
        result.status.success(),
        "{}",
        String::from_utf8_lossy(&result.stderr)
    );
    for m in 0..2 {
        assert!(a.join(format!("candidate_{m:02}/rollout.gif")).is_file());
        assert_eq!(read(&a, m, ROWS - 1).len(), SIZE * SIZE * 3);
    }
    assert_ne!(
        read(&a, 0, ROWS - 1),
        read(&a, 1, ROWS - 1),
        "actions change the rollout"
    );
    let b = dir.path().join("b");
    assert!(run(&b, "7").status.success());
    let c = dir.path().join("c");
    assert!(run(&c, "8").status.success());
    assert_eq!(
        read(&a, 1, ROWS - 1),
        read(&b, 1, ROWS - 1),
        "same seed, same frames"
    );
    assert_ne!(
        read(&a, 1, ROWS - 1),
        read(&c, 1, ROWS - 1),
        "other seed, other frames"
    );

    let bad = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .arg("rollout")
        .arg("--model")
        .arg(&model)
        .arg("--frame")
        .arg(&frame)
        .args(["--instruction", "fold the towel", "--robot", "franka_panda"])
        .arg("--camera")
        .arg(&camera)
        .arg("--actions")
        .arg(&actions)
        .arg("--out")
        .arg(dir.path().join("d"))
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("instruction"));
}
