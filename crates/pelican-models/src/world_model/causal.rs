//! The causal few-step student (report Sec. 3.4; notes Sec. 3).
//!
//! Chunks are single latent frames. Block-causal attention lets frame `c` see frames `<= c`;
//! the action conditions of frame `c` are indexed by its own position and so stay fully
//! visible. Teacher forcing trains on `[clean(all); noisy(targets)]` slots, where a noisy slot
//! sees the clean slots before it and itself. At inference each chunk is denoised with the
//! 4-step schedule (`sigma = 1, 0.9375, 0.8333, 0.625`, the shift-5 warp of
//! `[1000, 750, 500, 250] / 1000`), predicting `x0 = x - sigma v` and re-noising with fresh
//! noise, then re-run once on its clean `x0` at `sigma = 0` to commit clean keys/values.

use candle_core::{Device, Tensor};

use super::error::{Result, input_err};
use super::flow::shift_sigma;
use super::kv_cache::{KvCache, Window};
use super::model::{ActionConditions, DitInput, ModelAttention, TextInput, WorldModel};
use crate::ops::NEG_INF;

/// The student's 4-step schedule.
pub fn student_sigmas() -> Vec<f64> {
    [1000.0, 750.0, 500.0, 250.0]
        .iter()
        .map(|t: &f64| shift_sigma(t / 1000.0, 5.0))
        .collect()
}

/// Whether a slot carries a clean (committed) or a noisy (being denoised) frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlotRole {
    Clean,
    Noisy,
}

/// Positions and roles of the frame slots of one pass.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SlotLayout {
    pub positions: Vec<usize>,
    pub roles: Vec<SlotRole>,
}

impl SlotLayout {
    /// Frames `0..frames`, all clean: plain block-causal attention.
    pub fn block_causal(frames: usize) -> Self {
        Self {
            positions: (0..frames).collect(),
            roles: vec![SlotRole::Clean; frames],
        }
    }

    /// Teacher forcing: clean frames `0..frames`, then noisy copies of `n_cond..frames`.
    pub fn teacher_forcing(frames: usize, n_cond: usize) -> Self {
        let mut positions: Vec<usize> = (0..frames).collect();
        positions.extend(n_cond..frames);
        let mut roles = vec![SlotRole::Clean; frames];
        roles.extend(std::iter::repeat_n(
            SlotRole::Noisy,
            frames.saturating_sub(n_cond),
        ));
        Self { positions, roles }
    }

    fn visible(&self, q: usize, k: usize, window: Option<Window>) -> bool {
        if q == k {
            return true;
        }
        let (pq, pk) = (self.positions[q], self.positions[k]);
        let causal = match (self.roles[q], self.roles[k]) {
            (SlotRole::Clean, SlotRole::Clean) => pk <= pq,
            (SlotRole::Noisy, SlotRole::Clean) => pk < pq,
            (_, SlotRole::Noisy) => false,
        };
        let in_window = match window {
            Some(w) => pk < w.sink_frames || pq.saturating_sub(pk) <= w.window_frames,
            None => true,
        };
        causal && in_window
    }

    /// Additive attention mask `[F N, F N]` (0 visible, very negative hidden).
    pub fn mask(
        &self,
        tokens_per_frame: usize,
        window: Option<Window>,
        dev: &Device,
    ) -> Result<Tensor> {
        let f = self.positions.len();
        let n = tokens_per_frame;
        let l = f * n;
        let mut m = vec![0f32; l * l];
        for q in 0..f {
            for k in 0..f {
                if !self.visible(q, k, window) {
                    for i in 0..n {
                        let row = (q * n + i) * l + k * n;
                        m[row..row + n].fill(NEG_INF);
                    }
                }
            }
        }
        Ok(Tensor::from_vec(m, (l, l), dev)?)
    }
}

/// Inputs of a teacher-forcing step built from clean clips.
#[derive(Clone, Debug)]
pub struct TeacherForcingBatch {
    pub layout: SlotLayout,
    pub latents: Tensor,
    pub cond_mask: Tensor,
    pub sigma: Tensor,
    /// Clean targets `Z_0` of the noisy slots, `[B, C, T - n_cond, H, W]`.
    pub clean_targets: Tensor,
    /// Noisy slots' latents `[B, C, T - n_cond, H, W]` and their sigmas `[B, T - n_cond]`.
    pub noisy: Tensor,
    pub noisy_sigma: Tensor,
    pub n_cond: usize,
}

/// Build `[clean; noisy]` slots. `clean [B, C, T, H, W]`; `noisy [B, C, T - n_cond, H, W]` are
/// the noisy versions of the target frames at `sigmas [B, T - n_cond]` (per chunk).
pub fn teacher_forcing_batch(
    clean: &Tensor,
    noisy: &Tensor,
    sigmas: &Tensor,
    n_cond: usize,
) -> Result<TeacherForcingBatch> {
    let (b, _, t, _, _) = clean.dims5()?;
    if n_cond == 0 || n_cond >= t {
        return Err(input_err("n_cond", format!("{n_cond} must be in 1..{t}")));
    }
    let nt = t - n_cond;
    if sigmas.dims() != [b, nt] || noisy.dim(2)? != nt {
        return Err(input_err(
            "sigmas",
            format!("expected [{b}, {nt}] and {nt} noisy frames"),
        ));
    }
    let dev = clean.device();
    let layout = SlotLayout::teacher_forcing(t, n_cond);
    let latents = Tensor::cat(&[clean, noisy], 2)?;
    let cm: Vec<f32> = (0..b)
        .flat_map(|_| (0..t + nt).map(move |s| if s < n_cond { 1.0 } else { 0.0 }))
        .collect();
    let cond_mask = Tensor::from_vec(cm, (b, t + nt), dev)?;
    let sigma = Tensor::cat(
        &[
            &Tensor::zeros((b, t), candle_core::DType::F32, dev)?,
            sigmas,
        ],
        1,
    )?;
    Ok(TeacherForcingBatch {
        layout,
        latents,
        cond_mask,
        sigma,
        clean_targets: clean.narrow(2, n_cond, nt)?,
        noisy: noisy.clone(),
        noisy_sigma: sigmas.clone(),
        n_cond,
    })
}

/// Per-chunk solver of the streaming generator.
#[derive(Clone, Debug, PartialEq)]
pub enum ChunkSolver {
    /// Few-step student: predict `x0`, re-noise to the next sigma with fresh noise.
    FewStep(Vec<f64>),
    /// Probability-flow ODE (Euler) along a grid ending at 0: the causal teacher.
    Euler(Vec<f64>),
}

impl ChunkSolver {
    pub fn student() -> Self {
        Self::FewStep(student_sigmas())
    }

    /// Number of network passes per chunk, the final commit pass excluded.
    pub fn passes(&self) -> usize {
        match self {
            Self::FewStep(s) => s.len(),
            Self::Euler(s) => s.len().saturating_sub(1),
        }
    }
}

/// Observer of `(frame, sigma, x)` solver states.
pub type StateObserver<'a> = &'a mut dyn FnMut(usize, f64, &Tensor) -> Result<()>;

/// Callbacks and controls of a streaming generation.
pub struct StreamHooks<'a> {
    /// Commit the last generated chunk too (needed only to keep streaming afterwards).
    pub commit_last: bool,
    /// Noise for (frame, step) of shape `[B, C, 1, H, W]`.
    pub noise: &'a mut dyn FnMut(usize, usize) -> Result<Tensor>,
    /// Called before every network pass with the passes done so far.
    pub check: &'a mut dyn FnMut(usize) -> Result<()>,
    /// Observes `(frame, sigma, x)` at every solver state (ODE-pair recording).
    pub observe: Option<StateObserver<'a>>,
}

impl std::fmt::Debug for StreamHooks<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("StreamHooks")
    }
}

/// Run one slot through the model against the cache.
#[allow(clippy::too_many_arguments)]
pub fn cached_pass(
    model: &WorldModel,
    cache: &mut KvCache,
    latents: &Tensor,
    position: usize,
    sigma: f64,
    is_cond: bool,
    text: &TextInput,
    actions: Option<&ActionConditions>,
    commit: bool,
) -> Result<Tensor> {
    let b = latents.dim(0)?;
    let f = latents.dim(2)?;
    let dev = latents.device();
    let positions: Vec<usize> = (position..position + f).collect();
    let sig = Tensor::full(sigma as f32, (b, f), dev)?;
    let cm = Tensor::full(if is_cond { 1f32 } else { 0.0 }, (b, f), dev)?;
    let inp = DitInput {
        latents,
        cond_mask: &cm,
        sigma: &sig,
        positions: &positions,
        text,
        actions,
        routed_scale: 1.0,
    };
    if commit && f != 1 && !is_cond {
        return Err(input_err(
            "latents",
            "streaming commits one chunk (one latent frame) at a time",
        ));
    }
    Ok(model
        .forward(&inp, ModelAttention::Cached { cache, commit })?
        .velocity)
}

/// Prefill the cache with the clean conditioning frames `cond [B, C, n_cond, H, W]`, one
/// frame per commit (chunk = one latent frame).
pub fn prefill(
    model: &WorldModel,
    cache: &mut KvCache,
    cond: &Tensor,
    text: &TextInput,
    actions: Option<&ActionConditions>,
) -> Result<()> {
    for i in 0..cond.dim(2)? {
        let frame = cond.narrow(2, i, 1)?;
        cached_pass(model, cache, &frame, i, 0.0, true, text, actions, true)?;
    }
    Ok(())
}

/// Generate frames `cache.frames() .. total_frames` chunk by chunk. Returns the generated
/// latents `[B, C, total_frames - start, H, W]`.
pub fn generate_streaming(
    model: &WorldModel,
    cache: &mut KvCache,
    total_frames: usize,
    solver: &ChunkSolver,
    text: &TextInput,
    actions: Option<&ActionConditions>,
    hooks: StreamHooks<'_>,
) -> Result<Tensor> {
    let StreamHooks {
        commit_last,
        noise,
        check,
        mut observe,
    } = hooks;
    let start = cache.frames();
    if start == 0 {
        return Err(input_err(
            "kv_cache",
            "prefill the conditioning frame first",
        ));
    }
    let mut outputs = Vec::with_capacity(total_frames.saturating_sub(start));
    let mut passes = 0usize;
    for frame in start..total_frames {
        let mut x = noise(frame, 0)?;
        let x0 = match solver {
            ChunkSolver::FewStep(sigmas) => {
                let mut x0 = x.clone();
                for (i, &s) in sigmas.iter().enumerate() {
                    if let Some(obs) = observe.as_deref_mut() {
                        obs(frame, s, &x)?;
                    }
                    check(passes)?;
                    let v = cached_pass(model, cache, &x, frame, s, false, text, actions, false)?;
                    passes += 1;
                    x0 = (&x - v.affine(s, 0.0)?)?.detach();
                    if let Some(&next) = sigmas.get(i + 1) {
                        let eps = noise(frame, i + 1)?;
                        x = (x0.affine(1.0 - next, 0.0)? + eps.affine(next, 0.0)?)?;
                    }
                }
                x0
            }
            ChunkSolver::Euler(sigmas) => {
                for w in sigmas.windows(2) {
                    if let Some(obs) = observe.as_deref_mut() {
                        obs(frame, w[0], &x)?;
                    }
                    check(passes)?;
                    let v =
                        cached_pass(model, cache, &x, frame, w[0], false, text, actions, false)?;
                    passes += 1;
                    x = (x + v.affine(w[1] - w[0], 0.0)?)?.detach();
                }
                x
            }
        };
        if let Some(obs) = observe.as_deref_mut() {
            obs(frame, 0.0, &x0)?;
        }
        if frame + 1 < total_frames || commit_last {
            check(passes)?;
            cached_pass(model, cache, &x0, frame, 0.0, false, text, actions, true)?;
            passes += 1;
        }
        outputs.push(x0);
    }
    if outputs.is_empty() {
        return Err(input_err(
            "total_frames",
            format!("{total_frames} <= committed {start}"),
        ));
    }
    Ok(Tensor::cat(&outputs, 2)?)
}

/// Teacher ODE grid that passes through the student's sigmas: `substeps` Euler steps per
/// student interval, ending at 0 (used to record ODE pairs).
pub fn ode_grid_through(student: &[f64], substeps: usize) -> Vec<f64> {
    let mut knots = student.to_vec();
    knots.push(0.0);
    let mut grid = Vec::new();
    for w in knots.windows(2) {
        for j in 0..substeps.max(1) {
            grid.push(w[0] + (w[1] - w[0]) * j as f64 / substeps.max(1) as f64);
        }
    }
    grid.push(0.0);
    grid
}
