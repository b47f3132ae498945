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

/// Training state file of an output folder.
pub const STATE_FILE: &str = "train_state.json";
/// Optimizer moments of an output folder.
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
/// One JSON line per step.
pub const LOG_FILE: &str = "loss_log.jsonl";

/// Which part of the recipe runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvaluatorStage {
    /// Base model and heads from scratch.
    Full,
    /// LoRA adapter on a frozen base, plus the heads.
    Lora,
}

impl EvaluatorStage {
    pub fn name(self) -> &'static str {
        match self {
            Self::Full => "full",
            Self::Lora => "lora",
        }
    }
}

/// Settings of one training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvaluatorTrainConfig {
    pub stage: EvaluatorStage,
    /// Total optimisation steps (raising it and rerunning continues the run).
    pub steps: u64,
    /// Clips per step.
    pub batch_size: usize,
    pub seed: u64,
    pub optimizer: ScheduleConfig,
    /// Fraction of training clips replaced by a corrupted (valid = 0) version. Measured on the
    /// reference world: at 0.25 a from-scratch run on 2,400 episodes stayed at the success
    /// prior for 500 steps, at 0 the same run learnt (AUROC 0.993 at 600 steps); the demo
    /// recipe therefore trains stage full without corruptions (its validity head then only
    /// sees valid clips).
    pub invalid_rate: f64,
    /// Without validation datasets: every `round(1 / val_fraction)`-th episode of each
    /// training set is held out (sets of 5 episodes or more).
    pub val_fraction: f64,
    /// Write a resumable checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: u64,
    /// LoRA rank and alpha (stage `lora`; merge scale alpha / r).
    pub lora_rank: usize,
    pub lora_alpha: f64,
    /// Weight of the auxiliary video loss at step 1, decaying linearly to 0 at the last step:
    /// the heads are also applied to the mean final state of the video tokens of each clip's
    /// last temporal patch (the end state decides success and progress). It gives the vision
    /// tower a direct gradient from the labels (through the last prompt token alone it arrives
    /// only once that token has learnt to attend to the right video tokens, which from scratch
    /// takes far longer than a CPU run lasts). Training-only: serving reads the last token.
    pub aux_video_weight: f64,
    /// Size of the from-scratch model (stage `full`).
    pub model: ModelSpec,
}

impl Default for EvaluatorTrainConfig {
    fn default() -> Self {
        Self {
            stage: EvaluatorStage::Full,
            steps: 600,
            batch_size: 8,
            seed: 0,
            optimizer: ScheduleConfig::default(),
            invalid_rate: 0.25,
            val_fraction: 0.1,
            checkpoint_every: 50,
            lora_rank: 8,
            lora_alpha: 16.0,
            aux_video_weight: 1.0,
            model: ModelSpec::default(),
        }
    }
}

impl EvaluatorTrainConfig {
    pub fn validate(&self) -> Result<()> {
        if self.batch_size == 0 {
            return Err(config_err("batch_size", "must be at least 1"));
        }
        let o = &self.optimizer;
        if !(o.lr.is_finite() && o.lr > 0.0) {
            return Err(config_err("lr", format!("{} must be positive", o.lr)));
        }
        for (field, v) in [
            ("invalid_rate", self.invalid_rate),
            ("val_fraction", self.val_fraction),
            ("optimizer.warmup_fraction", o.warmup_fraction),
            ("optimizer.min_lr_ratio", o.min_lr_ratio),
            ("aux_video_weight", self.aux_video_weight.min(1.0)),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(config_err(field, format!("{v} must lie in [0, 1]")));
            }
        }
        if !(o.weight_decay.is_finite() && o.weight_decay >= 0.0 && o.max_grad_norm >= 0.0) {
            return Err(config_err(
                "optimizer",
                "weight_decay and max_grad_norm must be non-negative",
            ));
        }
        Ok(())
    }

    /// Whether a run with `self` may continue one that was started with `other`: everything
    /// but the step count and the checkpoint interval must agree.
    fn resumable_from(&self, other: &Self) -> std::result::Result<(), String> {
        let mut a = self.clone();
        a.steps = other.steps;
        a.checkpoint_every = other.checkpoint_every;
        if a == *other {
            return Ok(());
        }
        let ja = serde_json::to_value(&a).unwrap_or_default();
        let jb = serde_json::to_value(other).unwrap_or_default();
        let differing: Vec<String> = match (ja.as_object(), jb.as_object()) {
            (Some(x), Some(y)) => x
                .iter()
                .filter(|(k, v)| y.get(*k) != Some(*v))
                .map(|(k, _)| k.clone())
                .collect(),
            _ => Vec::new(),
        };
        Err(differing.join(", "))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrainState {
    step: u64,
    config: EvaluatorTrainConfig,
    /// The base folder of a LoRA run (for people; not checked).
    base: Option<PathBuf>,
}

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

/// One training or validation clip, ready for the model.
#[derive(Debug, Clone)]
pub struct Clip {
    pub prompt: ProcessedPrompt,
    /// Labels of the source episode, with `valid` false for a corrupted clip.
    pub labels: EpisodeLabels,
    /// How the clip was corrupted, if it was.
    pub corruption: Option<Corruption>,
}

/// Loss of one batch, with its parts as numbers.
#[derive(Debug)]
pub struct BatchLoss {
    /// What is minimised: the last-token loss plus the weighted auxiliary video loss.
    pub total: Tensor,
    /// The last-token loss (what serving reads) and its three terms.
    pub main: f64,
    pub success: f64,
    pub progress: f64,
    pub validity: f64,
    /// The auxiliary video loss (0 when its weight is 0).
    pub aux: f64,
}

/// Held-out predictions and their simple metrics (the CLI adds AUROC and calibration).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationReport {
    /// Real held-out episodes.
    pub episodes: usize,
    /// Real clips plus one corrupted clip per episode.
    pub clips: usize,
    /// Per real clip: success label and q.
    pub success_labels: Vec<bool>,
    pub q: Vec<f64>,
    /// Per real clip: progress level and p (expected level / 4).
    pub progress_labels: Vec<u8>,
    pub p: Vec<f64>,
    /// Per clip (real, then corrupted): validity label and a.
    pub valid_labels: Vec<bool>,
    pub a: Vec<f64>,
    /// Fraction of real clips with `q >= 0.5` equal to the label.
    pub success_accuracy: f64,
    /// Mean |4 p - level| over real clips, in levels.
    pub progress_mae_levels: f64,
    /// Fraction of clips with `a >= 0.5` equal to the label.
    pub validity_accuracy: f64,
}

/// The episodes a run trains and validates on.
#[derive(Debug)]
struct Pool {
    sets: Vec<EpisodeSet>,
    /// (set, episode) pairs.
    train: Vec<(usize, usize)>,
    val: Vec<(usize, usize)>,
}

impl Pool {
    fn new(train_sets: Vec<EpisodeSet>, val_sets: Vec<EpisodeSet>, val_fraction: f64) -> Self {
        let mut train = Vec::new();
        let mut val = Vec::new();
        let hold_out = val_sets.is_empty() && val_fraction > 0.0;
        let every = (1.0 / val_fraction.max(1e-9)).round().max(2.0) as usize;
        for (s, set) in train_sets.iter().enumerate() {
            for e in 0..set.len() {
                if hold_out && set.len() >= 5 && e % every == every - 1 {
                    val.push((s, e));
                } else {
                    train.push((s, e));
                }
            }
        }
        let offset = train_sets.len();
        for (s, set) in val_sets.iter().enumerate() {
            val.extend((0..set.len()).map(|e| (offset + s, e)));
        }
        let mut sets = train_sets;
        sets.extend(val_sets);
        Self { sets, train, val }
    }
}

fn seeded(seed: u64, stream: u64, index: u64) -> ChaCha8Rng {
    let mix = stream
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(index.wrapping_mul(0xA076_1D64_78BD_642F));
    ChaCha8Rng::seed_from_u64(seed ^ mix)
}

const STREAM_EPOCH: u64 = 1;
const STREAM_CLIP: u64 = 2;
const STREAM_VAL: u64 = 3;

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
                let weights = init_weights(&model_cfg, hidden_std, cfg.seed, &Device::Cpu)?;
                let params = ModelParams::full(weights)?;
                let heads =
                    HeadVars::init(model_cfg.text.hidden_size, hidden_std, cfg.seed ^ 0x4EAD)?;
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
                let weights = read_checkpoint(base)?;
                let params = ModelParams::lora(
                    weights,
                    &model_cfg,
                    cfg.lora_rank,
                    cfg.lora_alpha,
                    cfg.seed,
                )?;
                let hidden = model_cfg.text.hidden_size;
                let heads = if base.join("heads.json").is_file() {
                    HeadVars::load(base, hidden)?
                } else {
                    HeadVars::init(hidden, hidden_std, cfg.seed ^ 0x4EAD)?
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

    /// Epoch `epoch`'s permutation of the training episodes.
    fn epoch_order(&self, epoch: u64) -> Vec<usize> {
        let n = self.pool.train.len();
        let mut order: Vec<usize> = (0..n).collect();
        let mut rng = seeded(self.cfg.seed, STREAM_EPOCH, epoch);
        for i in (1..n).rev() {
            let j = rng.random_range(0..=i);
            order.swap(i, j);
        }
        order
    }

    /// The clips of (1-based) step `step`.
    pub fn batch(&self, step: u64) -> Result<Vec<Clip>> {
        let n = self.pool.train.len() as u64;
        let bs = self.cfg.batch_size as u64;
        let mut clips = Vec::with_capacity(self.cfg.batch_size);
        let mut order: Option<(u64, Vec<usize>)> = None;
        for i in 0..bs {
            let k = (step.saturating_sub(1)) * bs + i;
            let epoch = k / n;
            if order.as_ref().is_none_or(|(e, _)| *e != epoch) {
                order = Some((epoch, self.epoch_order(epoch)));
            }
            let pos = order.as_ref().map_or(0, |(_, o)| o[(k % n) as usize]);
            let (s, e) = self.pool.train[pos];
            let mut rng = seeded(self.cfg.seed, STREAM_CLIP, k);
            let corrupted = rng.random::<f64>() < self.cfg.invalid_rate;
            let kind = Corruption::ALL[rng.random_range(0..Corruption::ALL.len())];
            let partner = self.splice_partner(s, e, &mut rng);
            clips.push(self.clip(s, e, corrupted.then_some(kind), partner, &mut rng)?);
        }
        Ok(clips)
    }

    /// Another episode of the same set, if the set has one.
    fn splice_partner(&self, s: usize, e: usize, rng: &mut ChaCha8Rng) -> Option<usize> {
        let n = self.pool.sets[s].len();
        (n > 1).then(|| (e + 1 + rng.random_range(0..n - 1)) % n)
    }

    fn clip(
        &self,
        s: usize,
        e: usize,
        corruption: Option<Corruption>,
        partner: Option<usize>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Clip> {
        let set = &self.pool.sets[s];
        let mut frames = set.frames_of(e);
        let mut labels = set.labels(e);
        if let Some(kind) = corruption {
            let other = partner.map(|p| set.frames_of(p));
            frames = corrupt(&frames, other.as_deref(), kind, rng);
            labels.valid = false;
        }
        Ok(Clip {
            prompt: self.prompt(set, &frames)?,
            labels,
            corruption,
        })
    }

    /// Final hidden states (B, D) of the clips' last prompt tokens.
    pub fn hidden(&self, prompts: &[ProcessedPrompt], track: bool) -> Result<Tensor> {
        let model = self.model(track)?;
        Ok(batch_last_hidden(&model, &self.processor, prompts, true)?.to_dtype(DType::F32)?)
    }

    /// q, p, a of the clips by the training forward (`track`: through the variables and the
    /// differentiable ops) with the tensor heads.
    pub fn head_outputs(
        &self,
        prompts: &[ProcessedPrompt],
        track: bool,
    ) -> Result<Vec<HeadOutputs>> {
        let logits = self.heads.logits(&self.hidden(prompts, track)?)?;
        let q: Vec<f32> = candle_nn::ops::sigmoid(&logits.success)?.to_vec1()?;
        let a: Vec<f32> = candle_nn::ops::sigmoid(&logits.validity)?.to_vec1()?;
        let probs: Vec<Vec<f32>> =
            candle_nn::ops::softmax(&logits.progress, D::Minus1)?.to_vec2()?;
        Ok(q.iter()
            .zip(&a)
            .zip(&probs)
            .map(|((&q, &a), pr)| {
                let level: f64 = pr
                    .iter()
                    .enumerate()
                    .map(|(k, &x)| k as f64 * f64::from(x))
                    .sum();
                HeadOutputs {
                    q: f64::from(q),
                    p: level / (PROGRESS_LEVELS - 1) as f64,
                    a: f64::from(a),
                }
            })
            .collect())
    }

    /// The last-token loss of a batch through the training forward.
    pub fn loss(&self, clips: &[Clip]) -> Result<BatchLoss> {
        self.loss_with_aux(clips, 0.0)
    }

    /// The loss of a batch with the auxiliary video loss weighted by `aux_weight`.
    pub fn loss_with_aux(&self, clips: &[Clip], aux_weight: f64) -> Result<BatchLoss> {
        if clips.is_empty() {
            return Err(config_err("batch", "no clips"));
        }
        let prompts: Vec<ProcessedPrompt> = clips.iter().map(|c| c.prompt.clone()).collect();
        let (last, video) = self.states(&prompts, aux_weight > 0.0)?;
        let (main, success, progress, validity) = self.head_loss(&last, clips)?;
        let scalar = |t: &Tensor| -> Result<f64> { Ok(f64::from(t.to_scalar::<f32>()?)) };
        let main_value = scalar(&main)?;
        let (total, aux) = match video {
            Some(v) => {
                let (aux, ..) = self.head_loss(&v, clips)?;
                ((&main + aux.affine(aux_weight, 0.0)?)?, scalar(&aux)?)
            }
            None => (main, 0.0),
        };
        Ok(BatchLoss {
            total,
            main: main_value,
            success,
            progress,
            validity,
            aux,
        })
    }

    /// Last-token final states (B, D) by the training forward and, with `pooled`, the mean
    /// final state of the video tokens of each clip's last temporal patch (B, D). The
    /// last-token rows are the values [`batch_last_hidden`] picks from the same forward.
    fn states(
        &self,
        prompts: &[ProcessedPrompt],
        pooled: bool,
    ) -> Result<(Tensor, Option<Tensor>)> {
        let model = self.model(true)?;
        let (hidden, offset) = batch_hidden(&model, &self.processor, prompts, true)?;
        let hidden = hidden.to_dtype(DType::F32)?;
        let (b, s, d) = hidden.dims3()?;
        let flat = hidden.reshape((b * s, d))?;
        let dev = flat.device();
        let last: Vec<u32> = prompts
            .iter()
            .enumerate()
            .map(|(i, p)| (i * s + p.input_ids.len() - 1 - offset) as u32)
            .collect();
        let last = flat.index_select(&Tensor::from_vec(last, b, dev)?, 0)?;
        if !pooled {
            return Ok((last, None));
        }
        let video = self.model_cfg.video_token_id;
        let start = self.model_cfg.vision_start_token_id;
        let mut w = vec![0f32; b * b * s];
        for (i, p) in prompts.iter().enumerate() {
            // The video tokens of the last temporal patch: after the last vision_start.
            let from = p
                .input_ids
                .iter()
                .rposition(|&t| t == start)
                .map_or(offset, |k| k.max(offset));
            let pos: Vec<usize> = p
                .input_ids
                .iter()
                .enumerate()
                .skip(from)
                .filter(|(_, t)| **t == video)
                .map(|(j, _)| j - offset)
                .collect();
            for &j in &pos {
                w[i * b * s + i * s + j] = 1.0 / pos.len() as f32;
            }
        }
        let pooled = Tensor::from_vec(w, (b, b * s), dev)?.matmul(&flat)?;
        Ok((last, Some(pooled)))
    }

    /// `BCE(q, success) + CE(progress) + BCE(a, valid)` of the heads on `hidden` (B, D), the
    /// first two over real clips only; returns the sum and the three terms.
    fn head_loss(&self, hidden: &Tensor, clips: &[Clip]) -> Result<(Tensor, f64, f64, f64)> {
        let logits = self.heads.logits(hidden)?;
        let dev = hidden.device();
        let b = clips.len();
        let vec = |f: &dyn Fn(&Clip) -> f32| -> Result<Tensor> {
            Ok(Tensor::from_vec(
                clips.iter().map(f).collect::<Vec<f32>>(),
                b,
                dev,
            )?)
        };
        let real = vec(&|c| if c.corruption.is_none() { 1.0 } else { 0.0 })?;
        let success = vec(&|c| f32::from(u8::from(c.labels.success)))?;
        let valid = vec(&|c| f32::from(u8::from(c.labels.valid)))?;
        let mut onehot = vec![0f32; b * PROGRESS_LEVELS];
        for (i, c) in clips.iter().enumerate() {
            onehot[i * PROGRESS_LEVELS + usize::from(c.labels.progress)] = 1.0;
        }
        let onehot = Tensor::from_vec(onehot, (b, PROGRESS_LEVELS), dev)?;
        let n_real = clips
            .iter()
            .filter(|c| c.corruption.is_none())
            .count()
            .max(1) as f64;
        let l_success = (bce_with_logits(&logits.success, &success)? * &real)?
            .sum_all()?
            .affine(1.0 / n_real, 0.0)?;
        let log_p = candle_nn::ops::log_softmax(&logits.progress, D::Minus1)?;
        let ce = (onehot * log_p)?.sum(D::Minus1)?.neg()?;
        let l_progress = (ce * &real)?.sum_all()?.affine(1.0 / n_real, 0.0)?;
        let l_validity = bce_with_logits(&logits.validity, &valid)?.mean_all()?;
        let total = ((&l_success + &l_progress)? + &l_validity)?;
        let scalar = |t: &Tensor| -> Result<f64> { Ok(f64::from(t.to_scalar::<f32>()?)) };
        Ok((
            total,
            scalar(&l_success)?,
            scalar(&l_progress)?,
            scalar(&l_validity)?,
        ))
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

    /// Scores the held-out episodes with the inference forward and the serving heads: each
    /// real clip, plus one corrupted clip per episode (kinds in turn) for the validity head.
    /// `None` without held-out episodes.
    pub fn validate(&self) -> Result<Option<ValidationReport>> {
        if self.pool.val.is_empty() {
            return Ok(None);
        }
        let mut clips = Vec::with_capacity(2 * self.pool.val.len());
        for &(s, e) in &self.pool.val {
            clips.push(self.clip(s, e, None, None, &mut seeded(0, STREAM_VAL, 0))?);
        }
        for (i, &(s, e)) in self.pool.val.iter().enumerate() {
            let mut rng = seeded(self.cfg.seed, STREAM_VAL, i as u64);
            let kind = Corruption::ALL[i % Corruption::ALL.len()];
            let partner = self.splice_partner(s, e, &mut rng);
            clips.push(self.clip(s, e, Some(kind), partner, &mut rng)?);
        }
        let model = self.model(false)?;
        let heads = self.heads.to_heads()?;
        let mut outputs = Vec::with_capacity(clips.len());
        for chunk in clips.chunks(self.cfg.batch_size) {
            let prompts: Vec<ProcessedPrompt> = chunk.iter().map(|c| c.prompt.clone()).collect();
            let hidden =
                batch_last_hidden(&model, &self.processor, &prompts, true)?.to_dtype(DType::F32)?;
            for row in hidden.to_vec2::<f32>()? {
                outputs.push(heads.apply(&row)?);
            }
        }
        let n = self.pool.val.len();
        let real = &outputs[..n];
        let labels: Vec<EpisodeLabels> = clips[..n].iter().map(|c| c.labels).collect();
        let success_labels: Vec<bool> = labels.iter().map(|l| l.success).collect();
        let q: Vec<f64> = real.iter().map(|o| o.q).collect();
        let progress_labels: Vec<u8> = labels.iter().map(|l| l.progress).collect();
        let p: Vec<f64> = real.iter().map(|o| o.p).collect();
        let valid_labels: Vec<bool> = clips.iter().map(|c| c.labels.valid).collect();
        let a: Vec<f64> = outputs.iter().map(|o| o.a).collect();
        let frac = |hits: usize, total: usize| hits as f64 / total.max(1) as f64;
        let success_accuracy = frac(
            q.iter()
                .zip(&success_labels)
                .filter(|(q, l)| (**q >= 0.5) == **l)
                .count(),
            n,
        );
        let progress_mae_levels = p
            .iter()
            .zip(&progress_labels)
            .map(|(p, l)| (p * (PROGRESS_LEVELS - 1) as f64 - f64::from(*l)).abs())
            .sum::<f64>()
            / n.max(1) as f64;
        let validity_accuracy = frac(
            a.iter()
                .zip(&valid_labels)
                .filter(|(a, l)| (**a >= 0.5) == **l)
                .count(),
            a.len(),
        );
        Ok(Some(ValidationReport {
            episodes: n,
            clips: clips.len(),
            success_labels,
            q,
            progress_labels,
            p,
            valid_labels,
            a,
            success_accuracy,
            progress_mae_levels,
            validity_accuracy,
        }))
    }
}

/// Numerically stable `BCE(sigmoid(x), y)` per element:
/// `max(x, 0) - x y + log(1 + exp(-|x|))`.
pub fn bce_with_logits(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    let soft = ((x.abs()?.neg()?.exp()? + 1.0)?).log()?;
    Ok(((x.relu()? - (x * y)?)? + soft)?)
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
