//! `pelican evaluator forward` and `score` on the tiny Qwen3-VL fixture: the CLI writes what
//! transformers + peft recorded (fixtures from tools/fixtures/evaluator/).

use std::path::{Path, PathBuf};
use std::process::Command;

use candle_core::{Device, Tensor};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../pelican-models/tests/fixtures/evaluator")
}

fn pelican(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args(args)
        .output()
        .expect("run pelican");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

#[test]
fn forward_matches_transformers_with_the_adapter_merged() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.safetensors");
    let model = fixtures().join("tiny_b");
    let (code, stdout, stderr) = pelican(&[
        "evaluator",
        "forward",
        "--model",
        model.join("model").to_str().unwrap(),
        "--adapter",
        model.join("adapter").to_str().unwrap(),
        "--inputs",
        fixtures()
            .join("inputs_image_video.safetensors")
            .to_str()
            .unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("\"seq_len\""), "{stdout}");
    let got = candle_core::safetensors::load(&out, &Device::Cpu).unwrap();
    let expected =
        candle_core::safetensors::load(model.join("out_image_video.safetensors"), &Device::Cpu)
            .unwrap();
    let hidden = got["hidden"].squeeze(0).unwrap();
    let logits = got["logits"].squeeze(0).unwrap();
    let dh = max_abs_diff(&hidden, &expected["hidden_lora"]);
    let dl = max_abs_diff(&logits, &expected["logits_lora"]);
    assert!(
        dh <= 1e-4,
        "hidden differs from peft's merged model by {dh}"
    );
    assert!(dl <= 1e-4, "logits differ from peft's merged model by {dl}");
}

#[test]
fn score_prints_scores_for_a_folder_of_frames() {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    for t in 0..6u8 {
        let img = image::RgbImage::from_fn(32, 24, |x, y| {
            image::Rgb([(x as u8).wrapping_mul(7), (y as u8).wrapping_mul(9), t * 40])
        });
        img.save(frames.join(format!("frame_{t:04}.png"))).unwrap();
    }
    let heads = dir.path().join("heads");
    std::fs::create_dir(&heads).unwrap();
    let d = 64;
    let w = |seed: usize, n: usize| -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 5 + seed * 3) % 9) as f32 - 4.0) * 0.05)
            .collect()
    };
    pelican_models::evaluator::EvaluatorHeads::new(
        d,
        (w(1, d), 0.2),
        (w(2, 5 * d), vec![0.0, 0.1, 0.2, 0.3, 0.4]),
        (w(3, d), 0.1),
    )
    .unwrap()
    .save(&heads)
    .unwrap();
    let model = fixtures().join("tiny_a");
    let (code, stdout, stderr) = pelican(&[
        "evaluator",
        "score",
        "--model",
        model.join("model").to_str().unwrap(),
        "--adapter",
        model.join("adapter").to_str().unwrap(),
        "--heads",
        heads.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
        "--instruction",
        "lift the cube",
        "--lambda",
        "0.4",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let (q, p, a, u) = (
        v["q"].as_f64().unwrap(),
        v["p"].as_f64().unwrap(),
        v["a"].as_f64().unwrap(),
        v["u"].as_f64().unwrap(),
    );
    assert!((u - a * (q + 0.4 * (1.0 - q) * p)).abs() < 1e-9, "{stdout}");
    assert_eq!(v["lambda"], 0.4);

    // An out-of-range override is refused with the field name.
    let (code, _, stderr) = pelican(&[
        "evaluator",
        "score",
        "--model",
        model.join("model").to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
        "--instruction",
        "lift the cube",
        "--lambda",
        "2",
    ]);
    assert_eq!(code, 2);
    assert!(stderr.contains("`lambda`"), "{stderr}");
}
