//! World-model DiT behaviour on CPU with tiny configs (report Sec. 3.3, 3.4).
#![cfg(feature = "world-model")]

mod world_model_common;

use candle_core::{Device, Tensor};
use pelican_models::world_model::causal::{SlotLayout, cached_pass};
use pelican_models::world_model::flow::{flow_batch, flow_loss, randn};
use pelican_models::world_model::{
    ActionConditions, DitConfig, DitInput, KvCache, ModelAttention, Params, Window, WorldModel,
    parameter_report,
};
use world_model_common::*;

fn cond_mask(b: usize, t: usize, n_cond: usize) -> Tensor {
    let v: Vec<f32> = (0..b)
        .flat_map(|_| (0..t).map(move |f| if f < n_cond { 1.0 } else { 0.0 }))
        .collect();
    Tensor::from_vec(v, (b, t), &Device::Cpu).expect("mask")
}

fn forward_full(
    model: &WorldModel,
    latents: &Tensor,
    sigma: &Tensor,
    clip: &Clip,
    actions: Option<&ActionConditions>,
    mask: Option<&Tensor>,
) -> Tensor {
    let (b, _, t, _, _) = latents.dims5().expect("dims");
    let positions: Vec<usize> = (0..t).collect();
    let cm = cond_mask(b, t, 1);
    let inp = DitInput {
        latents,
        cond_mask: &cm,
        sigma,
        positions: &positions,
        text: &clip.text,
        actions,
        routed_scale: 1.0,
    };
    model
        .forward(&inp, ModelAttention::Full(mask))
        .expect("forward")
        .velocity
}

fn per_frame_sigma(b: usize, t: usize, seed: u64) -> Tensor {
    let v: Vec<f32> = (0..b * t)
        .map(|i| {
            if i % t == 0 {
                0.0
            } else {
                ((i as u64 * 7919 + seed) % 97) as f32 / 97.0
            }
        })
        .collect();
    Tensor::from_vec(v, (b, t), &Device::Cpu).expect("sigma")
}

#[test]
fn every_parameter_gets_a_nonzero_gradient() {
    let model = tiny_model(1);
    perturb_all(&model, 0.05, 2);
    let clip = random_clip(2, 4, 4, 4, 3);
    let noise = randn(&mut rng(4), clip.latents.dims(), &Device::Cpu).expect("noise");
    let batch = flow_batch(&clip.latents, 1, &[0.3, 0.8], &noise).expect("batch");
    let positions: Vec<usize> = (0..4).collect();
    let inp = DitInput {
        latents: &batch.latents,
        cond_mask: &batch.cond_mask,
        sigma: &batch.sigma,
        positions: &positions,
        text: &clip.text,
        actions: Some(&clip.actions),
        routed_scale: 0.5,
    };
    let out = model
        .forward(&inp, ModelAttention::Full(None))
        .expect("forward");
    let mut loss = flow_loss(&out.velocity, &batch.target, &batch.loss_mask).expect("loss");
    if let Some(aux) = model.moe_balance_loss(&out.routing).expect("aux") {
        loss = (loss + aux).expect("sum");
    }
    let grads = loss.backward().expect("backward");
    let data = model.params().varmap().data().lock().expect("varmap");
    let mut missing = Vec::new();
    for (name, var) in data.iter() {
        let ok = grads
            .get(var.as_tensor())
            .map(|g| {
                g.abs()
                    .and_then(|a| a.sum_all())
                    .and_then(|s| s.to_scalar::<f32>())
                    .unwrap_or(0.0)
                    > 0.0
            })
            .unwrap_or(false);
        if !ok {
            missing.push(name.clone());
        }
    }
    assert!(data.len() > 100, "tiny model has {} tensors", data.len());
    assert!(
        missing.is_empty(),
        "parameters without gradient: {missing:?}"
    );
}

#[test]
fn zero_initialised_action_pathways_leave_the_base_output_unchanged() {
    let model = tiny_model(5);
    // Train-like state everywhere except the zero-initialised action projections.
    perturb_matching(
        &model,
        &["adaln_modulation", "final_layer", "x_embedder"],
        0.05,
        6,
    );
    let copied = model.init_context_from_main().expect("init context");
    assert!(
        copied > 10,
        "context blocks copied {copied} tensors from main blocks"
    );
    let clip = random_clip(2, 3, 4, 4, 7);
    let sigma = per_frame_sigma(2, 3, 1);
    let base = forward_full(&model, &clip.latents, &sigma, &clip, None, None);
    let with = forward_full(
        &model,
        &clip.latents,
        &sigma,
        &clip,
        Some(&clip.actions),
        None,
    );
    assert_eq!(max_abs_diff(&base, &with), 0.0);
    let other = random_clip(2, 3, 4, 4, 8);
    let with_other = forward_full(
        &model,
        &clip.latents,
        &sigma,
        &clip,
        Some(&other.actions),
        None,
    );
    assert_eq!(max_abs_diff(&base, &with_other), 0.0);
}

#[test]
fn changing_actions_changes_the_output_once_the_pathways_are_trained() {
    let model = tiny_model(9);
    perturb_all(&model, 0.05, 10);
    let clip = random_clip(1, 3, 4, 4, 11);
    let other = random_clip(1, 3, 4, 4, 12);
    let sigma = per_frame_sigma(1, 3, 2);
    let base = forward_full(
        &model,
        &clip.latents,
        &sigma,
        &clip,
        Some(&clip.actions),
        None,
    );
    let values_only = ActionConditions {
        values: other.actions.values.clone(),
        video_latents: clip.actions.video_latents.clone(),
    };
    let video_only = ActionConditions {
        values: clip.actions.values.clone(),
        video_latents: other.actions.video_latents.clone(),
    };
    let dv = max_abs_diff(
        &base,
        &forward_full(
            &model,
            &clip.latents,
            &sigma,
            &clip,
            Some(&values_only),
            None,
        ),
    );
    let dw = max_abs_diff(
        &base,
        &forward_full(
            &model,
            &clip.latents,
            &sigma,
            &clip,
            Some(&video_only),
            None,
        ),
    );
    assert!(dv > 1e-3, "action values moved the output by only {dv}");
    assert!(dw > 1e-3, "action video moved the output by only {dw}");
}

fn streaming_matches_masked(window: Option<Window>, t: usize) {
    let model = tiny_model(13);
    perturb_all(&model, 0.05, 14);
    let clip = random_clip(2, t, 4, 4, 15);
    let sigma = per_frame_sigma(2, t, 3);
    let mask = SlotLayout::block_causal(t)
        .mask(16, window, &Device::Cpu)
        .expect("mask");
    let full = forward_full(
        &model,
        &clip.latents,
        &sigma,
        &clip,
        Some(&clip.actions),
        Some(&mask),
    );
    let sig = sigma.to_vec2::<f32>().expect("sigma");
    // Sigma differs per batch row, while a cached pass takes one sigma per chunk: stream each
    // row on its own cache, one chunk per pass, committed as processed.
    for (bi, row_sigma) in sig.iter().enumerate() {
        let row_clip = Clip {
            latents: clip.latents.narrow(0, bi, 1).expect("row"),
            actions: ActionConditions {
                values: clip
                    .actions
                    .values
                    .as_ref()
                    .map(|v| v.narrow(0, bi, 1).expect("row")),
                video_latents: clip
                    .actions
                    .video_latents
                    .as_ref()
                    .map(|v| v.narrow(0, bi, 1).expect("row")),
            },
            text: pelican_models::world_model::TextInput::Tasks(vec![bi as u32 % 3]),
        };
        let mut cache_b = KvCache::new(model.num_attention_layers(), window);
        for (f, &frame_sigma) in row_sigma.iter().enumerate() {
            let x = row_clip.latents.narrow(2, f, 1).expect("frame");
            let v = cached_pass(
                &model,
                &mut cache_b,
                &x,
                f,
                frame_sigma as f64,
                f == 0,
                &row_clip.text,
                Some(&row_clip.actions),
                true,
            )
            .expect("cached pass");
            let want = full
                .narrow(0, bi, 1)
                .expect("row")
                .narrow(2, f, 1)
                .expect("frame");
            let d = max_abs_diff(&v, &want);
            assert!(
                d <= 1e-5,
                "batch {bi} frame {f}: streaming differs from block-causal by {d}"
            );
        }
    }
}

#[test]
fn streaming_with_kv_cache_equals_the_full_block_causal_forward() {
    streaming_matches_masked(None, 4);
}

#[test]
fn rolling_window_streaming_equals_the_windowed_block_causal_forward() {
    streaming_matches_masked(
        Some(Window {
            sink_frames: 1,
            window_frames: 1,
        }),
        5,
    );
}

#[test]
fn outputs_of_chunk_k_do_not_depend_on_later_chunks() {
    let model = tiny_model(16);
    perturb_all(&model, 0.05, 17);
    let t = 4;
    let clip = random_clip(1, t, 4, 4, 18);
    let other = random_clip(1, t, 4, 4, 19);
    let sigma = per_frame_sigma(1, t, 4);
    let mask = SlotLayout::block_causal(t)
        .mask(16, None, &Device::Cpu)
        .expect("mask");
    let k = 1;
    // Replace frames after k in the latents, the action video and the action values.
    let lat = Tensor::cat(
        &[
            clip.latents.narrow(2, 0, k + 1).expect("a"),
            other.latents.narrow(2, k + 1, t - k - 1).expect("b"),
        ],
        2,
    )
    .expect("cat");
    let vid = |c: &Clip| c.actions.video_latents.clone().expect("video");
    let video = Tensor::cat(
        &[
            vid(&clip).narrow(2, 0, k + 1).expect("a"),
            vid(&other).narrow(2, k + 1, t - k - 1).expect("b"),
        ],
        2,
    )
    .expect("cat");
    let vals = |c: &Clip| c.actions.values.clone().expect("values");
    let keep = 1 + 4 * k; // video frames 0..=4k belong to latent frames 0..=k
    let values = Tensor::cat(
        &[
            vals(&clip).narrow(1, 0, keep).expect("a"),
            vals(&other)
                .narrow(1, keep, 4 * (t - 1) + 1 - keep)
                .expect("b"),
        ],
        1,
    )
    .expect("cat");
    let changed = ActionConditions {
        values: Some(values),
        video_latents: Some(video),
    };
    let a = forward_full(
        &model,
        &clip.latents,
        &sigma,
        &clip,
        Some(&clip.actions),
        Some(&mask),
    );
    let b = forward_full(&model, &lat, &sigma, &clip, Some(&changed), Some(&mask));
    let early = max_abs_diff(
        &a.narrow(2, 0, k + 1).expect("early"),
        &b.narrow(2, 0, k + 1).expect("early"),
    );
    let late = max_abs_diff(
        &a.narrow(2, k + 1, 1).expect("late"),
        &b.narrow(2, k + 1, 1).expect("late"),
    );
    assert!(early <= 1e-6, "chunks <= {k} changed by {early}");
    assert!(late > 1e-3, "chunk {} should change, moved {late}", k + 1);
    // Without the mask the model is bidirectional and early chunks do change.
    let a_full = forward_full(
        &model,
        &clip.latents,
        &sigma,
        &clip,
        Some(&clip.actions),
        None,
    );
    let b_full = forward_full(&model, &lat, &sigma, &clip, Some(&changed), None);
    let leak = max_abs_diff(
        &a_full.narrow(2, 0, 1).expect("e"),
        &b_full.narrow(2, 0, 1).expect("e"),
    );
    assert!(
        leak > 1e-4,
        "bidirectional frame 0 should see later frames, moved {leak}"
    );
}

#[test]
fn parameter_counts_match_allocation_and_presets() {
    let model = tiny_model(20);
    let allocated: usize = model
        .params()
        .varmap()
        .all_vars()
        .iter()
        .map(|v| v.elem_count())
        .sum();
    let report = parameter_report(&DitConfig::tiny()).expect("count");
    assert_eq!(report.moe.total as usize, allocated);
    assert!(report.moe.active < report.moe.total);
    let cpu = parameter_report(&DitConfig::cpu_small()).expect("count");
    assert!(
        (3_000_000..8_000_000).contains(&cpu.moe.total),
        "cpu preset has {} parameters",
        cpu.moe.total
    );
    let big = parameter_report(&DitConfig::report()).expect("count");
    assert!(
        big.dense.total > 1_500_000_000 && big.moe.total > big.dense.total,
        "{big:?}"
    );
    println!("cpu_small: {cpu:?}\nreport: {big:?}");
    let _ = Params::counting();
}

#[test]
fn bad_inputs_name_the_field_and_the_limit() {
    let model = tiny_model(21);
    let clip = random_clip(1, 3, 4, 4, 22);
    let sigma = per_frame_sigma(1, 3, 5);
    let cm = cond_mask(1, 3, 1);
    let run = |latents: &Tensor,
               sigma: &Tensor,
               positions: &[usize],
               text: &pelican_models::world_model::TextInput| {
        let inp = DitInput {
            latents,
            cond_mask: &cm,
            sigma,
            positions,
            text,
            actions: Some(&clip.actions),
            routed_scale: 1.0,
        };
        model
            .forward(&inp, ModelAttention::Full(None))
            .unwrap_err()
            .to_string()
    };
    let wrong_c = randn(&mut rng(1), &[1, 3, 3, 4, 4], &Device::Cpu).unwrap();
    assert!(
        run(&wrong_c, &sigma, &[0, 1, 2], &clip.text)
            .contains("`latents`: 3 channels, model expects 4")
    );
    assert!(run(&clip.latents, &sigma, &[0, 1], &clip.text).contains("`positions`"));
    let bad_sigma = per_frame_sigma(1, 2, 5);
    assert!(run(&clip.latents, &bad_sigma, &[0, 1, 2], &clip.text).contains("`sigma`"));
    let bad_task = pelican_models::world_model::TextInput::Tasks(vec![7]);
    assert!(run(&clip.latents, &sigma, &[0, 1, 2], &bad_task).contains("task id 7 >= num_tasks 3"));
    assert!(run(&clip.latents, &sigma, &[0, 1, 5], &clip.text).contains("actions"));
    let mut cfg = DitConfig::tiny();
    cfg.moe.as_mut().unwrap().top_k = 9;
    let err = WorldModel::new(&cfg, &Params::new(0, &Device::Cpu))
        .unwrap_err()
        .to_string();
    assert!(err.contains("moe.top_k") && err.contains("1..=8"), "{err}");
}
