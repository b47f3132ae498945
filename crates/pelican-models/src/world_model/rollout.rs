//! Batched multi-candidate rollouts for the engine (report Sec. 3.4, Sec. 4.7 Best-of-N).
//!
//! Given the first-frame latent (encoded once), `M` candidates' action inputs and a seed,
//! generate the `M` rollouts in sub-batches of at most `max_batch`. With the causal student the
//! conditioning frame is prefilled once and its cache shared by every candidate whenever their
//! frame-0 conditions agree (they do when they start from the same robot state). Candidate
//! `m`'s noise comes from its own stream seeded by `(seed, m)`, so a rollout does not depend
//! on batching. Cancellation and the deadline are checked before every network pass; each
//! candidate is handed to the callback as soon as its sub-batch finishes.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use candle_core::Tensor;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::causal::{ChunkSolver, StreamHooks, generate_streaming, prefill};
use super::error::{Result, WorldModelError, input_err};
use super::flow::{randn, sample_bidirectional};
use super::kv_cache::{KvCache, Window};
use super::model::{ActionConditions, TextInput, WorldModel};
use crate::tokenizer::VideoTokenizer;

/// One candidate's action inputs.
#[derive(Clone, Debug)]
pub struct CandidateActions {
    /// Unified action values `[T + 1, action_dim]` (frame 0 = current state).
    pub values: Option<Tensor>,
    /// Action-video latents `[C_z, T_lat, H, W]` from the same tokenizer.
    pub video_latents: Option<Tensor>,
}

/// Which sampler generates the rollouts.
#[derive(Clone, Debug, PartialEq)]
pub enum RolloutMode {
    /// The causal student (default: 4-step schedule) with a KV cache.
    Causal {
        solver: ChunkSolver,
        window: Option<Window>,
    },
    /// The bidirectional model with the Euler sampler.
    Bidirectional { steps: usize, shift: f64 },
}

impl Default for RolloutMode {
    fn default() -> Self {
        Self::Causal {
            solver: ChunkSolver::student(),
            window: None,
        }
    }
}

#[derive(Clone, Debug)]
pub struct RolloutRequest<'a> {
    /// `[C_z, 1, H, W]`, the encoded first frame.
    pub first_latent: &'a Tensor,
    pub candidates: &'a [CandidateActions],
    /// Text condition for one sample (`Tasks(vec![id])` or `Embeddings [1, L, D]`).
    pub text: &'a TextInput,
    /// Total latent frames including the first.
    pub latent_frames: usize,
    pub seed: u64,
}

#[derive(Clone, Debug)]
pub struct RolloutOptions {
    pub mode: RolloutMode,
    pub max_batch: usize,
    pub deadline: Option<Instant>,
    pub cancel: Option<Arc<AtomicBool>>,
    /// Decode frames with the tokenizer passed to [`rollout`].
    pub decode: bool,
}

impl Default for RolloutOptions {
    fn default() -> Self {
        Self {
            mode: RolloutMode::default(),
            max_batch: 10,
            deadline: None,
            cancel: None,
            decode: false,
        }
    }
}

/// A finished candidate.
#[derive(Clone, Debug)]
pub struct CandidateRollout {
    pub index: usize,
    /// `[C_z, T_lat, H, W]`, the first frame included.
    pub latents: Tensor,
    /// Decoded video `[3, 1 + 4 (T_lat - 1), 8 H, 8 W]` when requested.
    pub frames: Option<Tensor>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RolloutStats {
    pub sub_batches: usize,
    /// Network passes over all sub-batches (each pass runs a whole sub-batch).
    pub network_passes: usize,
    /// Whether the first-frame prefill was computed once and shared.
    pub shared_prefill: bool,
}

fn text_for_batch(text: &TextInput, n: usize) -> Result<TextInput> {
    Ok(match text {
        TextInput::Tasks(ids) if ids.len() == 1 => TextInput::Tasks(vec![ids[0]; n]),
        TextInput::Tasks(ids) => {
            return Err(input_err(
                "text",
                format!("{} task ids; give one", ids.len()),
            ));
        }
        TextInput::Embeddings(e) => {
            let dims = e.dims();
            if dims.len() != 3 || dims[0] != 1 {
                return Err(input_err("text", "embeddings must be [1, L, D]"));
            }
            TextInput::Embeddings(e.broadcast_as((n, dims[1], dims[2]))?.contiguous()?)
        }
    })
}

fn stack_opt(items: Vec<Option<Tensor>>, field: &'static str) -> Result<Option<Tensor>> {
    let present = items.iter().filter(|x| x.is_some()).count();
    if present == 0 {
        return Ok(None);
    }
    if present != items.len() {
        return Err(input_err(field, "given for some candidates but not all"));
    }
    let ts: Vec<Tensor> = items.into_iter().flatten().collect();
    Ok(Some(Tensor::stack(&ts, 0).map_err(|e| {
        input_err(field, format!("candidates differ in shape: {e}"))
    })?))
}

/// Whether every candidate has the same frame-0 conditions (state `a_0` and action-video
/// latent frame 0), so that one prefill of the first frame serves them all.
fn frame0_equal(cands: &[CandidateActions]) -> Result<bool> {
    let same = |a: &Option<Tensor>, b: &Option<Tensor>, dim: usize| -> Result<bool> {
        Ok(match (a, b) {
            (Some(a), Some(b)) => {
                let d = (a.narrow(dim, 0, 1)? - b.narrow(dim, 0, 1)?)?;
                d.abs()?.sum_all()?.to_scalar::<f32>()? == 0.0
            }
            (None, None) => true,
            _ => false,
        })
    };
    let first = &cands[0];
    for c in &cands[1..] {
        if !same(&first.values, &c.values, 0)? || !same(&first.video_latents, &c.video_latents, 1)?
        {
            return Ok(false);
        }
    }
    Ok(true)
}

fn candidate_rng(seed: u64, index: usize) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ (index as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// `(C_z, H, W)` of an encoded first frame `[C_z, 1, H, W]` that fits `model`.
fn check_first_latent(model: &WorldModel, first_latent: &Tensor) -> Result<(usize, usize, usize)> {
    let (c, one, h, w) = first_latent
        .dims4()
        .map_err(|_| input_err("first_latent", "expected [C_z, 1, H, W]"))?;
    if one != 1 || c != model.config().latent_channels {
        return Err(input_err(
            "first_latent",
            format!(
                "shape {:?}, expected [{}, 1, H, W]",
                first_latent.dims(),
                model.config().latent_channels
            ),
        ));
    }
    Ok((c, h, w))
}

/// Generate every candidate's rollout; `on_done` receives each as its sub-batch finishes.
pub fn rollout(
    model: &WorldModel,
    tokenizer: Option<&dyn VideoTokenizer>,
    req: &RolloutRequest<'_>,
    opts: &RolloutOptions,
    on_done: &mut dyn FnMut(CandidateRollout) -> Result<()>,
) -> Result<RolloutStats> {
    let (c, h, w) = check_first_latent(model, req.first_latent)?;
    if req.candidates.is_empty() {
        return Err(input_err(
            "candidates",
            "at least one candidate is required",
        ));
    }
    if req.latent_frames < 2 {
        return Err(input_err(
            "latent_frames",
            format!("{} must be >= 2", req.latent_frames),
        ));
    }
    if opts.max_batch == 0 {
        return Err(input_err("max_batch", "must be >= 1"));
    }
    if opts.decode && tokenizer.is_none() {
        return Err(input_err("decode", "decoding needs a tokenizer"));
    }
    let dev = req.first_latent.device();
    let mut stats = RolloutStats::default();
    let mut passes_total = 0usize;
    let check = |done: usize| -> Result<()> {
        if opts
            .cancel
            .as_ref()
            .is_some_and(|c| c.load(Ordering::Relaxed))
        {
            return Err(WorldModelError::Cancelled { steps_done: done });
        }
        if opts.deadline.is_some_and(|d| Instant::now() >= d) {
            return Err(WorldModelError::DeadlineExceeded { steps_done: done });
        }
        Ok(())
    };
    let first = req.first_latent.unsqueeze(0)?;
    let share = matches!(opts.mode, RolloutMode::Causal { .. }) && frame0_equal(req.candidates)?;
    let mut shared_cache: Option<KvCache> = None;
    for (batch_idx, chunk) in req.candidates.chunks(opts.max_batch).enumerate() {
        let offset = batch_idx * opts.max_batch;
        let n = chunk.len();
        let text = text_for_batch(req.text, n)?;
        let actions = ActionConditions {
            values: stack_opt(chunk.iter().map(|c| c.values.clone()).collect(), "values")?,
            video_latents: stack_opt(
                chunk.iter().map(|c| c.video_latents.clone()).collect(),
                "video_latents",
            )?,
        };
        let mut rngs: Vec<ChaCha8Rng> = (0..n)
            .map(|i| candidate_rng(req.seed, offset + i))
            .collect();
        let mut noise = |_: usize, _: usize| -> Result<Tensor> {
            let per: Vec<Tensor> = rngs
                .iter_mut()
                .map(|r| randn(r, &[c, 1, h, w], dev))
                .collect::<Result<_>>()?;
            Ok(Tensor::stack(&per, 0)?)
        };
        let base = passes_total;
        let latents = match &opts.mode {
            RolloutMode::Causal { solver, window } => {
                let mut cache = match (&shared_cache, share) {
                    (Some(c0), true) => c0.repeat_batch(n)?,
                    _ => {
                        let mut c0 = KvCache::new(model.num_attention_layers(), *window);
                        if share {
                            let a0 = ActionConditions {
                                values: actions
                                    .values
                                    .as_ref()
                                    .map(|v| v.narrow(0, 0, 1))
                                    .transpose()?,
                                video_latents: actions
                                    .video_latents
                                    .as_ref()
                                    .map(|v| v.narrow(0, 0, 1))
                                    .transpose()?,
                            };
                            check(base)?;
                            prefill(
                                model,
                                &mut c0,
                                &first,
                                &text_for_batch(req.text, 1)?,
                                Some(&a0),
                            )?;
                            passes_total += 1;
                            let rep = c0.repeat_batch(n)?;
                            shared_cache = Some(c0);
                            stats.shared_prefill = true;
                            rep
                        } else {
                            let firsts = first.broadcast_as((n, c, 1, h, w))?.contiguous()?;
                            check(base)?;
                            prefill(model, &mut c0, &firsts, &text, Some(&actions))?;
                            passes_total += 1;
                            c0
                        }
                    }
                };
                let base = passes_total;
                let mut counted = 0usize;
                let mut chk = |d: usize| {
                    counted = d;
                    check(base + d)
                };
                let generated = generate_streaming(
                    model,
                    &mut cache,
                    req.latent_frames,
                    solver,
                    &text,
                    Some(&actions),
                    StreamHooks {
                        commit_last: false,
                        noise: &mut noise,
                        check: &mut chk,
                        observe: None,
                    },
                )?;
                passes_total += counted + 1;
                Tensor::cat(
                    &[
                        &first.broadcast_as((n, c, 1, h, w))?.contiguous()?,
                        &generated,
                    ],
                    2,
                )?
            }
            RolloutMode::Bidirectional { steps, shift } => {
                let per: Vec<Tensor> = rngs
                    .iter_mut()
                    .map(|r| randn(r, &[c, req.latent_frames - 1, h, w], dev))
                    .collect::<Result<_>>()?;
                let eps = Tensor::stack(&per, 0)?;
                let firsts = first.broadcast_as((n, c, 1, h, w))?.contiguous()?;
                let out = sample_bidirectional(
                    model,
                    &firsts,
                    &eps,
                    &text,
                    Some(&actions),
                    *steps,
                    *shift,
                    |i| check(base + i),
                )?;
                passes_total += steps;
                out
            }
        };
        stats.sub_batches += 1;
        for i in 0..n {
            let lat = latents.narrow(0, i, 1)?;
            let frames = match (opts.decode, tokenizer) {
                (true, Some(tok)) => Some(tok.decode(&lat)?.squeeze(0)?),
                _ => None,
            };
            on_done(CandidateRollout {
                index: offset + i,
                latents: lat.squeeze(0)?,
                frames,
            })?;
        }
    }
    stats.network_passes = passes_total;
    Ok(stats)
}

/// One causal rollout kept between chunks (imagination sessions, report Sec. 4.8;
/// docs/ARCHITECTURE.md, "Imagination sessions"): the KV cache of every latent frame committed
/// so far, the candidate's noise stream and the latents so far. Extending it chunk by chunk
/// runs exactly the passes one [`rollout`] of the whole action sequence runs for a single
/// candidate (the conditioning frame's prefill, then each new frame's solver steps and its
/// commit), so a chunk costs only its new frames and the frames equal that rollout's.
pub struct CausalSession {
    cache: KvCache,
    rng: ChaCha8Rng,
    solver: ChunkSolver,
    /// `[1, C_z, T, H, W]`, the first frame included.
    latents: Tensor,
}

impl std::fmt::Debug for CausalSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CausalSession")
            .field("frames", &self.cache.frames())
            .field("latents", &self.latents.dims())
            .finish_non_exhaustive()
    }
}

impl CausalSession {
    /// A session from the encoded first frame `[C_z, 1, H, W]`; its noise is candidate 0's
    /// stream of `seed` (as in a one-candidate [`rollout`]).
    pub fn new(
        model: &WorldModel,
        first_latent: &Tensor,
        seed: u64,
        solver: ChunkSolver,
        window: Option<Window>,
    ) -> Result<Self> {
        check_first_latent(model, first_latent)?;
        Ok(Self {
            cache: KvCache::new(model.num_attention_layers(), window),
            rng: candidate_rng(seed, 0),
            solver,
            latents: first_latent.unsqueeze(0)?,
        })
    }

    /// Latent frames so far, the first included.
    pub fn frames(&self) -> usize {
        self.latents.dims()[2]
    }

    /// Every latent so far, `[1, C_z, T, H, W]`.
    pub fn latents(&self) -> &Tensor {
        &self.latents
    }

    /// Extends the rollout to `total_frames` latent frames under `actions` (batch 1, covering
    /// every frame from 0 to `total_frames - 1`: the actions of all chunks so far) and returns
    /// the new latents `[1, C_z, total_frames - frames(), H, W]`. Cancellation and the
    /// deadline are checked before every network pass; after an error the session cannot go
    /// on (its cache may hold part of a frame).
    pub fn extend(
        &mut self,
        model: &WorldModel,
        text: &TextInput,
        actions: &ActionConditions,
        total_frames: usize,
        deadline: Option<Instant>,
        cancel: Option<&AtomicBool>,
    ) -> Result<Tensor> {
        if total_frames <= self.frames() {
            return Err(input_err(
                "total_frames",
                format!("{total_frames} <= the {} frames so far", self.frames()),
            ));
        }
        let check = |done: usize| -> Result<()> {
            if cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                return Err(WorldModelError::Cancelled { steps_done: done });
            }
            if deadline.is_some_and(|d| Instant::now() >= d) {
                return Err(WorldModelError::DeadlineExceeded { steps_done: done });
            }
            Ok(())
        };
        let first = self.latents.narrow(2, 0, 1)?;
        if self.cache.frames() == 0 {
            check(0)?;
            prefill(model, &mut self.cache, &first, text, Some(actions))?;
        }
        let (_, c, _, h, w) = first.dims5()?;
        let dev = first.device().clone();
        let rng = &mut self.rng;
        let mut noise = |_: usize, _: usize| -> Result<Tensor> {
            Ok(randn(rng, &[c, 1, h, w], &dev)?.unsqueeze(0)?)
        };
        let mut chk = |d: usize| check(d);
        let generated = generate_streaming(
            model,
            &mut self.cache,
            total_frames,
            &self.solver,
            text,
            Some(actions),
            StreamHooks {
                commit_last: true,
                noise: &mut noise,
                check: &mut chk,
                observe: None,
            },
        )?;
        self.latents = Tensor::cat(&[&self.latents, &generated], 2)?;
        Ok(generated)
    }
}
