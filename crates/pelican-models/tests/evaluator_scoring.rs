//! The scoring pipeline end to end on the tiny fixture model with its LoRA adapter: raw frames,
//! instruction and checklist in; the last prompt token's hidden state equals transformers' on
//! the same prompt, prefix sharing changes nothing, and scores follow the heads and utility.
#![cfg(feature = "evaluator")]

use candle_core::{DType, Device, IndexOp, Tensor};
use pelican_models::evaluator::heads::{EvaluatorHeads, ScoreOverrides, UtilityConfig};
use pelican_models::evaluator::{Checklist, Evaluator, EvaluatorConfig, RgbFrame};
mod evaluator_common;
use evaluator_common::{fixtures, frame, load, max_abs_diff, spec};

/// A 31-frame video whose even frames are the fixture's 16 sampled frames (odd frames are
/// `filler`), so that uniform sampling of 16 frames picks exactly the fixture's frames.
fn episode(filler: u8) -> (Vec<RgbFrame>, Tensor) {
    let t = load("inputs_scoring.safetensors");
    let raw = t["raw_video_0"].clone();
    let mut frames = Vec::new();
    for i in 0..31 {
        if i % 2 == 0 {
            frames.push(frame(&raw.get(i / 2).unwrap()));
        } else {
            let f = &frames[0];
            frames.push(RgbFrame::new(f.width, f.height, vec![filler; f.data.len()]).unwrap());
        }
    }
    let expected = load("tiny_a/out_scoring.safetensors");
    let h = expected["hidden_lora"].clone();
    let last = h.dim(0).unwrap() - 1;
    (frames, h.i(last).unwrap())
}

fn heads(dir: &std::path::Path, d: usize) {
    let w = |seed: usize, n: usize| -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 7 + seed * 13) % 11) as f32 - 5.0) * 0.01)
            .collect()
    };
    EvaluatorHeads::new(
        d,
        (w(1, d), 0.1),
        (w(2, 5 * d), vec![0.0, 0.1, 0.2, -0.1, 0.3]),
        (w(3, d), -0.2),
    )
    .unwrap()
    .save(dir)
    .unwrap();
}

fn evaluator(heads_dir: &std::path::Path) -> Evaluator {
    let spec = spec();
    let config = EvaluatorConfig {
        utility: UtilityConfig {
            lambda: 0.3,
            tau_succ: 0.5,
        },
        num_frames: 16,
        video_fps: spec["_meta"]["video_fps"].as_f64().unwrap(),
        max_batch: 2,
    };
    let dir = fixtures().join("tiny_a");
    Evaluator::load(
        &dir.join("model"),
        Some(&dir.join("adapter")),
        heads_dir,
        config,
        DType::F32,
        &Device::Cpu,
    )
    .unwrap()
}

fn checklist() -> (String, Checklist) {
    let spec = spec();
    let m = &spec["_meta"];
    let list = |k: &str| {
        m[k].as_array()
            .unwrap()
            .iter()
            .map(|s| s.as_str().unwrap().to_string())
            .collect()
    };
    (
        m["scoring_instruction"].as_str().unwrap().to_string(),
        Checklist {
            success: list("scoring_success"),
            failure: list("scoring_failure"),
        },
    )
}

#[test]
fn pipeline_hidden_matches_transformers_with_and_without_prefix_sharing() {
    let tmp = tempfile::tempdir().unwrap();
    heads(tmp.path(), 64);
    let ev = evaluator(tmp.path());
    let (instruction, checklist) = checklist();
    let (video, expected) = episode(0);
    let (other, _) = episode(200);
    // three videos, batches of two: one shared-prefix batch of 2 and a batch of 1.
    let mut flipped = video.clone();
    flipped.reverse();
    let videos = vec![video.clone(), flipped, other];
    let shared = ev
        .last_hidden(&videos, &instruction, &checklist, true)
        .unwrap();
    let plain = ev
        .last_hidden(&videos, &instruction, &checklist, false)
        .unwrap();
    let d = max_abs_diff(&shared.i(0).unwrap(), &expected);
    println!(
        "pipeline vs transformers: {d:.2e}; shared vs plain: {:.2e}",
        max_abs_diff(&shared, &plain)
    );
    assert!(d <= 1e-4, "last hidden differs from transformers by {d}");
    assert!(max_abs_diff(&shared, &plain) <= 1e-4);
    // the odd frames are never sampled: a different filler gives the same state.
    assert!(max_abs_diff(&shared.i(2).unwrap(), &expected) <= 1e-4);
    // a reversed video is a different input.
    assert!(max_abs_diff(&shared.i(1).unwrap(), &expected) > 1e-2);
}

#[test]
fn scores_follow_heads_and_overrides() {
    let tmp = tempfile::tempdir().unwrap();
    heads(tmp.path(), 64);
    let ev = evaluator(tmp.path());
    let (instruction, checklist) = checklist();
    let (video, expected) = episode(0);
    let scores = ev
        .score(
            std::slice::from_ref(&video),
            &instruction,
            &checklist,
            &ScoreOverrides::default(),
        )
        .unwrap();
    let h = ev.heads(&expected.to_vec1::<f32>().unwrap()).unwrap();
    let s = scores[0];
    assert!((s.q - h.q).abs() < 1e-5 && (s.p - h.p).abs() < 1e-5 && (s.a - h.a).abs() < 1e-5);
    assert!((s.u - h.a * (h.q + 0.3 * (1.0 - h.q) * h.p)).abs() < 1e-5);
    assert_eq!(s.z, h.q >= 0.5);
    let o = ScoreOverrides {
        lambda: Some(1.0),
        tau_succ: Some(0.0),
    };
    let s2 = ev.score(&[video], &instruction, &checklist, &o).unwrap()[0];
    assert!((s2.u - h.a * (h.q + (1.0 - h.q) * h.p)).abs() < 1e-5);
    assert!(s2.z);
    let bad = ScoreOverrides {
        lambda: Some(-0.1),
        tau_succ: None,
    };
    assert!(ev.score(&[], &instruction, &checklist, &bad).is_err());
    assert!(
        ev.score(
            &[vec![]],
            &instruction,
            &checklist,
            &ScoreOverrides::default()
        )
        .is_err()
    );
}

#[test]
fn evaluator_can_move_to_a_backend_thread() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Evaluator>();
    send_sync::<pelican_models::evaluator::EvaluatorError>();
}
