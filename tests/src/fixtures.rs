//! Fixtures for end-to-end tests: a tiny random world-model checkpoint (a `DitConfig::tiny()`
//! DiT with unified 28-d actions and a fitted `PatchTokenizer`), the tiny evaluator fixture,
//! and Panda requests that fit them.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use pelican_embodiment::CameraSpec;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::evaluator::EvaluatorPaths;
use pelican_engine::world_model::{TASKS_FILE, TOKENIZER_DIR};
use pelican_models::evaluator::heads::EvaluatorHeads;
use pelican_models::tokenizer::PatchTokenizer;
use pelican_models::tokenizer::patch::PatchTokenizerConfig;
use pelican_models::world_model::{DitConfig, Params, WorldModel};
use pelican_proto::v1;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Frame size of the tiny checkpoint's clips.
pub const SIZE: u32 = 64;
/// Rows per candidate (1 + 4: one latent frame after the conditioning one).
pub const ROWS: usize = 5;
/// The tiny checkpoint's task table.
pub const TASKS: [&str; 3] = ["pick up the cube", "open the drawer", "push the block"];

/// The tiny evaluator fixture of pelican-models (a random Qwen3-VL and a LoRA adapter, from
/// `tools/fixtures/evaluator/gen_qwen3vl_fixtures.py`).
pub fn tiny_evaluator_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../crates/pelican-models/tests/fixtures/evaluator/tiny_a")
}

/// The fixture evaluator with its adapter, and heads from `heads`.
pub fn tiny_evaluator_paths(heads: &Path) -> EvaluatorPaths {
    EvaluatorPaths {
        model_dir: tiny_evaluator_dir().join("model"),
        adapter_dir: Some(tiny_evaluator_dir().join("adapter")),
        heads_dir: Some(heads.to_path_buf()),
    }
}

/// Heads with small deterministic weights of the fixture's hidden size (64).
pub fn write_tiny_heads(dir: &Path) {
    let d = 64;
    let w = |seed: usize, n: usize| -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 7 + seed * 13) % 11) as f32 - 5.0) * 0.05)
            .collect()
    };
    EvaluatorHeads::new(
        d,
        (w(1, d), 0.1),
        (w(2, 5 * d), vec![0.0, 0.1, 0.2, -0.1, 0.3]),
        (w(3, d), -0.2),
    )
    .expect("heads")
    .save(dir)
    .expect("save heads");
}

/// Writes a random tiny checkpoint with the layout `WorldModelHandle::load` reads, trained (so
/// to speak) on [`TASKS`].
pub fn write_tiny_world_model(dir: &Path) {
    write_tiny_world_model_for(dir, &TASKS);
}

/// [`write_tiny_world_model`] with its own task table.
pub fn write_tiny_world_model_for(dir: &Path, tasks: &[&str]) {
    let mut cfg = DitConfig::tiny();
    if let pelican_models::world_model::TextSource::TaskTable { num_tasks, .. } = &mut cfg.text {
        *num_tasks = tasks.len();
    }
    let action = cfg.action.as_mut().expect("tiny has action values");
    action.action_dim = 28;
    action.delta_scale = vec![1.0; 28];
    let model = WorldModel::new(&cfg, &Params::new(3, &Device::Cpu)).expect("tiny model");
    // Random values everywhere, so zero-initialised pathways (FiLM, context, AdaLN) act on
    // the output as after training.
    perturb_weights(model.params().varmap(), 0.05, 3);
    pelican_train::world_model::save_model(dir, &model).expect("save the model");
    let table = serde_json::to_string(tasks).expect("task table");
    std::fs::write(dir.join(TASKS_FILE), table).expect("tasks.json");
    let videos: Vec<Tensor> = (0..3u64)
        .map(|i| {
            let dims = [1, 3, ROWS, SIZE as usize, SIZE as usize];
            let mut rng = ChaCha8Rng::seed_from_u64(100 + i);
            let n = dims.iter().product();
            let values: Vec<f32> = (0..n).map(|_| rng.random_range(-1f32..1f32)).collect();
            Tensor::from_vec(values, &dims[..], &Device::Cpu).expect("video")
        })
        .collect();
    let tokenizer = PatchTokenizer::fit(
        PatchTokenizerConfig {
            latent_channels: cfg.latent_channels,
            ..PatchTokenizerConfig::default()
        },
        &videos,
    )
    .expect("fit the tokenizer");
    tokenizer
        .save(&dir.join(TOKENIZER_DIR))
        .expect("save the tokenizer");
}

/// The Panda's first registry camera scaled to SIZE x SIZE pixels.
pub fn small_camera(emb: &Embodiments) -> v1::Camera {
    let robot = emb.registry().get("franka_panda").unwrap();
    let spec: CameraSpec = robot.cameras().values().next().unwrap().spec().clone();
    let (sx, sy) = (
        f64::from(SIZE) / f64::from(spec.width),
        f64::from(SIZE) / f64::from(spec.height),
    );
    v1::Camera {
        registry_name: String::new(),
        intrinsics: Some(v1::CameraIntrinsics {
            fx: spec.fx * sx,
            fy: spec.fy * sy,
            cx: spec.cx * sx,
            cy: spec.cy * sy,
            width: SIZE,
            height: SIZE,
        }),
        t_cam: spec.t_cam,
        distortion: spec.distortion.unwrap_or_default(),
    }
}

/// Panda rows in URDF joint order; candidate `m` sweeps joints 1 and 4 at its own speed
/// (joint 4 stays below its upper limit -0.07 for up to 5 rows).
pub fn panda_trajectory(m: usize, rows: usize) -> v1::ActionTrajectory {
    let values = (0..rows)
        .flat_map(|t| {
            let s = t as f64 * 0.05 * (1 + m % 8) as f64;
            [s, -0.3, 0.0, -2.0 + s, 0.0, 1.8, 0.8, 0.03]
        })
        .collect();
    v1::ActionTrajectory {
        layout: v1::ActionLayout::UrdfJointOrder as i32,
        row_width: 8,
        values,
        clamp_to_limits: false,
    }
}

/// Adds Gaussian noise of standard deviation `std` to every variable of `varmap`, drawn from a
/// generator seeded by `seed` and the variable's name, so a fixture is the same on every run
/// (candle's own CPU `randn` is not seedable, and a map's iteration order is not fixed).
fn perturb_weights(varmap: &candle_nn::VarMap, std: f32, seed: u64) {
    let data = varmap.data().lock().expect("varmap");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for (i, name) in names.into_iter().enumerate() {
        let var = &data[name];
        let mut rng =
            ChaCha8Rng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(i as u64));
        let normal = Normal::new(0f32, std).expect("a positive deviation");
        let values: Vec<f32> = (0..var.elem_count())
            .map(|_| normal.sample(&mut rng))
            .collect();
        let noise = Tensor::from_vec(values, var.dims(), &Device::Cpu).expect("noise");
        var.set(&(var.as_tensor() + noise).expect("add"))
            .expect("set");
    }
}

pub fn initial_frame(size: u32) -> v1::Image {
    v1::Image {
        data: Some(v1::image::Data::Raw(v1::RawImage {
            width: size,
            height: size,
            rgb8: (0..size * size * 3).map(|i| (i % 251) as u8).collect(),
        })),
    }
}

/// Writes a random tiny pixel-space world model (`pelican_models::pixel`, 64x64 frames run at
/// 16x16) trained (so to speak) on [`TASKS`], with the layout `WorldModelHandle::load` reads.
pub fn write_tiny_pixel_world_model(dir: &Path) {
    write_tiny_pixel_world_model_for(dir, &TASKS);
}

/// [`write_tiny_pixel_world_model`] with its own task table.
pub fn write_tiny_pixel_world_model_for(dir: &Path, tasks: &[&str]) {
    let mut cfg = pelican_models::pixel::PixelConfig::test_tiny(tasks.len());
    cfg.frame_size = SIZE as usize;
    cfg.work_size = 16;
    let (varmap, _net) =
        pelican_train::pixel::init_network(&cfg, 5, &Device::Cpu).expect("tiny pixel model");
    // Random values everywhere, so the zero-initialised head and FiLM act as after training.
    perturb_weights(&varmap, 0.1, 5);
    pelican_train::pixel::save_checkpoint(dir, &cfg, &varmap).expect("save the pixel model");
    let table = serde_json::to_string(tasks).expect("task table");
    std::fs::write(dir.join(TASKS_FILE), table).expect("tasks.json");
}
/// Writes an episode dataset (episodes-v1) of policy `name` for the tiny checkpoints: `n`
/// episodes on seeds 2_000_000.., `rows` frames of SIZE x SIZE, Panda rows sweeping joints 1 and
/// 4 at a speed that grows with `policy` (its index), ground truth `success[c] = (c + policy)
/// is even`, task "pick" with the tiny world model's first instruction.
pub fn write_episode_dataset(dir: &Path, name: &str, policy: usize, n: usize, rows: usize) {
    std::fs::create_dir_all(dir).unwrap();
    let s = SIZE as usize;
    let rgb: Vec<u8> = (0..n * rows * s * s * 3)
        .map(|i| ((i / 3 + 40 * (i % 3)) % 251) as u8)
        .collect();
    let joints: Vec<f32> = (0..n)
        .flat_map(|e| {
            (0..rows).flat_map(move |t| {
                let v = t as f32 * 0.04 * (1 + policy + e) as f32;
                [v, -0.3, 0.0, -2.0 + v, 0.0, 1.8, 0.8, 0.03]
            })
        })
        .collect();
    let success: Vec<u8> = (0..n)
        .map(|c| u8::from((c + policy).is_multiple_of(2)))
        .collect();
    let dev = Device::Cpu;
    let tensors: HashMap<String, Tensor> = [
        (
            "rgb",
            Tensor::from_vec(rgb, (n, rows, s, s, 3), &dev).unwrap(),
        ),
        (
            "joints",
            Tensor::from_vec(joints, (n, rows, 8), &dev).unwrap(),
        ),
        ("success", Tensor::from_vec(success, n, &dev).unwrap()),
        ("policy", Tensor::from_vec(vec![0u32; n], n, &dev).unwrap()),
        (
            "seed",
            Tensor::from_vec((0..n as i64).map(|c| 2_000_000 + c).collect(), n, &dev).unwrap(),
        ),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    candle_core::safetensors::save(&tensors, dir.join(pelican_data::episodes::TENSORS_FILE))
        .unwrap();
    let manifest = format!(
        r#"{{"format": "{format}",
            "task": {{"name": "pick", "instruction": "{instruction}",
                      "checklist": {{"success": ["the cube is lifted"], "failure": ["the cube falls"]}}}},
            "robot": "franka_panda", "camera": "tabletop",
            "camera_spec": {{"fx": 60.0, "fy": 60.0, "cx": 32.0, "cy": 32.0, "width": {SIZE}, "height": {SIZE},
                             "T_cam": [0,-1,0,0, 0,0,-1,0.5, 1,0,0,1.8, 0,0,0,1]}},
            "width": {SIZE}, "height": {SIZE}, "frames": {rows}, "fps": 4.0, "split": "test",
            "policies": ["{name}"], "episodes": {n}}}"#,
        format = pelican_data::episodes::FORMAT,
        instruction = TASKS[0],
        name = name,
    );
    std::fs::write(dir.join(pelican_data::episodes::MANIFEST_FILE), manifest).unwrap();
}

/// The checklist of the tiny selection requests.
pub fn checklist() -> v1::Checklist {
    v1::Checklist {
        success_criteria: vec!["the cube is lifted".into()],
        failure_modes: vec!["the gripper misses the cube".into()],
    }
}

/// A SelectAction request for the tiny checkpoints: `candidates` Panda trajectories of `rows`
/// rows from the fixture frame, utility weight 0.5, rollout seed `seed`.
pub fn select_request(
    emb: &Embodiments,
    candidates: usize,
    rows: usize,
    seed: u64,
) -> v1::SelectActionRequest {
    v1::SelectActionRequest {
        initial_frame: Some(initial_frame(SIZE)),
        instruction: TASKS[0].into(),
        checklist: Some(checklist()),
        robot: "franka_panda".into(),
        camera: Some(small_camera(emb)),
        candidates: (0..candidates).map(|m| panda_trajectory(m, rows)).collect(),
        lambda: Some(0.5),
        seed,
        ..Default::default()
    }
}
