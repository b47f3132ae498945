//! The training loop of the evaluator (report Sec. 4.1): stage `full` trains a small Qwen3-VL
//! and its heads from scratch on simulator videos; stage `lora` freezes that base and trains a
//! PEFT LoRA adapter on the text tower plus the heads on a second dataset (world-model videos
//! labelled by the simulator).
//!
//! Every clip is turned into model input by [`build_prompt`] and run through
//! [`batch_last_hidden`], the functions the serving [`pelican_models::evaluator::Evaluator`] scores
//! with, so training sees exactly what serving sees (16 uniformly sampled frames, the
//! instruction + checklist prompt, the chat template, the shared-prefix batched forward, the
//! last prompt token's final hidden state).
//!
//! Loss per batch: `BCE(q, success) + CE(progress levels) + BCE(a, valid)`, the first two
//! averaged over real clips only (corrupted clips train validity alone), the last over all.
//!
//! Determinism and resumption: clip `k` of the run (`k = (step - 1) * batch + i`) is the
//! `k mod n`-th entry of epoch `k / n`'s permutation of the training episodes, and its
//! corruption is drawn from a stream seeded by `(seed, k)`; nothing depends on wall time or
//! on how the run was split into invocations. A checkpoint (`train_state.json`, the weights,
//! `optimizer.safetensors`) is written every `checkpoint_every` steps and at the end; a
//! trainer opened on a folder that holds one continues from it.
//!
//! Module map: `config` (stages, settings, the resumable state), `batches` (the training pool
//! and the deterministic clip order), `loss` (forward and loss), `validate` (held-out report);
//! this file holds the trainer, its step loop and checkpoints.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{D, DType, Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::data::{Corruption, EpisodeLabels, EpisodeSet, corrupt};
use super::error::{Result, ckpt_err, config_err, io_err};
use super::optim::{AdamW, ScheduleConfig};
use super::params::{HeadVars, ModelParams, check_adapter};
use super::spec::{ModelSpec, init_weights};
use pelican_models::evaluator::heads::PROGRESS_LEVELS;
use pelican_models::evaluator::model::read_checkpoint;
use pelican_models::evaluator::processor::ProcessedPrompt;
use pelican_models::evaluator::scoring::{batch_hidden, batch_last_hidden, build_prompt};
use pelican_models::evaluator::{
    EvaluatorConfig, HeadOutputs, Qwen3VlConfig, Qwen3VlModel, Qwen3VlProcessor,
};

mod batches;
mod config;
mod loss;
mod validate;

pub use batches::Clip;
use batches::Pool;
use config::TrainState;
pub use config::{EvaluatorStage, EvaluatorTrainConfig};
pub use loss::{BatchLoss, bce_with_logits};
pub use validate::ValidationReport;

/// Training state file of an output folder.
pub const STATE_FILE: &str = "train_state.json";
/// Optimizer moments of an output folder.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// One JSON line per step.
pub const LOG_FILE: &str = "loss_log.jsonl";

/// What the progress callback sees after every step.
#[derive(Debug, Clone, Serialize)]
pub struct EvaluatorTrainProgress {
    pub stage: &'static str,
    pub step: u64,
    pub total_steps: u64,
    /// Total loss of the step's batch.
    pub loss: f64,
    pub loss_success: f64,
    pub loss_progress: f64,
    pub loss_validity: f64,
    /// The auxiliary video loss (same three terms on the pooled video states) and its weight.
    pub loss_aux: f64,
    pub aux_weight: f64,
    pub lr: f64,
    /// Global gradient norm before clipping.
    pub grad_norm: f64,
    /// Seconds this step took (data, forward, backward, update).
    pub step_s: f64,
    /// Of which: building the batch (frame sampling, corruption, processor).
    pub data_s: f64,
    /// Of which: forward pass and loss.
    pub forward_s: f64,
    /// Of which: backward pass.
    pub backward_s: f64,
    /// Seconds since this invocation started.
    pub elapsed_s: f64,
}

/// Evaluator training on one output folder.
pub struct EvaluatorTrainer {
    cfg: EvaluatorTrainConfig,
    model_cfg: Qwen3VlConfig,
    processor: Qwen3VlProcessor,
    eval_cfg: EvaluatorConfig,
    params: ModelParams,
    heads: HeadVars,
    opt: AdamW,
    out: PathBuf,
    base: Option<PathBuf>,
    step: u64,
    started: Instant,
    pool: Pool,
}

impl std::fmt::Debug for EvaluatorTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EvaluatorTrainer")
            .field("stage", &self.cfg.stage)
            .field("step", &self.step)
            .field("out", &self.out)
            .finish()
    }
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|e| ckpt_err(path, e.to_string()))
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| ckpt_err(path, e.to_string()))?;
    std::fs::write(path, text).map_err(io_err(path))
}

/// The fps every dataset shares (the prompt's timestamps use it).
fn common_fps(sets: &[EpisodeSet]) -> Result<f64> {
    let first = sets
        .first()
        .ok_or_else(|| config_err("data", "no training dataset"))?;
    if let Some(other) = sets.iter().find(|s| (s.fps - first.fps).abs() > 1e-9) {
        return Err(config_err(
            "data",
            format!(
                "{} has fps {} but {} has {}: one evaluator config serves one frame rate",
                other.dir.display(),
                other.fps,
                first.dir.display(),
                first.fps
            ),
        ));
    }
    Ok(first.fps)
}

impl EvaluatorTrainer {
    /// Opens a run in `out`: continues the checkpoint there if there is one, else starts
    /// fresh (stage `full`: a seeded random model; stage `lora`: a zero adapter on `base`).
    pub fn new(
        cfg: EvaluatorTrainConfig,
        out: &Path,
        base: Option<&Path>,
        train_sets: Vec<EpisodeSet>,
        val_sets: Vec<EpisodeSet>,
    ) -> Result<Self> {
        Self::new_on(cfg, out, base, train_sets, val_sets, &Device::Cpu)
    }

    /// [`Self::new`] with the model, adapter and heads on `device` (docs/ARCHITECTURE.md,
    /// "Backends").
    pub fn new_on(
        cfg: EvaluatorTrainConfig,
        out: &Path,
        base: Option<&Path>,
        train_sets: Vec<EpisodeSet>,
        val_sets: Vec<EpisodeSet>,
        device: &Device,
    ) -> Result<Self> {
        cfg.validate()?;
        if train_sets.iter().all(EpisodeSet::is_empty) {
            return Err(config_err("data", "the training datasets hold no episodes"));
        }
        let state_path = out.join(STATE_FILE);
        let resume = state_path.is_file();
        let state: Option<TrainState> = if resume {
            let st: TrainState = read_json(&state_path)?;
            cfg.resumable_from(&st.config).map_err(|fields| {
                config_err(
                    "resume",
                    format!(
                        "{} holds a run with different settings ({fields}); use another --out",
                        out.display()
                    ),
                )
            })?;
            Some(st)
        } else {
            None
        };
        std::fs::create_dir_all(out).map_err(io_err(out))?;
        let hidden_std = cfg.model.initializer_range;
        let (model_cfg, processor, eval_cfg, params, heads) = match cfg.stage {
            EvaluatorStage::Full => {
                if base.is_some() {
                    return Err(config_err(
                        "base",
                        "stage full trains from scratch; --base is for stage lora",
                    ));
                }
                let model_cfg = cfg.model.config()?;
                let mut all: Vec<EpisodeSet> = train_sets.clone();
                all.extend(val_sets.iter().cloned());
                let eval_cfg = EvaluatorConfig {
                    video_fps: common_fps(&all)?,
                    ..EvaluatorConfig::default()
                };
                if !resume {
                    cfg.model.write_folder(out, &eval_cfg)?;
                }
                let saved = Qwen3VlConfig::from_dir(out)?;
                if saved != model_cfg {
                    return Err(config_err(
                        "model",
                        format!(
                            "{}/config.json differs from the requested model",
                            out.display()
                        ),
                    ));
                }
                let processor = Qwen3VlProcessor::load(out)?;
                let weights = init_weights(&model_cfg, hidden_std, cfg.seed, device)?;
                let params = ModelParams::full(weights)?;
                let heads = HeadVars::init(
                    model_cfg.text.hidden_size,
                    hidden_std,
                    cfg.seed ^ 0x4EAD,
                    device,
                )?;
                (model_cfg, processor, eval_cfg, params, heads)
            }
            EvaluatorStage::Lora => {
                let base = base.ok_or_else(|| {
                    config_err(
                        "base",
                        "stage lora needs --base (a stage-full model folder)",
                    )
                })?;
                let model_cfg = Qwen3VlConfig::from_dir(base)?;
                let processor = Qwen3VlProcessor::load(base)?;
                let eval_path = base.join("evaluator.json");
                let eval_cfg = if eval_path.is_file() {
                    read_json(&eval_path)?
                } else {
                    EvaluatorConfig::default()
                };
                let weights = read_checkpoint(base)?
                    .into_iter()
                    .map(|(k, t)| Ok((k, t.to_device(device)?)))
                    .collect::<Result<_>>()?;
                let params = ModelParams::lora(
                    weights,
                    &model_cfg,
                    cfg.lora_rank,
                    cfg.lora_alpha,
                    cfg.seed,
                )?;
                let hidden = model_cfg.text.hidden_size;
                let heads = if base.join("heads.json").is_file() {
                    HeadVars::load(base, hidden, device)?
                } else {
                    HeadVars::init(hidden, hidden_std, cfg.seed ^ 0x4EAD, device)?
                };
                (model_cfg, processor, eval_cfg, params, heads)
            }
        };
        let mut vars = params.vars();
        vars.extend(heads.vars());
        let mut opt = AdamW::new(&vars, cfg.optimizer.clone())?;
        let mut step = 0;
        if let Some(st) = &state {
            params.load_values(out)?;
            heads.load_values(out)?;
            opt.load(&out.join(OPTIMIZER_FILE))?;
            if opt.step_count() != st.step {
                return Err(ckpt_err(
                    out,
                    format!(
                        "optimizer is at step {} but {STATE_FILE} says {}: the last checkpoint \
                         was interrupted",
                        opt.step_count(),
                        st.step
                    ),
                ));
            }
            step = st.step;
            truncate_log(&out.join(LOG_FILE), step)?;
        }
        let pool = Pool::new(train_sets, val_sets, cfg.val_fraction);
        if pool.train.is_empty() {
            return Err(config_err(
                "data",
                "no training episodes left after the hold-out",
            ));
        }
        Ok(Self {
            cfg,
            model_cfg,
            processor,
            eval_cfg,
            params,
            heads,
            opt,
            out: out.to_path_buf(),
            base: base.map(Path::to_path_buf),
            step,
            started: Instant::now(),
            pool,
        })
    }

    pub fn config(&self) -> &EvaluatorTrainConfig {
        &self.cfg
    }

    pub fn model_config(&self) -> &Qwen3VlConfig {
        &self.model_cfg
    }

    /// The prompt settings training uses (and writes as `evaluator.json` in stage full).
    pub fn evaluator_config(&self) -> &EvaluatorConfig {
        &self.eval_cfg
    }

    pub fn processor(&self) -> &Qwen3VlProcessor {
        &self.processor
    }

    pub fn step_count(&self) -> u64 {
        self.step
    }

    pub fn is_done(&self) -> bool {
        self.step >= self.cfg.steps
    }

    /// Training and held-out episode counts.
    pub fn split_sizes(&self) -> (usize, usize) {
        (self.pool.train.len(), self.pool.val.len())
    }

    /// Every optimised variable: model (or adapter) weights by their saved names, heads as
    /// `heads.<name>`.
    pub fn trainable_vars(&self) -> BTreeMap<String, Var> {
        let mut v = self.params.vars();
        v.extend(self.heads.vars());
        v
    }

    /// Number of optimised scalars.
    pub fn trainable_parameters(&self) -> usize {
        self.trainable_vars()
            .values()
            .map(|v| v.as_tensor().elem_count())
            .sum()
    }

    /// The model as it is now. `track`: built from the variables (gradients flow, composite
    /// ops); otherwise from detached snapshots (the fused inference path `Evaluator` runs).
    pub fn model(&self, track: bool) -> Result<Qwen3VlModel> {
        let w = self.params.weights_with(track)?;
        Ok(Qwen3VlModel::from_weights(self.model_cfg.clone(), &w)?)
    }

    /// The prompt of `frames` of a dataset's task, as the evaluator builds it.
    pub fn prompt(
        &self,
        set: &EpisodeSet,
        frames: &[pelican_models::evaluator::RgbFrame],
    ) -> Result<ProcessedPrompt> {
        Ok(build_prompt(
            &self.processor,
            &self.eval_cfg,
            frames,
            &set.task.instruction,
            &set.task.checklist,
        )?)
    }

    /// One optimisation step.
    pub fn train_step(&mut self) -> Result<EvaluatorTrainProgress> {
        let t0 = Instant::now();
        let step = self.step + 1;
        let clips = self.batch(step)?;
        let data_s = t0.elapsed().as_secs_f64();
        let steps = self.cfg.steps.max(1) as f64;
        let aux_weight = self.cfg.aux_video_weight * (1.0 - (step - 1) as f64 / steps);
        let loss = self.loss_with_aux(&clips, aux_weight)?;
        let forward_s = t0.elapsed().as_secs_f64() - data_s;
        let grads = loss.total.backward()?;
        let backward_s = t0.elapsed().as_secs_f64() - data_s - forward_s;
        let lr = self.cfg.optimizer.lr_at(step, self.cfg.steps);
        let grad_norm = self.opt.step(&grads, lr)?;
        self.step = step;
        let progress = EvaluatorTrainProgress {
            stage: self.cfg.stage.name(),
            step,
            total_steps: self.cfg.steps,
            loss: loss.main,
            loss_success: loss.success,
            loss_progress: loss.progress,
            loss_validity: loss.validity,
            loss_aux: loss.aux,
            aux_weight,
            lr,
            grad_norm,
            step_s: t0.elapsed().as_secs_f64(),
            data_s,
            forward_s,
            backward_s,
            elapsed_s: self.started.elapsed().as_secs_f64(),
        };
        if !(progress.loss.is_finite() && progress.loss_aux.is_finite()) {
            return Err(config_err(
                "lr",
                format!(
                    "the loss became {} at step {step}; lower the learning rate",
                    progress.loss
                ),
            ));
        }
        self.log(&progress)?;
        if self.cfg.checkpoint_every > 0 && step.is_multiple_of(self.cfg.checkpoint_every) {
            self.save_checkpoint()?;
        }
        Ok(progress)
    }

    /// Trains up to `steps`, calling `progress` after each step (it returns false to stop
    /// early); a checkpoint is written at the end either way. Returns the step reached.
    pub fn run(
        &mut self,
        progress: &mut dyn FnMut(&EvaluatorTrainProgress) -> bool,
    ) -> Result<u64> {
        while !self.is_done() {
            let p = self.train_step()?;
            if !progress(&p) {
                break;
            }
        }
        self.save_checkpoint()?;
        Ok(self.step)
    }

    /// Writes the loadable artefacts (stage full: `model.safetensors`; stage lora: the peft
    /// adapter files; both: `heads.safetensors` + `heads.json`), then the optimizer and, last,
    /// `train_state.json`, so a state file always describes complete files.
    pub fn save_checkpoint(&self) -> Result<()> {
        self.params.save(&self.out)?;
        self.heads.to_heads()?.save(&self.out)?;
        if self.cfg.stage == EvaluatorStage::Lora {
            check_adapter(&self.out)?;
        }
        self.opt.save(&self.out.join(OPTIMIZER_FILE))?;
        write_json(
            &self.out.join(STATE_FILE),
            &TrainState {
                step: self.step,
                config: self.cfg.clone(),
                base: self.base.clone(),
            },
        )
    }

    fn log(&self, p: &EvaluatorTrainProgress) -> Result<()> {
        let path = self.out.join(LOG_FILE);
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io_err(&path))?;
        let line = serde_json::to_string(p).map_err(|e| ckpt_err(&path, e.to_string()))?;
        writeln!(f, "{line}").map_err(io_err(&path))
    }
}

/// Drops log lines of steps after `step` (a resumed run rewrites them).
fn truncate_log(path: &Path, step: u64) -> Result<()> {
    if !path.is_file() {
        return Ok(());
    }
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v.get("step").and_then(serde_json::Value::as_u64))
                .is_some_and(|s| s <= step)
        })
        .collect();
    let mut out = kept.join("\n");
    if !out.is_empty() {
        out.push('\n');
    }
    std::fs::write(path, out).map_err(io_err(path))
}

/// Reads every dataset folder.
pub fn load_sets(dirs: &[PathBuf]) -> Result<Vec<EpisodeSet>> {
    dirs.iter().map(|d| EpisodeSet::load(d)).collect()
}
