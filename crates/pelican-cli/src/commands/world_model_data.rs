//! Simulator episodes -> world-model training data: fit the patch tokenizer on the episodes'
//! RGB and action videos, encode every clip once into latents, and record the task table.
//!
//! Reads episode datasets (`pelican_data::episodes`): `manifest.json` (the task
//! instruction) and `episodes.safetensors` (`rgb` and `action_video`
//! u8 `[N, F, H, W, 3]`, `unified` f32 `[N, F, 28]`). Preparation is skipped when its outputs
//! already exist, so rerunning a training command resumes instead of re-encoding.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use pelican_models::tokenizer::patch::PatchTokenizerConfig;
use pelican_models::tokenizer::{PatchTokenizer, VideoTokenizer};
use pelican_train::world_model::LatentDataset;

use crate::error::CliError;

/// Clips per encoding batch (bounds memory: 32 clips of 17 x 64 x 64 are 27 MB in f32).
const ENCODE_BATCH: usize = 32;
/// Clips of each kind (RGB, action video) the tokenizer is fitted on, per episode folder.
const FIT_CLIPS: usize = 256;

pub const LATENTS_FILE: &str = "latents.safetensors";
pub const TASKS_FILE: &str = "tasks.json";
pub const TOKENIZER_DIR: &str = "tokenizer";

/// The outputs of [`prepare`], all inside the training output folder.
pub struct Prepared {
    pub latents: PathBuf,
    pub tokenizer_dir: PathBuf,
    pub tasks_file: PathBuf,
    pub tasks: Vec<String>,
}

struct Episodes {
    dir: PathBuf,
    instruction: String,
    rgb: Tensor,
    action_video: Tensor,
    unified: Tensor,
}

fn input(path: &Path, reason: impl std::fmt::Display) -> CliError {
    CliError::Input {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

fn load_episodes(dir: &Path) -> Result<Episodes, CliError> {
    let manifest = pelican_data::read_manifest(dir)?;
    let manifest_path = dir.join(pelican_data::episodes::MANIFEST_FILE);
    let instruction = Some(manifest.task.instruction)
        .filter(|s| !s.is_empty())
        .ok_or_else(|| {
            input(
                &manifest_path,
                "task.instruction must be a non-empty string",
            )
        })?;
    let path = dir.join(pelican_data::episodes::TENSORS_FILE);
    let mut tensors =
        candle_core::safetensors::load(&path, &Device::Cpu).map_err(|e| input(&path, e))?;
    let mut take = |name: &str| {
        tensors
            .remove(name)
            .ok_or_else(|| input(&path, format!("missing tensor `{name}`")))
    };
    let rgb = take("rgb")?;
    let action_video = take("action_video")?;
    let unified = take("unified")?;
    let (n, f, h, w, c) = rgb.dims5().map_err(|e| input(&path, format!("rgb: {e}")))?;
    if c != 3 || action_video.dims() != rgb.dims() {
        return Err(input(
            &path,
            format!(
                "rgb {:?} and action_video {:?} must both be [N, F, H, W, 3]",
                rgb.dims(),
                action_video.dims()
            ),
        ));
    }
    if unified.dims() != [n, f, 28] {
        return Err(input(
            &path,
            format!("unified is {:?}, expected [{n}, {f}, 28]", unified.dims()),
        ));
    }
    tracing::info!(dir = %dir.display(), episodes = n, frames = f, height = h, width = w, "episodes loaded");
    Ok(Episodes {
        dir: dir.to_path_buf(),
        instruction,
        rgb,
        action_video,
        unified,
    })
}

/// u8 `[B, F, H, W, 3]` -> f32 `[B, 3, F, H, W]` in `[-1, 1]` (the tokenizer's input range).
fn to_video(frames: &Tensor) -> candle_core::Result<Tensor> {
    frames
        .to_dtype(DType::F32)?
        .affine(1.0 / 127.5, -1.0)?
        .permute((0, 4, 1, 2, 3))?
        .contiguous()
}

fn encode_all(
    tokenizer: &PatchTokenizer,
    frames: &Tensor,
    bar: &indicatif::ProgressBar,
) -> candle_core::Result<Tensor> {
    let n = frames.dim(0)?;
    let mut parts = Vec::with_capacity(n.div_ceil(ENCODE_BATCH));
    for start in (0..n).step_by(ENCODE_BATCH) {
        let len = ENCODE_BATCH.min(n - start);
        let video = to_video(&frames.narrow(0, start, len)?)?;
        parts.push(
            tokenizer
                .encode(&video)
                .map_err(|e| candle_core::Error::Msg(e.to_string()))?,
        );
        bar.inc(len as u64);
    }
    Tensor::cat(&parts, 0)
}

/// Prepares (or reuses) the tokenizer, the task table and the latent clips under `out`.
pub fn prepare(
    episode_dirs: &[PathBuf],
    out: &Path,
    latent_channels: usize,
) -> Result<Prepared, CliError> {
    let prepared = Prepared {
        latents: out.join(LATENTS_FILE),
        tokenizer_dir: out.join(TOKENIZER_DIR),
        tasks_file: out.join(TASKS_FILE),
        tasks: Vec::new(),
    };
    if prepared.latents.exists() && prepared.tasks_file.exists() && prepared.tokenizer_dir.exists()
    {
        let text =
            std::fs::read_to_string(&prepared.tasks_file).map_err(|source| CliError::Read {
                path: prepared.tasks_file.clone(),
                source,
            })?;
        let tasks: Vec<String> =
            serde_json::from_str(&text).map_err(|e| input(&prepared.tasks_file, e))?;
        return Ok(Prepared { tasks, ..prepared });
    }
    if episode_dirs.is_empty() {
        return Err(input(out, "--episodes: give at least one episode folder"));
    }
    let sets = episode_dirs
        .iter()
        .map(|d| load_episodes(d))
        .collect::<Result<Vec<_>, _>>()?;
    let first_dims = sets[0].rgb.dims()[1..].to_vec();
    if let Some(other) = sets.iter().find(|s| s.rgb.dims()[1..] != first_dims[..]) {
        return Err(input(
            &other.dir,
            format!(
                "clips are {:?}, the first folder's are {first_dims:?}: every folder needs one clip shape",
                &other.rgb.dims()[1..]
            ),
        ));
    }
    let mut tasks: Vec<String> = Vec::new();
    for s in &sets {
        if !tasks.contains(&s.instruction) {
            tasks.push(s.instruction.clone());
        }
    }

    let model_err = |e: &dyn std::fmt::Display| CliError::Model(e.to_string());
    let cfg = PatchTokenizerConfig {
        latent_channels,
        ..PatchTokenizerConfig::default()
    };
    let mut fit_videos = Vec::new();
    for s in &sets {
        let k = FIT_CLIPS.min(s.rgb.dim(0).map_err(|e| model_err(&e))?);
        for frames in [&s.rgb, &s.action_video] {
            let clip = frames.narrow(0, 0, k).map_err(|e| model_err(&e))?;
            fit_videos.push(to_video(&clip).map_err(|e| model_err(&e))?);
        }
    }
    let tokenizer = PatchTokenizer::fit(cfg, &fit_videos).map_err(|e| model_err(&e))?;
    drop(fit_videos);

    let total: u64 = sets.iter().map(|s| 2 * s.rgb.dims()[0] as u64).sum();
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} clips encoded",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let heartbeat = crate::progress::heartbeat(&bar, "pelican world-model data");
    let mut latents = Vec::new();
    let mut action_latents = Vec::new();
    let mut actions = Vec::new();
    let mut task_ids = Vec::new();
    for s in &sets {
        latents.push(encode_all(&tokenizer, &s.rgb, &bar).map_err(|e| model_err(&e))?);
        action_latents
            .push(encode_all(&tokenizer, &s.action_video, &bar).map_err(|e| model_err(&e))?);
        actions.push(s.unified.to_dtype(DType::F32).map_err(|e| model_err(&e))?);
        let id = tasks.iter().position(|t| *t == s.instruction).unwrap_or(0) as u32;
        task_ids.extend(std::iter::repeat_n(id, s.rgb.dims()[0]));
    }
    drop(heartbeat);
    bar.finish_and_clear();
    let cat = |parts: &[Tensor]| Tensor::cat(parts, 0).map_err(|e| model_err(&e));
    let data = LatentDataset::new(
        cat(&latents)?,
        Some(cat(&actions)?),
        Some(cat(&action_latents)?),
        task_ids,
    )
    .map_err(|e| model_err(&e))?;

    std::fs::create_dir_all(out).map_err(|source| CliError::Read {
        path: out.to_path_buf(),
        source,
    })?;
    tokenizer
        .save(&prepared.tokenizer_dir)
        .map_err(|e| model_err(&e))?;
    let json = serde_json::to_string_pretty(&tasks).map_err(|e| model_err(&e))?;
    std::fs::write(&prepared.tasks_file, json).map_err(|source| CliError::Read {
        path: prepared.tasks_file.clone(),
        source,
    })?;
    // Written last: its presence marks a finished preparation.
    data.save(&prepared.latents).map_err(|e| model_err(&e))?;
    Ok(Prepared { tasks, ..prepared })
}

/// Makes a stage folder servable on its own: the engine loads a world-model folder with its
/// tokenizer and task table beside the weights.
pub fn complete_checkpoint(stage_dir: &Path, prepared: &Prepared) -> Result<(), CliError> {
    let copy_err = |path: &Path| {
        let path = path.to_path_buf();
        move |source| CliError::Read { path, source }
    };
    let tokenizer_out = stage_dir.join(TOKENIZER_DIR);
    std::fs::create_dir_all(&tokenizer_out).map_err(copy_err(&tokenizer_out))?;
    for entry in
        std::fs::read_dir(&prepared.tokenizer_dir).map_err(copy_err(&prepared.tokenizer_dir))?
    {
        let entry = entry.map_err(copy_err(&prepared.tokenizer_dir))?;
        let target = tokenizer_out.join(entry.file_name());
        std::fs::copy(entry.path(), &target).map_err(copy_err(&target))?;
    }
    let target = stage_dir.join(TASKS_FILE);
    std::fs::copy(&prepared.tasks_file, &target).map_err(copy_err(&target))?;
    Ok(())
}
