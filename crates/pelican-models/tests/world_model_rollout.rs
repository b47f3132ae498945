//! Batched multi-candidate rollouts (the engine's API; report Sec. 3.4).
#![cfg(feature = "world-model")]

mod world_model_common;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

use candle_core::{Device, Tensor};
use pelican_models::world_model::flow::randn;
use pelican_models::world_model::rollout::{
    CandidateActions, CandidateRollout, RolloutMode, RolloutOptions, RolloutRequest, RolloutStats,
    rollout,
};
use pelican_models::world_model::{DitConfig, TextInput, WorldModel, WorldModelError};
use world_model_common::*;

fn candidates(m: usize, seed: u64) -> (Tensor, Vec<CandidateActions>) {
    let cfg = DitConfig::tiny();
    let (c, a) = (cfg.latent_channels, cfg.action.as_ref().unwrap().action_dim);
    let mut r = rng(seed);
    let dev = Device::Cpu;
    let first = randn(&mut r, &[c, 1, 4, 4], &dev).unwrap();
    let state = randn(&mut r, &[1, a], &dev).unwrap();
    let v0 = randn(&mut r, &[c, 1, 4, 4], &dev).unwrap();
    let cands = (0..m)
        .map(|_| CandidateActions {
            values: Some(
                Tensor::cat(&[&state, &randn(&mut r, &[8, a], &dev).unwrap()], 0).unwrap(),
            ),
            video_latents: Some(
                Tensor::cat(&[&v0, &randn(&mut r, &[c, 2, 4, 4], &dev).unwrap()], 1).unwrap(),
            ),
        })
        .collect();
    (first, cands)
}

fn run(
    model: &WorldModel,
    first: &Tensor,
    cands: &[CandidateActions],
    seed: u64,
    opts: &RolloutOptions,
) -> (Vec<CandidateRollout>, RolloutStats) {
    let text = TextInput::Tasks(vec![1]);
    let req = RolloutRequest {
        first_latent: first,
        candidates: cands,
        text: &text,
        latent_frames: 3,
        seed,
    };
    let mut out = Vec::new();
    let stats = rollout(model, None, &req, opts, &mut |c| {
        out.push(c);
        Ok(())
    })
    .unwrap();
    (out, stats)
}

#[test]
fn rollouts_are_deterministic_per_seed_and_independent_of_batching() {
    let model = tiny_model(1);
    perturb_all(&model, 0.05, 2);
    let (first, cands) = candidates(4, 3);
    let opts = RolloutOptions {
        max_batch: 4,
        ..Default::default()
    };
    let (a, stats) = run(&model, &first, &cands, 7, &opts);
    assert!(stats.shared_prefill);
    // 1 shared prefill, 4 denoising passes per generated frame, and a commit pass for every
    // generated frame but the last (nothing attends to it).
    assert_eq!(stats.network_passes, 1 + 2 * 4 + 1);
    assert_eq!(
        a.iter().map(|c| c.index).collect::<Vec<_>>(),
        vec![0, 1, 2, 3]
    );
    assert_eq!(a[0].latents.dims(), &[4, 3, 4, 4]);
    assert!(
        !a[0].latents.track_op(),
        "rollouts must not keep the autograd graph alive"
    );
    assert_eq!(
        max_abs_diff(&a[2].latents.narrow(1, 0, 1).unwrap(), &first),
        0.0,
        "first frame is kept"
    );
    let (b, _) = run(&model, &first, &cands, 7, &opts);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(max_abs_diff(&x.latents, &y.latents), 0.0);
    }
    let (c, _) = run(&model, &first, &cands, 8, &opts);
    assert!(
        max_abs_diff(&a[0].latents, &c[0].latents) > 1e-3,
        "another seed gives another rollout"
    );
    // Sub-batches of one give the same candidates (noise is per candidate).
    let (d, stats1) = run(
        &model,
        &first,
        &cands,
        7,
        &RolloutOptions {
            max_batch: 1,
            ..Default::default()
        },
    );
    assert_eq!(stats1.sub_batches, 4);
    for (x, y) in a.iter().zip(&d) {
        assert!(max_abs_diff(&x.latents, &y.latents) < 1e-4);
    }
    // Different actions give different futures.
    assert!(max_abs_diff(&a[0].latents, &a[1].latents) > 1e-3);
}

#[test]
fn shared_prefill_equals_a_batched_prefill() {
    let model = tiny_model(4);
    perturb_all(&model, 0.05, 5);
    let (first, mut cands) = candidates(3, 6);
    let (shared, s1) = run(&model, &first, &cands, 9, &RolloutOptions::default());
    assert!(s1.shared_prefill);
    // Make candidate 2's state differ in frame 0: the prefill can no longer be shared.
    let v = cands[2].values.clone().unwrap();
    cands[2].values = Some(
        Tensor::cat(
            &[
                &(v.narrow(0, 0, 1).unwrap() + 0.5).unwrap(),
                &v.narrow(0, 1, 8).unwrap(),
            ],
            0,
        )
        .unwrap(),
    );
    let (unshared, s2) = run(&model, &first, &cands, 9, &RolloutOptions::default());
    assert!(!s2.shared_prefill);
    for i in 0..2 {
        assert!(
            max_abs_diff(&shared[i].latents, &unshared[i].latents) < 1e-4,
            "candidate {i}"
        );
    }
    assert!(max_abs_diff(&shared[2].latents, &unshared[2].latents) > 1e-4);
}

#[test]
fn bidirectional_mode_runs_the_euler_sampler() {
    let model = tiny_model(7);
    perturb_all(&model, 0.05, 8);
    let (first, cands) = candidates(2, 9);
    let opts = RolloutOptions {
        mode: RolloutMode::Bidirectional {
            steps: 6,
            shift: 3.0,
        },
        ..Default::default()
    };
    let (out, stats) = run(&model, &first, &cands, 1, &opts);
    assert_eq!(stats.network_passes, 6);
    assert_eq!(out.len(), 2);
    assert!(
        out[0]
            .latents
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .all(|x| x.is_finite())
    );
}

#[test]
fn cancellation_deadline_and_bad_inputs_stop_a_rollout() {
    let model = tiny_model(10);
    let (first, cands) = candidates(2, 11);
    let text = TextInput::Tasks(vec![0]);
    let req = RolloutRequest {
        first_latent: &first,
        candidates: &cands,
        text: &text,
        latent_frames: 3,
        seed: 0,
    };
    let cancel = Arc::new(AtomicBool::new(true));
    let opts = RolloutOptions {
        cancel: Some(cancel),
        ..Default::default()
    };
    let err = rollout(&model, None, &req, &opts, &mut |_| Ok(())).unwrap_err();
    assert!(
        matches!(err, WorldModelError::Cancelled { steps_done: 0 }),
        "{err}"
    );
    let opts = RolloutOptions {
        deadline: Some(Instant::now()),
        ..Default::default()
    };
    let err = rollout(&model, None, &req, &opts, &mut |_| Ok(())).unwrap_err();
    assert!(
        matches!(err, WorldModelError::DeadlineExceeded { .. }),
        "{err}"
    );
    let opts = RolloutOptions {
        decode: true,
        ..Default::default()
    };
    let err = rollout(&model, None, &req, &opts, &mut |_| Ok(()))
        .unwrap_err()
        .to_string();
    assert!(err.contains("decode"), "{err}");
    let bad = RolloutRequest {
        latent_frames: 1,
        ..req.clone()
    };
    let err = rollout(&model, None, &bad, &RolloutOptions::default(), &mut |_| {
        Ok(())
    })
    .unwrap_err()
    .to_string();
    assert!(err.contains("latent_frames"), "{err}");
    let wrong_first = Tensor::zeros((3, 1, 4, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
    let bad = RolloutRequest {
        first_latent: &wrong_first,
        ..req
    };
    let err = rollout(&model, None, &bad, &RolloutOptions::default(), &mut |_| {
        Ok(())
    })
    .unwrap_err()
    .to_string();
    assert!(err.contains("first_latent"), "{err}");
}
