//! The world models against their PyTorch twin (fixtures from
//! `tools/fixtures/world_model/gen_twin_fixtures.py`; the twin under
//! `tools/fixtures/world_model/twin/` re-implements the architecture of docs/ARCHITECTURE.md,
//! "World-model backbones", in ordinary torch ops and computes in float64 from the float32
//! weights). Checked: the DiT forward (bidirectional with action FiLM and action-video Context
//! Blocks, and under the teacher-forcing block-causal mask), the Euler sampler, the 4-step
//! causal student rollout through the KV cache (with and without a rolling window), the
//! gradients of one flow-matching step (report Sec. 3.1, 3.3, 3.4), the same for the dense
//! variant with external text embeddings, the patch tokenizer (encode, decode, fit) and the
//! pixel_unet backbone (one step, its gradients and a batched u8 rollout).
//!
//! Metric: maximum absolute error, every value here being O(1); a gradient tensor's error is
//! taken relative to `max(1, max |g|)` of that tensor.
#![cfg(feature = "world-model")]

mod world_model_common;

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Tensor};
use pelican_models::pixel::{
    PixelCandidate, PixelConfig, PixelRolloutOptions, PixelRolloutRequest, PixelUnet,
    PixelWorldModel,
};
use pelican_models::tokenizer::patch::PatchTokenizerConfig;
use pelican_models::tokenizer::{PatchTokenizer, VideoTokenizer};
use pelican_models::world_model::causal::{
    ChunkSolver, SlotLayout, StreamHooks, generate_streaming, prefill,
};
use pelican_models::world_model::flow::{FlowBatch, flow_batch, flow_loss, sample_bidirectional};
use pelican_models::world_model::{
    ActionConditions, DitInput, DitOutput, KvCache, ModelAttention, TextInput, Window, WorldModel,
    load_model,
};
use world_model_common::{max_abs, max_abs_diff, test_device};

/// The bound every check is held to.
const TOL: f32 = 1e-4;

fn dir() -> PathBuf {
    // `CARGO_MANIFEST_DIR` at run time where set (cargo test sets it; tools/gpu/check.sh sets
    // it for test binaries built on another machine), else where this was compiled.
    let crate_dir = std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    crate_dir.join("tests/fixtures/world_model/twin")
}

fn io(name: &str) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(dir().join(name), &test_device()).expect("fixture loads")
}

fn get<'a>(io: &'a HashMap<String, Tensor>, name: &str) -> &'a Tensor {
    io.get(name)
        .unwrap_or_else(|| panic!("fixture tensor {name} missing"))
}

/// Largest absolute difference of two tensors of one shape, in f32.
fn error(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims(), "shapes differ");
    let f32 = |t: &Tensor| t.to_dtype(DType::F32).unwrap();
    max_abs_diff(&f32(a), &f32(b))
}

fn close(what: &str, ours: &Tensor, twin: &Tensor) {
    let e = error(ours, twin);
    eprintln!(
        "{what}: max abs error {e:.3e} (values up to {:.3})",
        max_abs(twin)
    );
    assert!(e <= TOL, "{what}: max abs error {e:e} > {TOL:e}");
}

/// [`close`], and the twin's values are far from zero, so zeros could not pass.
fn check(what: &str, ours: &Tensor, twin: &Tensor) {
    close(what, ours, twin);
    assert!(max_abs(twin) > 100.0 * TOL, "{what}: fixture is degenerate");
}

/// Names of a safetensors file.
fn names_in(path: &Path) -> BTreeSet<String> {
    candle_core::safetensors::load(path, &test_device())
        .expect("weights load")
        .into_keys()
        .collect()
}

/// Names of a VarMap's variables.
fn names_of(varmap: &candle_nn::VarMap) -> BTreeSet<String> {
    varmap.data().lock().unwrap().keys().cloned().collect()
}

/// The velocity and routing of `model` on the twin's `{case}_latents`, `{case}_cond_mask` and
/// `{case}_sigma` at every latent position, or at `positions` where given (routed scale 1).
fn forward_case(
    model: &WorldModel,
    io: &HashMap<String, Tensor>,
    case: &str,
    conditions: (&TextInput, Option<&ActionConditions>),
    positions: Option<&[usize]>,
    attention: ModelAttention<'_>,
) -> DitOutput {
    let latents = get(io, &format!("{case}_latents"));
    let every: Vec<usize> = (0..latents.dim(2).unwrap()).collect();
    let (text, actions) = conditions;
    let inp = DitInput {
        latents,
        cond_mask: get(io, &format!("{case}_cond_mask")),
        sigma: get(io, &format!("{case}_sigma")),
        positions: positions.unwrap_or(&every),
        text,
        actions,
        routed_scale: 1.0,
    };
    model.forward(&inp, attention).unwrap()
}

/// The flow-matching batch of the twin's `fm_clean`, `fm_sigmas` and `fm_noise` with `n_cond`
/// conditioning frames, the model's output on it (full attention) and the positions used.
fn flow_case(
    model: &WorldModel,
    io: &HashMap<String, Tensor>,
    n_cond: usize,
    conditions: (&TextInput, Option<&ActionConditions>),
    routed_scale: f64,
) -> (FlowBatch, DitOutput) {
    let clean = get(io, "fm_clean");
    let sigmas: Vec<f64> = get(io, "fm_sigmas")
        .to_vec1::<f32>()
        .unwrap()
        .into_iter()
        .map(f64::from)
        .collect();
    let fb = flow_batch(clean, n_cond, &sigmas, get(io, "fm_noise")).unwrap();
    let positions: Vec<usize> = (0..clean.dim(2).unwrap()).collect();
    let (text, actions) = conditions;
    let out = model
        .forward(
            &DitInput {
                latents: &fb.latents,
                cond_mask: &fb.cond_mask,
                sigma: &fb.sigma,
                positions: &positions,
                text,
                actions,
                routed_scale,
            },
            ModelAttention::Full(None),
        )
        .unwrap();
    (fb, out)
}

/// The rows of `t` along its first dimension, each flattened.
fn rows_of<T: candle_core::WithDType>(t: &Tensor) -> Vec<Vec<T>> {
    (0..t.dim(0).unwrap())
        .map(|k| {
            t.get(k)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<T>()
                .unwrap()
        })
        .collect()
}

struct Dit {
    model: WorldModel,
    io: HashMap<String, Tensor>,
    text: TextInput,
    actions: ActionConditions,
}

fn dit() -> Dit {
    let model = load_model(&dir().join("dit"), &test_device(), false).expect("DiT loads");
    let io = io("dit_io.safetensors");
    let ids = get(&io, "task_ids").to_vec1::<i64>().unwrap();
    let text = TextInput::Tasks(ids.iter().map(|&i| i as u32).collect());
    let actions = ActionConditions {
        values: Some(get(&io, "values").clone()),
        video_latents: Some(get(&io, "video_latents").clone()),
    };
    Dit {
        model,
        io,
        text,
        actions,
    }
}

#[test]
fn twin_checkpoint_names_are_exactly_the_rust_models_parameters() {
    // candle's VarMap::load ignores extra tensors, so a twin that wrote a name the model never
    // reads would pass unnoticed: compare the sets both ways.
    let d = dit();
    assert_eq!(
        names_of(d.model.params().varmap()),
        names_in(&dir().join("dit/model.safetensors"))
    );
    assert_eq!(
        names_of(d.model.params().buffers()),
        names_in(&dir().join("dit/buffers.safetensors"))
    );

    let cfg: PixelConfig = pelican_models::pixel::read_config(&dir().join("pixel")).unwrap();
    let varmap = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &test_device());
    PixelUnet::new(&cfg, vb).unwrap();
    assert_eq!(
        names_of(&varmap),
        names_in(&dir().join("pixel/model.safetensors"))
    );
}

#[test]
fn dit_bidirectional_forward_with_action_film_and_context_matches_the_twin() {
    let d = dit();
    let out = forward_case(
        &d.model,
        &d.io,
        "fwd",
        (&d.text, Some(&d.actions)),
        None,
        ModelAttention::Full(None),
    );
    check(
        "bidirectional forward",
        &out.velocity,
        get(&d.io, "fwd_velocity"),
    );
}

#[test]
fn dit_teacher_forcing_forward_under_the_block_causal_mask_matches_the_twin() {
    let d = dit();
    let latents = get(&d.io, "tf_latents");
    let layout = SlotLayout::teacher_forcing(3, 1);
    assert_eq!(layout.positions, vec![0, 1, 2, 1, 2]);
    let (_, _, _, h, w) = latents.dims5().unwrap();
    let p = d.model.config().patch_spatial;
    let mask = layout
        .mask((h / p) * (w / p), None, &test_device())
        .unwrap();
    let out = forward_case(
        &d.model,
        &d.io,
        "tf",
        (&d.text, Some(&d.actions)),
        Some(&layout.positions),
        ModelAttention::Full(Some(&mask)),
    );
    check(
        "teacher-forcing forward",
        &out.velocity,
        get(&d.io, "tf_velocity"),
    );
}

#[test]
fn dit_bidirectional_euler_sampler_matches_the_twin() {
    let d = dit();
    let first = get(&d.io, "fwd_latents").narrow(2, 0, 1).unwrap();
    let sample = sample_bidirectional(
        &d.model,
        &first,
        get(&d.io, "euler_noise"),
        &d.text,
        Some(&d.actions),
        4,
        5.0,
        |_| Ok(()),
    )
    .unwrap();
    check("Euler sampler", &sample, get(&d.io, "euler_sample"));
}

#[test]
fn dit_four_step_causal_rollout_through_the_kv_cache_matches_the_twin() {
    let d = dit();
    let first = get(&d.io, "fwd_latents").narrow(2, 0, 1).unwrap();
    let noise = get(&d.io, "rollout_noise");
    for (name, total, window) in [
        ("rollout", 4usize, None),
        (
            "rollout_window",
            5,
            Some(Window {
                sink_frames: 1,
                window_frames: 1,
            }),
        ),
    ] {
        let mut cache = KvCache::new(d.model.num_attention_layers(), window);
        prefill(&d.model, &mut cache, &first, &d.text, Some(&d.actions)).unwrap();
        let mut noise_at =
            |frame: usize, step: usize| -> pelican_models::world_model::Result<Tensor> {
                Ok(noise.get(frame)?.get(step)?)
            };
        let mut no_check = |_: usize| Ok(());
        let out = generate_streaming(
            &d.model,
            &mut cache,
            total,
            &ChunkSolver::student(),
            &d.text,
            Some(&d.actions),
            StreamHooks {
                commit_last: false,
                noise: &mut noise_at,
                check: &mut no_check,
                observe: None,
            },
        )
        .unwrap();
        check(name, &out, get(&d.io, name));
        let frames = get(&d.io, &format!("{name}_cache_frames"))
            .to_vec1::<i64>()
            .unwrap()[0];
        assert_eq!(cache.frames() as i64, frames, "{name}: committed frames");
    }
}

#[test]
fn dit_flow_matching_gradients_of_one_step_match_the_twin() {
    let d = dit();
    let (fb, out) = flow_case(&d.model, &d.io, 1, (&d.text, Some(&d.actions)), 0.5);
    let task = flow_loss(&out.velocity, &fb.target, &fb.loss_mask).unwrap();
    let balance = d
        .model
        .moe_balance_loss(&out.routing)
        .unwrap()
        .expect("MoE balance loss");
    let losses = Tensor::stack(&[&task, &balance], 0).unwrap();
    check("flow-matching losses", &losses, get(&d.io, "fm_losses"));
    let grads = (&task + &balance).unwrap().backward().unwrap();
    let checked = check_grads("DiT", d.model.params().varmap(), &grads, &d.io);
    assert!(checked > 150, "every parameter is checked ({checked})");
}

/// Every variable's gradient against the twin's `grad.NAME`, within [`TOL`] relative to
/// `max(1, max |g|)`; returns how many were checked.
fn check_grads(
    what: &str,
    varmap: &candle_nn::VarMap,
    grads: &candle_core::backprop::GradStore,
    io: &HashMap<String, Tensor>,
) -> usize {
    let data = varmap.data().lock().unwrap();
    let mut worst = (0f32, String::new());
    let mut largest = 0f32;
    for (name, var) in data.iter() {
        let twin = get(io, &format!("grad.{name}"));
        let ours = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("{what}: no gradient for {name}"));
        let e = error(ours, twin) / max_abs(twin).max(1.0);
        largest = largest.max(max_abs(twin));
        if e > worst.0 {
            worst = (e, name.clone());
        }
        assert!(
            e <= TOL,
            "{what}: gradient of {name}: relative error {e:e} > {TOL:e}"
        );
    }
    eprintln!(
        "{what}: gradients of {} parameters, worst relative error {:.3e} ({}), largest |g| {largest:.3}",
        data.len(),
        worst.0,
        worst.1
    );
    assert!(largest > 100.0 * TOL, "{what}: gradients are degenerate");
    data.len()
}

#[test]
fn dense_dit_with_text_embeddings_forward_and_gradients_match_the_twin() {
    // The other DiT variant: dense FFNs, `crossattn_proj` over external text embeddings, no
    // action pathways or padding-mask channel, two conditioning frames.
    let model = load_model(&dir().join("dit_dense"), &test_device(), false).expect("DiT loads");
    assert!(model.config().moe.is_none() && model.config().action.is_none());
    let io = io("dit_dense_io.safetensors");
    let text = TextInput::Embeddings(get(&io, "text").clone());
    let out = forward_case(
        &model,
        &io,
        "fwd",
        (&text, None),
        None,
        ModelAttention::Full(None),
    );
    check("dense DiT forward", &out.velocity, get(&io, "fwd_velocity"));

    let (fb, out) = flow_case(&model, &io, 2, (&text, None), 1.0);
    assert!(model.moe_balance_loss(&out.routing).unwrap().is_none());
    let loss = flow_loss(&out.velocity, &fb.target, &fb.loss_mask).unwrap();
    check(
        "dense DiT flow-matching loss",
        &loss.unsqueeze(0).unwrap(),
        get(&io, "fm_losses"),
    );
    let grads = loss.backward().unwrap();
    check_grads("dense DiT", model.params().varmap(), &grads, &io);
    assert_eq!(
        names_of(model.params().varmap()),
        names_in(&dir().join("dit_dense/model.safetensors"))
    );
}

#[test]
fn patch_tokenizer_encode_decode_and_fit_match_the_twin() {
    let dev = test_device();
    let io = io("tokenizer_io.safetensors");
    let tok = PatchTokenizer::load(&dir().join("tokenizer"), &dev).unwrap();
    let encoded = tok.encode(get(&io, "video")).unwrap();
    check("tokenizer encode", &encoded, get(&io, "encoded"));
    check(
        "tokenizer decode",
        &tok.decode(get(&io, "latents")).unwrap(),
        get(&io, "decoded"),
    );
    check(
        "tokenizer round trip",
        &tok.decode(&encoded).unwrap(),
        get(&io, "roundtrip"),
    );

    // The committed tokenizer is the twin's fit of these videos: refit and compare the stored
    // tensors (PCA components with their sign rule, pixel mean, latent mean and std).
    let cfg = PatchTokenizerConfig {
        latent_channels: tok.latent_channels(),
        temporal_factor: tok.temporal_factor(),
        spatial_factor: tok.spatial_factor(),
    };
    let fitted = PatchTokenizer::fit(
        cfg,
        &[get(&io, "train0").clone(), get(&io, "train1").clone()],
    )
    .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    fitted.save(tmp.path()).unwrap();
    let ours =
        candle_core::safetensors::load(tmp.path().join("tokenizer.safetensors"), &dev).unwrap();
    let twin = candle_core::safetensors::load(dir().join("tokenizer/tokenizer.safetensors"), &dev)
        .unwrap();
    for name in ["components", "pixel_mean", "latent_std"] {
        check(&format!("tokenizer fit {name}"), &ours[name], &twin[name]);
    }
    // Centred cells project to a zero mean; only closeness can be asked of it.
    close(
        "tokenizer fit latent_mean",
        &ours["latent_mean"],
        &twin["latent_mean"],
    );
}

#[test]
fn pixel_unet_step_and_rollout_match_the_twin() {
    let dev = test_device();
    let io = io("pixel_io.safetensors");
    let folder = dir().join("pixel");
    let cfg = pelican_models::pixel::read_config(&folder).unwrap();
    let tensors = candle_core::safetensors::load(folder.join("model.safetensors"), &dev).unwrap();
    let net = PixelUnet::new(
        &cfg,
        candle_nn::VarBuilder::from_tensors(tensors, DType::F32, &dev),
    )
    .unwrap();
    let tasks = get(&io, "step_tasks").to_dtype(DType::U32).unwrap();
    let step = net
        .step(get(&io, "step_inputs"), get(&io, "step_joints"), &tasks)
        .unwrap();
    check("pixel_unet step", &step, get(&io, "step_output"));

    // Gradients of `sum(step * probe)` through the trainable variables.
    let mut varmap = candle_nn::VarMap::new();
    let trainable = PixelUnet::new(
        &cfg,
        candle_nn::VarBuilder::from_varmap(&varmap, DType::F32, &dev),
    )
    .unwrap();
    varmap.load(folder.join("model.safetensors")).unwrap();
    let out = trainable
        .step(get(&io, "step_inputs"), get(&io, "step_joints"), &tasks)
        .unwrap();
    let grads = (out * get(&io, "grad_probe"))
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    check_grads("pixel_unet", &varmap, &grads, &io);

    // The served rollout: pooling, one step per frame with clamping, bilinear upsampling to u8,
    // three candidates in batches of two.
    let model = PixelWorldModel::load(&folder, &dev).unwrap();
    let first = get(&io, "first_frame")
        .flatten_all()
        .unwrap()
        .to_vec1::<u8>()
        .unwrap();
    let av = get(&io, "action_video");
    let joints = get(&io, "joints");
    let (m, f) = (av.dim(0).unwrap(), av.dim(1).unwrap());
    let videos: Vec<Vec<u8>> = rows_of(av);
    let rows: Vec<Vec<f32>> = rows_of(joints);
    let candidates: Vec<PixelCandidate<'_>> = videos
        .iter()
        .zip(&rows)
        .map(|(v, j)| PixelCandidate {
            action_video: v,
            joints: j,
        })
        .collect();
    let request = PixelRolloutRequest {
        first_frame: &first,
        candidates: &candidates,
        frames: f,
        task: 1,
    };
    let options = PixelRolloutOptions {
        max_batch: 2,
        ..Default::default()
    };
    let mut got: Vec<Option<Vec<Vec<u8>>>> = vec![None; m];
    model
        .rollout(&request, &options, &mut |r| {
            got[r.index] = Some(r.frames);
            Ok(())
        })
        .unwrap();
    let twin = get(&io, "rollout_frames");
    let (mut worst, mut off_by_one, mut changed) = (0i32, 0usize, 0usize);
    for (k, frames) in got.into_iter().enumerate() {
        let frames = frames.expect("every candidate is emitted");
        assert_eq!(frames.len(), f);
        let twin_frames: Vec<Vec<u8>> = rows_of(&twin.get(k).unwrap());
        for (t, frame) in frames.iter().enumerate() {
            let expected = &twin_frames[t];
            assert_eq!(frame.len(), expected.len());
            for (i, (&a, &b)) in frame.iter().zip(expected).enumerate() {
                let e = (i32::from(a) - i32::from(b)).abs();
                worst = worst.max(e);
                off_by_one += usize::from(e == 1);
                changed += usize::from(t > 0 && b != first[i]);
            }
        }
    }
    eprintln!("pixel rollout: worst u8 difference {worst}, {off_by_one} values off by one");
    // Rounding to u8 may land either side of a half level for a value within float error of
    // it; anything more is a real difference.
    assert!(worst <= 1, "u8 frames differ by {worst}");
    assert!(off_by_one <= 4, "{off_by_one} u8 values off by one");
    assert!(
        changed > 1000,
        "the rollout moves the frames ({changed} values changed)"
    );
}
