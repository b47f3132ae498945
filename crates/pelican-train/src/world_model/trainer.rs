//! Training stages of the world model (report Sec. 3.1 and 3.4):
//! 1. `FlowMatching`: bidirectional target-only flow matching (eq:flow_loss) + MoE balancing
//!    loss (eq:moe_balance), selection-bias updates and the `s_r` ramp.
//! 2. `TeacherForcing`: causal adaptation on `[clean; noisy]` slots with per-chunk sigma.
//! 3. `OdeDistillation`: the current (causal teacher) weights record probability-flow ODE
//!    trajectories chunk by chunk through the student's 4 sigmas; the student then regresses
//!    `x0 = x - sigma v` onto the teacher's endpoint from each recorded state.
//!
//! Every step's randomness is drawn from `seed ^ step`, so a resumed run continues exactly.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::{self, EMA_FILE, OPTIMIZER_FILE, STATE_FILE};
use super::data::LatentDataset;
use super::ema::Ema;
use super::optim::{AdamW, AdamWConfig};
use pelican_models::world_model::causal::{
    ChunkSolver, StreamHooks, generate_streaming, ode_grid_through, prefill, student_sigmas,
    teacher_forcing_batch,
};
use pelican_models::world_model::error::{Result, WorldModelError, config_err, input_err};
use pelican_models::world_model::flow::{flow_batch, flow_loss, randn, sample_training_sigma};
use pelican_models::world_model::moe::routed_ramp;
use pelican_models::world_model::{
    ActionConditions, DitConfig, DitInput, KvCache, ModelAttention, Params, TextInput, WorldModel,
};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Stage {
    FlowMatching,
    TeacherForcing,
    /// `pairs` clips of ODE trajectories, `teacher_substeps` Euler steps per student interval.
    OdeDistillation {
        pairs: usize,
        teacher_substeps: usize,
    },
}

impl Stage {
    pub fn name(&self) -> &'static str {
        match self {
            Self::FlowMatching => "flow_matching",
            Self::TeacherForcing => "teacher_forcing",
            Self::OdeDistillation { .. } => "ode_distillation",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub stage: Stage,
    pub steps: u64,
    pub batch_size: usize,
    pub optimizer: AdamWConfig,
    pub ema_decay: f64,
    /// Shift of the logit-normal training sigmas.
    pub sigma_shift: f64,
    /// Conditioning latent frames (1: the first RGB frame).
    pub n_cond: usize,
    pub seed: u64,
    pub checkpoint_every: u64,
}

impl TrainConfig {
    pub fn new(stage: Stage, steps: u64) -> Self {
        Self {
            stage,
            steps,
            batch_size: 4,
            optimizer: AdamWConfig::default(),
            ema_decay: 0.999,
            sigma_shift: 3.0,
            n_cond: 1,
            seed: 0,
            checkpoint_every: 100,
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.batch_size == 0 {
            return Err(config_err("batch_size", "must be >= 1"));
        }
        if self.n_cond == 0 {
            return Err(config_err("n_cond", "must be >= 1"));
        }
        if !(0.0..1.0).contains(&self.ema_decay) {
            return Err(config_err(
                "ema_decay",
                format!("{} must be in [0, 1)", self.ema_decay),
            ));
        }
        if self.optimizer.lr.is_nan() || self.optimizer.lr <= 0.0 {
            return Err(config_err("optimizer.lr", "must be > 0"));
        }
        if let Stage::OdeDistillation {
            pairs,
            teacher_substeps,
        } = self.stage
            && (pairs == 0 || teacher_substeps == 0)
        {
            return Err(config_err(
                "stage",
                "ode_distillation needs pairs >= 1 and teacher_substeps >= 1",
            ));
        }
        Ok(())
    }
}

/// What the progress callback sees after every step.
#[derive(Clone, Debug, Serialize)]
pub struct TrainProgress {
    pub stage: &'static str,
    pub step: u64,
    pub total_steps: u64,
    pub loss: f64,
    pub task_loss: f64,
    pub balance_loss: f64,
    pub lr: f64,
    pub elapsed_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct TrainState {
    step: u64,
    config: TrainConfig,
}

/// ODE pairs recorded from the causal teacher.
#[derive(Clone, Debug)]
struct OdePairs {
    /// Clip indices into the dataset.
    clips: Vec<usize>,
    /// `[P, C, T, H, W]`: conditioning frames + the teacher's generated endpoints.
    endpoints: Tensor,
    /// `[P, S, C, T - n_cond, H, W]`: states at each student sigma.
    states: Tensor,
}

pub struct Trainer {
    model: WorldModel,
    opt: AdamW,
    ema: Ema,
    cfg: TrainConfig,
    dir: PathBuf,
    step: u64,
    started: Instant,
    pairs: Option<OdePairs>,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("stage", &self.cfg.stage)
            .field("step", &self.step)
            .finish()
    }
}

fn named_vars(params: &Params) -> Vec<(String, candle_core::Var)> {
    params
        .varmap()
        .data()
        .lock()
        .map(|d| d.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
        .unwrap_or_default()
}

fn step_rng(seed: u64, step: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ step.wrapping_mul(0xA076_1D64_78BD_642F))
}

impl Trainer {
    /// Start (or resume, when `dir` holds a `train_state.json`) a stage. A fresh stage starts
    /// from `init` (a checkpoint folder) when given, else from a seeded initialisation.
    pub fn new(
        model_cfg: &DitConfig,
        cfg: TrainConfig,
        dir: &Path,
        init: Option<&Path>,
        device: &Device,
    ) -> Result<Self> {
        cfg.validate()?;
        let state_path = dir.join(STATE_FILE);
        let resume = state_path.exists();
        let (model, source) = if resume {
            (
                checkpoint::load_model(dir, device, false)?,
                Some(dir.to_path_buf()),
            )
        } else if let Some(init) = init {
            (checkpoint::load_model(init, device, false)?, None)
        } else {
            let params = Params::new(cfg.seed, device);
            let m = WorldModel::new(model_cfg, &params)?;
            m.init_context_from_main()?;
            (m, None)
        };
        if model.config() != model_cfg {
            return Err(config_err(
                "model",
                "the checkpoint's config differs from the requested model",
            ));
        }
        let vars = named_vars(model.params());
        let mut opt = AdamW::new(vars.clone(), cfg.optimizer.clone())?;
        let mut ema = Ema::new(vars, cfg.ema_decay)?;
        let mut step = 0;
        if let Some(src) = source {
            let text =
                std::fs::read_to_string(&state_path).map_err(|source| WorldModelError::Io {
                    path: state_path.clone(),
                    source,
                })?;
            let st: TrainState =
                serde_json::from_str(&text).map_err(|source| WorldModelError::Json {
                    path: state_path.clone(),
                    source,
                })?;
            if st.config.stage != cfg.stage {
                return Err(config_err(
                    "stage",
                    format!("{} holds a {} run", dir.display(), st.config.stage.name()),
                ));
            }
            opt.load(&src.join(OPTIMIZER_FILE))?;
            ema.load(&src.join(EMA_FILE))?;
            step = st.step;
        }
        std::fs::create_dir_all(dir).map_err(|source| WorldModelError::Io {
            path: dir.into(),
            source,
        })?;
        Ok(Self {
            model,
            opt,
            ema,
            cfg,
            dir: dir.to_path_buf(),
            step,
            started: Instant::now(),
            pairs: None,
        })
    }

    pub fn model(&self) -> &WorldModel {
        &self.model
    }

    pub fn step_count(&self) -> u64 {
        self.step
    }

    pub fn is_done(&self) -> bool {
        self.step >= self.cfg.steps
    }

    /// Write model, buffers, optimizer, EMA and state (a resumable checkpoint).
    pub fn save_checkpoint(&self) -> Result<()> {
        checkpoint::save_model(&self.dir, &self.model)?;
        self.opt.save(&self.dir.join(OPTIMIZER_FILE))?;
        self.ema.save(&self.dir.join(EMA_FILE))?;
        let st = TrainState {
            step: self.step,
            config: self.cfg.clone(),
        };
        let path = self.dir.join(STATE_FILE);
        let json = serde_json::to_string_pretty(&st).map_err(|source| WorldModelError::Json {
            path: path.clone(),
            source,
        })?;
        std::fs::write(&path, json).map_err(|source| WorldModelError::Io { path, source })
    }

    fn log(&self, p: &TrainProgress) -> Result<()> {
        let path = self.dir.join("loss_log.jsonl");
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|source| WorldModelError::Io {
                path: path.clone(),
                source,
            })?;
        let line = serde_json::to_string(p).map_err(|source| WorldModelError::Json {
            path: path.clone(),
            source,
        })?;
        writeln!(f, "{line}").map_err(|source| WorldModelError::Io { path, source })
    }

    fn check_data(&self, data: &LatentDataset) -> Result<()> {
        if data.is_empty() {
            return Err(input_err("data", "dataset is empty"));
        }
        if data.latent_frames() <= self.cfg.n_cond {
            return Err(input_err(
                "data",
                format!(
                    "{} latent frames leave no target after {} conditioning",
                    data.latent_frames(),
                    self.cfg.n_cond
                ),
            ));
        }
        Ok(())
    }

    fn forward(
        &self,
        inp: &DitInput<'_>,
        mask: Option<&Tensor>,
    ) -> Result<pelican_models::world_model::DitOutput> {
        self.model.forward(inp, ModelAttention::Full(mask))
    }

    /// Teacher-forced pass over `[clean; noisy]` slots; returns the velocity at the noisy
    /// slots `[B, C, T - n_cond, H, W]` and the routing statistics.
    fn teacher_forced(
        &self,
        clean: &Tensor,
        noisy: &Tensor,
        sigmas: &Tensor,
        text: &TextInput,
        actions: &ActionConditions,
        routed_scale: f64,
    ) -> Result<(
        Tensor,
        Vec<pelican_models::world_model::moe::LayerRoutingStats>,
    )> {
        let n_cond = self.cfg.n_cond;
        let tf = teacher_forcing_batch(clean, noisy, sigmas, n_cond)?;
        let (_, _, t, h, w) = clean.dims5()?;
        let p = self.model.config().patch_spatial;
        let mask = tf.layout.mask((h / p) * (w / p), None, clean.device())?;
        let inp = DitInput {
            latents: &tf.latents,
            cond_mask: &tf.cond_mask,
            sigma: &tf.sigma,
            positions: &tf.layout.positions,
            text,
            actions: Some(actions),
            routed_scale,
        };
        let out = self.forward(&inp, Some(&mask))?;
        Ok((out.velocity.narrow(2, t, t - n_cond)?, out.routing))
    }

    /// Per-chunk sigmas `[B, T - n_cond]` and the noisy target frames.
    fn noisy_targets(
        &self,
        rng: &mut ChaCha8Rng,
        clean: &Tensor,
    ) -> Result<(Tensor, Tensor, Tensor)> {
        let (b, c, t, h, w) = clean.dims5()?;
        let nt = t - self.cfg.n_cond;
        let sig: Vec<f32> = (0..b * nt)
            .map(|_| sample_training_sigma(rng, self.cfg.sigma_shift) as f32)
            .collect();
        let sigmas = Tensor::from_vec(sig, (b, nt), clean.device())?;
        let eps = randn(rng, &[b, c, nt, h, w], clean.device())?;
        let x0 = clean.narrow(2, self.cfg.n_cond, nt)?;
        let s5 = sigmas.reshape((b, 1, nt, 1, 1))?;
        let noisy = (x0.broadcast_mul(&(1.0 - &s5)?)? + eps.broadcast_mul(&s5)?)?;
        Ok((sigmas, noisy, (eps - x0)?))
    }

    fn ensure_pairs(&mut self, data: &LatentDataset) -> Result<()> {
        let Stage::OdeDistillation {
            pairs,
            teacher_substeps,
        } = self.cfg.stage
        else {
            return Ok(());
        };
        if self.pairs.is_some() {
            return Ok(());
        }
        let path = self.dir.join("ode_pairs.safetensors");
        if path.exists() {
            let mut t = candle_core::safetensors::load(&path, self.model.params().device())?;
            let get = |t: &mut std::collections::HashMap<String, Tensor>, n: &str| {
                t.remove(n).ok_or_else(|| WorldModelError::Checkpoint {
                    path: path.clone(),
                    reason: format!("missing {n}"),
                })
            };
            let clips = get(&mut t, "clips")?
                .to_vec1::<u32>()?
                .into_iter()
                .map(|i| i as usize)
                .collect();
            self.pairs = Some(OdePairs {
                clips,
                endpoints: get(&mut t, "endpoints")?,
                states: get(&mut t, "states")?,
            });
            return Ok(());
        }
        let n_cond = self.cfg.n_cond;
        let t_lat = data.latent_frames();
        let student = student_sigmas();
        let grid = ode_grid_through(&student, teacher_substeps);
        let solver = ChunkSolver::Euler(grid);
        let clips: Vec<usize> = (0..pairs).map(|i| i % data.len()).collect();
        let mut endpoints = Vec::new();
        let mut states = Vec::new();
        let mut rng = step_rng(self.cfg.seed ^ 0x0DE, 0);
        for group in clips.chunks(self.cfg.batch_size) {
            let (clean, actions, text) = data.batch(group)?;
            let (b, c, _, h, w) = clean.dims5()?;
            let mut cache = KvCache::new(self.model.num_attention_layers(), None);
            prefill(
                &self.model,
                &mut cache,
                &clean.narrow(2, 0, n_cond)?,
                &text,
                Some(&actions),
            )?;
            let mut recorded: Vec<Vec<Option<Tensor>>> =
                vec![vec![None; t_lat - n_cond]; student.len()];
            let dev = clean.device().clone();
            let mut noise = |_: usize, _: usize| randn(&mut rng, &[b, c, 1, h, w], &dev);
            let mut check = |_: usize| Ok(());
            let mut observe = |frame: usize, sigma: f64, x: &Tensor| -> Result<()> {
                if let Some(k) = student.iter().position(|s| (s - sigma).abs() < 1e-12) {
                    recorded[k][frame - n_cond] = Some(x.clone());
                }
                Ok(())
            };
            let generated = generate_streaming(
                &self.model,
                &mut cache,
                t_lat,
                &solver,
                &text,
                Some(&actions),
                StreamHooks {
                    commit_last: false,
                    noise: &mut noise,
                    check: &mut check,
                    observe: Some(&mut observe),
                },
            )?;
            endpoints.push(Tensor::cat(&[&clean.narrow(2, 0, n_cond)?, &generated], 2)?);
            let per_sigma: Vec<Tensor> = recorded
                .into_iter()
                .map(|frames| {
                    let fs: Vec<Tensor> = frames
                        .into_iter()
                        .map(|f| f.ok_or_else(|| input_err("ode", "missing recorded state")))
                        .collect::<Result<_>>()?;
                    Ok(Tensor::cat(&fs, 2)?)
                })
                .collect::<Result<_>>()?;
            states.push(Tensor::stack(&per_sigma, 1)?);
        }
        let op = OdePairs {
            clips,
            endpoints: Tensor::cat(&endpoints, 0)?,
            states: Tensor::cat(&states, 0)?,
        };
        let mut t = std::collections::HashMap::new();
        t.insert(
            "clips".to_string(),
            Tensor::new(
                op.clips
                    .iter()
                    .map(|&i| i as u32)
                    .collect::<Vec<_>>()
                    .as_slice(),
                &Device::Cpu,
            )?,
        );
        t.insert("endpoints".to_string(), op.endpoints.clone());
        t.insert("states".to_string(), op.states.clone());
        candle_core::safetensors::save(&t, &path)?;
        self.pairs = Some(op);
        Ok(())
    }

    /// The stage's task loss on a batch drawn from `rng`, and the routing statistics.
    fn stage_loss(
        &mut self,
        data: &LatentDataset,
        rng: &mut ChaCha8Rng,
        step: u64,
    ) -> Result<(
        Tensor,
        Vec<pelican_models::world_model::moe::LayerRoutingStats>,
    )> {
        self.check_data(data)?;
        self.ensure_pairs(data)?;
        let n_cond = self.cfg.n_cond;
        let bs = self.cfg.batch_size;
        let routed_scale = match (&self.cfg.stage, &self.model.config().moe) {
            (Stage::FlowMatching, Some(m)) => routed_ramp(step, m.routed_ramp_steps),
            _ => 1.0,
        };
        Ok(match self.cfg.stage.clone() {
            Stage::FlowMatching => {
                let idx: Vec<usize> = (0..bs).map(|_| rng.random_range(0..data.len())).collect();
                let (clean, actions, text) = data.batch(&idx)?;
                let sigmas: Vec<f64> = (0..bs)
                    .map(|_| sample_training_sigma(rng, self.cfg.sigma_shift))
                    .collect();
                let noise = randn(rng, clean.dims(), clean.device())?;
                let fb = flow_batch(&clean, n_cond, &sigmas, &noise)?;
                let positions: Vec<usize> = (0..clean.dim(2)?).collect();
                let out = self.forward(
                    &DitInput {
                        latents: &fb.latents,
                        cond_mask: &fb.cond_mask,
                        sigma: &fb.sigma,
                        positions: &positions,
                        text: &text,
                        actions: Some(&actions),
                        routed_scale,
                    },
                    None,
                )?;
                (
                    flow_loss(&out.velocity, &fb.target, &fb.loss_mask)?,
                    out.routing,
                )
            }
            Stage::TeacherForcing => {
                let idx: Vec<usize> = (0..bs).map(|_| rng.random_range(0..data.len())).collect();
                let (clean, actions, text) = data.batch(&idx)?;
                let (sigmas, noisy, target) = self.noisy_targets(rng, &clean)?;
                let (pred, routing) =
                    self.teacher_forced(&clean, &noisy, &sigmas, &text, &actions, routed_scale)?;
                (pred.sub(&target)?.sqr()?.mean_all()?, routing)
            }
            Stage::OdeDistillation { .. } => {
                let pairs = self
                    .pairs
                    .clone()
                    .ok_or_else(|| input_err("ode", "pairs not generated"))?;
                let student = student_sigmas();
                let np = pairs.clips.len();
                let pick: Vec<usize> = (0..bs).map(|_| rng.random_range(0..np)).collect();
                let clip_idx: Vec<usize> = pick.iter().map(|&i| pairs.clips[i]).collect();
                let (_, actions, text) = data.batch(&clip_idx)?;
                let dev = pairs.endpoints.device().clone();
                let ids = Tensor::new(
                    pick.iter()
                        .map(|&i| i as u32)
                        .collect::<Vec<_>>()
                        .as_slice(),
                    &dev,
                )?;
                let clean = pairs.endpoints.index_select(&ids, 0)?;
                let states = pairs.states.index_select(&ids, 0)?; // [B, S, C, nt, H, W]
                let (b, _, t, _, _) = clean.dims5()?;
                let nt = t - n_cond;
                let mut noisy_frames = Vec::with_capacity(nt);
                let mut sig = vec![0f32; b * nt];
                for f in 0..nt {
                    let mut rows = Vec::with_capacity(b);
                    for bi in 0..b {
                        let k = rng.random_range(0..student.len());
                        sig[bi * nt + f] = student[k] as f32;
                        rows.push(
                            states
                                .narrow(0, bi, 1)?
                                .narrow(1, k, 1)?
                                .squeeze(1)?
                                .narrow(2, f, 1)?,
                        );
                    }
                    noisy_frames.push(Tensor::cat(&rows, 0)?);
                }
                let noisy = Tensor::cat(&noisy_frames, 2)?;
                let sigmas = Tensor::from_vec(sig, (b, nt), &dev)?;
                let (v, routing) =
                    self.teacher_forced(&clean, &noisy, &sigmas, &text, &actions, routed_scale)?;
                let s5 = sigmas.reshape((b, 1, nt, 1, 1))?;
                let x0_hat = (&noisy - v.broadcast_mul(&s5)?)?;
                (
                    x0_hat
                        .sub(&clean.narrow(2, n_cond, nt)?)?
                        .sqr()?
                        .mean_all()?,
                    routing,
                )
            }
        })
    }

    /// Task loss of the stage on a fixed batch (seeded by `seed`), without a parameter update.
    pub fn validation_loss(&mut self, data: &LatentDataset, seed: u64) -> Result<f64> {
        let mut rng = step_rng(seed, u64::MAX);
        let (loss, _) = self.stage_loss(data, &mut rng, u64::MAX)?;
        Ok(f64::from(loss.to_scalar::<f32>()?))
    }

    /// One optimisation step.
    pub fn train_step(&mut self, data: &LatentDataset) -> Result<TrainProgress> {
        let step = self.step + 1;
        let mut rng = step_rng(self.cfg.seed, step);
        let (task_loss, routing) = self.stage_loss(data, &mut rng, step)?;
        let balance = self.model.moe_balance_loss(&routing)?;
        let loss = match &balance {
            Some(b) => (&task_loss + b)?,
            None => task_loss.clone(),
        };
        let grads = loss.backward()?;
        let lr = self.opt.step(&grads)?;
        self.model.update_selection_biases(&routing)?;
        self.ema.update(step)?;
        self.step = step;
        let scalar = |t: &Tensor| -> Result<f64> { Ok(f64::from(t.to_scalar::<f32>()?)) };
        let progress = TrainProgress {
            stage: self.cfg.stage.name(),
            step,
            total_steps: self.cfg.steps,
            loss: scalar(&loss)?,
            task_loss: scalar(&task_loss)?,
            balance_loss: balance.as_ref().map(scalar).transpose()?.unwrap_or(0.0),
            lr,
            elapsed_s: self.started.elapsed().as_secs_f64(),
        };
        self.log(&progress)?;
        if self.cfg.checkpoint_every > 0 && step.is_multiple_of(self.cfg.checkpoint_every) {
            self.save_checkpoint()?;
        }
        Ok(progress)
    }

    /// Train to `steps`, calling `progress` after each step; it returns `false` to stop early
    /// (a checkpoint is written either way).
    pub fn run(
        &mut self,
        data: &LatentDataset,
        progress: &mut dyn FnMut(&TrainProgress) -> bool,
    ) -> Result<u64> {
        while !self.is_done() {
            let p = self.train_step(data)?;
            if !progress(&p) {
                break;
            }
        }
        self.save_checkpoint()?;
        Ok(self.step)
    }
}

/// The whole recipe the CLI runs (`pelican train world-model --config spec.json --data
/// latents.safetensors --out DIR`): every stage in order, each in `DIR/<i>_<stage>/`,
/// initialised from the previous stage's weights; finished stages are skipped on resume.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WorldModelTrainSpec {
    pub model: DitConfig,
    pub stages: Vec<TrainConfig>,
}

pub fn train_world_model(
    spec: &WorldModelTrainSpec,
    data: &LatentDataset,
    out_dir: &Path,
    device: &Device,
    progress: &mut dyn FnMut(&TrainProgress) -> bool,
) -> Result<PathBuf> {
    if spec.stages.is_empty() {
        return Err(config_err("stages", "at least one stage is required"));
    }
    let mut prev: Option<PathBuf> = None;
    for (i, stage) in spec.stages.iter().enumerate() {
        let dir = out_dir.join(format!("{i}_{}", stage.stage.name()));
        let mut trainer = Trainer::new(&spec.model, stage.clone(), &dir, prev.as_deref(), device)?;
        let mut keep_going = true;
        if !trainer.is_done() {
            trainer.run(data, &mut |p| {
                keep_going = progress(p);
                keep_going
            })?;
        }
        if !keep_going {
            return Ok(dir);
        }
        prev = Some(dir);
    }
    prev.ok_or_else(|| config_err("stages", "no stage ran"))
}
