//! `pelican imagine`: world-model rollouts of a simulator episode folder, written as a new
//! episode folder in the same format (`pelican_data::episodes`) whose RGB frames are the
//! world model's predictions of each episode's own actions from its first frame, and whose
//! labels are the simulator's for those actions. This is the evaluator's LoRA data of report
//! Sec. 4.1: generated videos labelled by executing the same actions in the simulator.
//! With `--evaluator DIR` each rollout is also scored (q, p, a, u in the manifest's
//! `evaluator_scores`, one object per episode).
//! With `--format lerobot` the same folder is exported as a LeRobot v3.0 dataset
//! (`super::sim::write_dataset`; the manifest's `source` block lands in `meta/info.json`).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use pelican_embodiment::CameraSpec;
use pelican_engine::embodiment::{CameraInput, Embodiments, Layout, TrajectoryInput};
use pelican_engine::evaluator::{
    EvaluatorHandle, EvaluatorPaths, EvaluatorQueueConfig, ScoreInput, ValidScoreRollouts,
};
use pelican_engine::world_model::{
    RolloutsInput, ValidGenerateRollouts, WorldModelHandle, WorldModelQueueConfig,
};
use pelican_models::evaluator::RgbFrame;

use crate::cli::ImagineArgs;
use crate::error::CliError;

fn input(path: &Path, reason: impl std::fmt::Display) -> CliError {
    CliError::Input {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

fn model(e: impl std::fmt::Display) -> CliError {
    CliError::Model(e.to_string())
}

pub fn run(args: ImagineArgs) -> Result<(), CliError> {
    super::backend::check(
        &args.backend.config(),
        pelican_engine::components::Component::WorldModel,
    )?;
    let mut manifest = pelican_data::read_manifest(&args.episodes)?;
    let manifest_path = args.episodes.join(pelican_data::episodes::MANIFEST_FILE);
    let instruction = manifest.task.instruction.clone();
    let robot = manifest.robot.clone();
    let camera: CameraSpec = manifest
        .camera_spec
        .clone()
        .ok_or_else(|| input(&manifest_path, "camera_spec missing"))
        .and_then(|v| {
            serde_json::from_value(v)
                .map_err(|e| input(&manifest_path, format!("camera_spec: {e}")))
        })?;

    let data_path = args.episodes.join(pelican_data::episodes::TENSORS_FILE);
    let mut tensors = candle_core::safetensors::load(&data_path, &Device::Cpu)
        .map_err(|e| input(&data_path, e))?;
    let rgb = tensors
        .get("rgb")
        .ok_or_else(|| input(&data_path, "missing `rgb`"))?
        .clone();
    let joints = tensors
        .get("joints")
        .ok_or_else(|| input(&data_path, "missing `joints`"))?
        .to_dtype(DType::F64)
        .map_err(model)?;
    let (n, f, h, w, _) = rgb.dims5().map_err(|e| input(&data_path, e))?;
    let count = args.limit.map_or(n, |l| l.min(n));
    let dof = joints.dims()[2];

    let embodiments = Embodiments::load(&super::embodiment::robots_dir(None))?;
    let handle = WorldModelHandle::load(
        &args.world_model,
        &WorldModelQueueConfig {
            backend: args.backend.config(),
            ..WorldModelQueueConfig::default()
        },
    )?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(CliError::Runtime)?;
    let bar = indicatif::ProgressBar::new(count as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} episodes imagined (eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let heartbeat = crate::progress::heartbeat(&bar, "pelican imagine");
    let evaluator = args
        .evaluator
        .as_ref()
        .map(|model_dir| {
            EvaluatorHandle::load(
                &EvaluatorPaths {
                    model_dir: model_dir.clone(),
                    adapter_dir: args.evaluator_adapter.clone(),
                    heads_dir: args.evaluator_heads.clone(),
                },
                &EvaluatorQueueConfig {
                    capacity: 1,
                    max_batch: 1,
                    backend: args.backend.config(),
                },
            )
        })
        .transpose()?;
    let mut scores: Vec<serde_json::Value> = Vec::new();
    let mut predicted: Vec<u8> = Vec::with_capacity(count * f * h * w * 3);
    for i in 0..count {
        let first = rgb
            .get(i)
            .and_then(|clip| clip.get(0))
            .and_then(|frame| frame.flatten_all())
            .and_then(|t| t.to_vec1::<u8>())
            .map_err(model)?;
        let frame = image::RgbImage::from_raw(w as u32, h as u32, first)
            .ok_or_else(|| model("frame size"))?;
        let rows = joints
            .get(i)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1::<f64>())
            .map_err(model)?;
        let request = ValidGenerateRollouts::new(
            &embodiments,
            RolloutsInput {
                initial_frame: frame,
                instruction: instruction.clone(),
                robot: robot.clone(),
                camera: CameraInput::Spec(camera.clone()),
                candidates: vec![TrajectoryInput {
                    layout: Some(Layout::UrdfJointOrder),
                    row_width: dof,
                    values: rows,
                    clamp_to_limits: true,
                }],
                seed: args.seed ^ i as u64,
                sampling_steps: 0,
            },
        )?;
        let frames = runtime.block_on(async {
            let mut stream = handle.generate(request, None)?;
            match stream.next().await {
                Some(candidate) => candidate.map(|c| c.frames),
                None => Err(pelican_engine::EngineError::Internal(
                    "the rollout ended without a candidate".into(),
                )),
            }
        })?;
        if frames.len() != f {
            return Err(model(format!(
                "episode {i}: {} predicted frames for {f}",
                frames.len()
            )));
        }
        if let Some(evaluator) = &evaluator {
            let video = frames
                .iter()
                .map(|im| RgbFrame {
                    width: im.width() as usize,
                    height: im.height() as usize,
                    data: im.as_raw().clone(),
                })
                .collect();
            let request = ValidScoreRollouts::new(ScoreInput {
                videos: vec![video],
                instruction: instruction.clone(),
                checklist: manifest.task.checklist.clone(),
                lambda: None,
                tau_succ: None,
            })?;
            let report = runtime.block_on(evaluator.score(request, None))?;
            let s = &report.scores[0];
            scores.push(serde_json::json!({"q": s.q, "p": s.p, "a": s.a, "u": s.u}));
        }
        for frame in frames {
            predicted.extend_from_slice(frame.as_raw());
        }
        bar.inc(1);
    }
    drop(heartbeat);
    bar.finish_and_clear();

    // Same tensors as the source, the first `count` episodes, with predicted RGB frames.
    let mut out: HashMap<String, Tensor> = HashMap::new();
    for (name, t) in tensors.drain() {
        out.insert(name, t.narrow(0, 0, count).map_err(model)?);
    }
    out.insert(
        "rgb".into(),
        Tensor::from_vec(predicted, (count, f, h, w, 3), &Device::Cpu).map_err(model)?,
    );
    manifest.episodes = count;
    if evaluator.is_some() {
        manifest.extra.insert(
            pelican_data::lerobot::from_episodes::SCORES_KEY.into(),
            serde_json::Value::Array(scores),
        );
    }
    manifest.extra.insert(
        "source".into(),
        serde_json::json!({
            "kind": "world-model rollouts of the episodes' own actions, labelled by the simulator",
            "episodes": args.episodes.display().to_string(),
            "world_model": args.world_model.display().to_string(),
            "world_model_sha256": handle.versions().first().map(|v| v.sha256.clone()),
            "seed": args.seed,
        }),
    );
    super::sim::write_dataset(&args.out, args.output, |dir| {
        std::fs::create_dir_all(dir).map_err(|source| CliError::Write {
            path: dir.to_path_buf(),
            source,
        })?;
        let out_data = dir.join(pelican_data::episodes::TENSORS_FILE);
        candle_core::safetensors::save(&out, &out_data).map_err(model)?;
        pelican_data::episodes::write_manifest(dir, &manifest)?;
        Ok(())
    })?;
    println!(
        "{}",
        serde_json::json!({
            "episodes": count,
            "out": args.out.display().to_string(),
            "format": match args.output.format {
                crate::cli::DatasetFormat::Episodes => pelican_data::episodes::FORMAT,
                crate::cli::DatasetFormat::Lerobot => "lerobot-v3.0",
            },
        })
    );
    Ok(())
}
