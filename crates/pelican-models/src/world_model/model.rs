//! The Pelican-Sim Video DiT (report Sec. 3.3, Fig. 2): Cosmos-Predict 2.5 blocks with sparse
//! MoE, the action-value FiLM in odd blocks and Context-Block residuals after even blocks.
//!
//! One forward serves every mode: bidirectional flow matching (no mask), the causal teacher's
//! teacher-forcing layout (`[clean; noisy]` slots with a block-causal mask), and the streaming
//! student (one chunk per pass against the KV cache). A pass is a list of *frame slots*; each
//! slot has a latent frame, a condition-mask flag, its own sigma and an absolute frame
//! position, which indexes RoPE, the action-value token and the action-video latent.

use candle_core::{DType, Tensor};

use super::action::{ActionEncoder, ActionFilm};
use super::block::{AdaLnModulation, AttnMode, BlockInputs, DitBlock, FeedForward};
use super::config::{DitConfig, TextSource};
use super::context::ContextBranch;
use super::embed::{PatchEmbed, TimestepEmbedder, unpatchify};
use super::error::{Result, input_err};
use super::kv_cache::KvCache;
use super::moe::{Ffn, LayerRoutingStats, Moe};
use super::params::{Init, Params};
use super::rope3d::Rope3d;
use crate::ops::{Linear, gelu, layer_norm_no_affine};

/// The text condition of a batch.
#[derive(Clone, Debug)]
pub enum TextInput {
    /// One task id per batch element (task-token table).
    Tasks(Vec<u32>),
    /// Precomputed text-encoder embeddings `[B, L, input_dim]`.
    Embeddings(Tensor),
}

/// Action conditions of whole clips (all latent frames), indexed per slot by position.
#[derive(Clone, Debug)]
pub struct ActionConditions {
    /// Unified action values `[B, T + 1, action_dim]`.
    pub values: Option<Tensor>,
    /// Action-video latents `[B, C_z, T_lat, H, W]` from the same tokenizer.
    pub video_latents: Option<Tensor>,
}

/// How the pass's self-attention layers see other slots.
#[derive(Debug)]
pub enum ModelAttention<'a> {
    /// Every layer attends over this pass's slots, with an optional additive `[L, L]` mask.
    Full(Option<&'a Tensor>),
    /// Every layer attends over its cached chunks plus this pass; `commit` stores this pass.
    Cached {
        cache: &'a mut KvCache,
        commit: bool,
    },
}

/// One forward pass.
#[derive(Clone, Copy, Debug)]
pub struct DitInput<'a> {
    /// Slot latents `[B, C_z, F, H, W]` (noisy targets, clean conditioning frames).
    pub latents: &'a Tensor,
    /// `[B, F]`, 1 on conditioning slots.
    pub cond_mask: &'a Tensor,
    /// `[B, F]` flow time of every slot.
    pub sigma: &'a Tensor,
    /// Absolute latent-frame index of every slot (length F).
    pub positions: &'a [usize],
    pub text: &'a TextInput,
    pub actions: Option<&'a ActionConditions>,
    /// `s_r`, the routed-branch multiplier (1 at inference).
    pub routed_scale: f64,
}

#[derive(Clone, Debug)]
pub struct DitOutput {
    /// Predicted velocity `[B, C_z, F, H, W]`.
    pub velocity: Tensor,
    /// Routing statistics of every MoE layer (main blocks, in order).
    pub routing: Vec<LayerRoutingStats>,
}

#[derive(Clone, Debug)]
enum TextConditioner {
    Table(Tensor),
    External(Linear),
}

#[derive(Clone, Debug)]
struct FinalLayer {
    modulation: AdaLnModulation,
    linear: Linear,
}

#[derive(Clone, Debug)]
pub struct WorldModel {
    cfg: DitConfig,
    params: Params,
    x_embedder: PatchEmbed,
    t_embedder: TimestepEmbedder,
    text: TextConditioner,
    action: Option<ActionEncoder>,
    context: Option<ContextBranch>,
    blocks: Vec<DitBlock>,
    final_layer: FinalLayer,
    rope: Rope3d,
}

impl WorldModel {
    /// Build (or, when `params` already holds them, bind) every parameter of `cfg`.
    pub fn new(cfg: &DitConfig, params: &Params) -> Result<Self> {
        cfg.validate()?;
        let d = cfg.model_channels;
        let p = params;
        let blocks = (0..cfg.num_blocks)
            .map(|i| {
                let q = p.pp(format!("blocks.{i}"));
                let ffn = match &cfg.moe {
                    Some(m) => FeedForward::Moe(Moe::new(&q.pp("moe"), d, m)?),
                    None => FeedForward::Dense(Ffn::new(&q.pp("mlp"), d, cfg.mlp_hidden)?),
                };
                let film = match (&cfg.action, i % 2 == 1) {
                    (Some(a), true) => {
                        Some(ActionFilm::new(&q.pp("action_film"), d, a.adapter_hidden)?)
                    }
                    _ => None,
                };
                DitBlock::new(&q, cfg, ffn, film)
            })
            .collect::<Result<Vec<_>>>()?;
        let text = match &cfg.text {
            TextSource::TaskTable {
                num_tasks,
                tokens_per_task,
            } => TextConditioner::Table(p.get(
                "task_tokens",
                &[*num_tasks, *tokens_per_task, cfg.crossattn_dim],
                Init::TruncNormal(1.0),
            )?),
            TextSource::External { input_dim } => TextConditioner::External(p.linear(
                "crossattn_proj",
                *input_dim,
                cfg.crossattn_dim,
                true,
                Init::TruncNormalFanIn,
            )?),
        };
        let action = match &cfg.action {
            Some(a) => Some(ActionEncoder::new(&p.pp("action_encoder"), d, a)?),
            None => None,
        };
        let context = match &cfg.context {
            Some(c) => Some(ContextBranch::new(
                &p.pp("context"),
                cfg,
                c.num_blocks,
                c.ffn_hidden,
            )?),
            None => None,
        };
        let out = cfg.patch_spatial * cfg.patch_spatial * cfg.latent_channels;
        let final_layer = FinalLayer {
            modulation: AdaLnModulation::new(
                &p.pp("final_layer.adaln_modulation"),
                d,
                cfg.adaln_lora_dim,
                2,
            )?,
            linear: p.linear("final_layer.linear", d, out, false, Init::TruncNormalFanIn)?,
        };
        Ok(Self {
            cfg: cfg.clone(),
            params: params.clone(),
            x_embedder: PatchEmbed::new(
                &p.pp("x_embedder"),
                cfg.in_channels(),
                cfg.patch_spatial,
                d,
            )?,
            t_embedder: TimestepEmbedder::new(&p.pp("t_embedder"), d, cfg.timestep_scale)?,
            text,
            action,
            context,
            blocks,
            final_layer,
            rope: Rope3d::new(cfg.head_dim(), cfg.rope_extrapolation),
        })
    }

    pub fn config(&self) -> &DitConfig {
        &self.cfg
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Attention layers that keep a KV cache: main blocks, then Context Blocks.
    pub fn num_attention_layers(&self) -> usize {
        self.blocks.len() + self.context.as_ref().map_or(0, |c| c.num_blocks())
    }

    pub fn moe_layers(&self) -> impl Iterator<Item = &Moe> {
        self.blocks.iter().filter_map(|b| match b.ffn() {
            FeedForward::Moe(m) => Some(m),
            FeedForward::Dense(_) => None,
        })
    }

    fn text_context(&self, text: &TextInput, b: usize) -> Result<Tensor> {
        match (&self.text, text) {
            (TextConditioner::Table(table), TextInput::Tasks(ids)) => {
                if ids.len() != b {
                    return Err(input_err(
                        "text",
                        format!("{} task ids for batch {b}", ids.len()),
                    ));
                }
                let n = table.dim(0)?;
                if let Some(bad) = ids.iter().find(|&&i| i as usize >= n) {
                    return Err(input_err("text", format!("task id {bad} >= num_tasks {n}")));
                }
                let idx = Tensor::new(ids.as_slice(), table.device())?;
                Ok(table.index_select(&idx, 0)?)
            }
            (TextConditioner::External(proj), TextInput::Embeddings(e)) => {
                if e.dim(0)? != b {
                    return Err(input_err("text", "embedding batch differs from latents"));
                }
                Ok(gelu(&proj.forward(e)?)?)
            }
            (TextConditioner::Table(_), TextInput::Embeddings(_)) => Err(input_err(
                "text",
                "model uses a task-token table: pass task ids",
            )),
            (TextConditioner::External(_), TextInput::Tasks(_)) => Err(input_err(
                "text",
                "model uses text embeddings: pass embeddings",
            )),
        }
    }

    /// Slot input: latents + condition-mask channel (+ zero padding-mask channel).
    fn slot_input(&self, latents: &Tensor, cond_mask: &Tensor) -> Result<Tensor> {
        let (b, _, f, h, w) = latents.dims5()?;
        let m = cond_mask
            .reshape((b, 1, f, 1, 1))?
            .broadcast_as((b, 1, f, h, w))?;
        let mut parts = vec![latents.clone(), m.to_dtype(latents.dtype())?];
        if self.cfg.concat_padding_mask {
            parts.push(Tensor::zeros(
                (b, 1, f, h, w),
                latents.dtype(),
                latents.device(),
            )?);
        }
        Ok(Tensor::cat(&parts, 1)?)
    }

    fn validate(&self, inp: &DitInput<'_>) -> Result<(usize, usize, usize, usize)> {
        let (b, c, f, h, w) = inp
            .latents
            .dims5()
            .map_err(|_| input_err("latents", "must be [B, C, F, H, W]"))?;
        if c != self.cfg.latent_channels {
            return Err(input_err(
                "latents",
                format!("{c} channels, model expects {}", self.cfg.latent_channels),
            ));
        }
        let p = self.cfg.patch_spatial;
        if h % p != 0 || w % p != 0 || h == 0 || w == 0 {
            return Err(input_err(
                "latents",
                format!("spatial size {h}x{w} not divisible by patch {p}"),
            ));
        }
        for (name, t) in [("cond_mask", inp.cond_mask), ("sigma", inp.sigma)] {
            if t.dims() != [b, f] {
                return Err(input_err(
                    name,
                    format!("shape {:?}, expected [{b}, {f}]", t.dims()),
                ));
            }
        }
        if inp.positions.len() != f {
            return Err(input_err(
                "positions",
                format!("{} positions for {f} slots", inp.positions.len()),
            ));
        }
        Ok((b, f, h, w))
    }

    /// The model forward pass.
    pub fn forward(&self, inp: &DitInput<'_>, attn: ModelAttention<'_>) -> Result<DitOutput> {
        let (b, f, h, w) = self.validate(inp)?;
        let dev = inp.latents.device();
        let p = self.cfg.patch_spatial;
        let (hs, ws) = (h / p, w / p);
        let n = hs * ws;
        let x_emb = self
            .x_embedder
            .forward(&self.slot_input(inp.latents, inp.cond_mask)?)?;
        let (t_emb, lora) = self.t_embedder.forward(&inp.sigma.to_dtype(DType::F32)?)?;
        let text = self.text_context(inp.text, b)?;
        let pos_idx = Tensor::new(
            inp.positions
                .iter()
                .map(|&x| x as u32)
                .collect::<Vec<_>>()
                .as_slice(),
            dev,
        )?;
        let max_pos = inp.positions.iter().copied().max().unwrap_or(0);

        let action_emb = match (
            self.action.as_ref(),
            inp.actions.and_then(|a| a.values.as_ref()),
        ) {
            (Some(enc), Some(values)) => {
                if values.dim(0)? != b {
                    return Err(input_err("actions.values", "batch differs from latents"));
                }
                let e = enc.forward(values)?;
                if max_pos >= e.dim(1)? {
                    return Err(input_err(
                        "actions.values",
                        format!(
                            "{} action tokens, slot position {max_pos} needs more",
                            e.dim(1)?
                        ),
                    ));
                }
                Some(e.contiguous()?.index_select(&pos_idx, 1)?)
            }
            _ => None,
        };
        let (cos, sin) = self.rope.tables(inp.positions, hs, ws, dev)?;
        let binp = BlockInputs {
            t_emb: &t_emb,
            lora: &lora,
            frames: f,
            tokens_per_frame: n,
            cos: &cos,
            sin: &sin,
            text: &text,
            action: action_emb.as_ref(),
            routed_scale: inp.routed_scale,
        };
        let nb = self.blocks.len();
        let (mask, mut cache, commit) = match attn {
            ModelAttention::Full(m) => (m, None, false),
            ModelAttention::Cached { cache, commit } => {
                if cache.layers.len() != self.num_attention_layers() {
                    return Err(input_err("kv_cache", "cache was built for another model"));
                }
                (None, Some(cache), commit)
            }
        };
        let window = cache.as_ref().and_then(|c| c.window);

        let hints = match (
            self.context.as_ref(),
            inp.actions.and_then(|a| a.video_latents.as_ref()),
        ) {
            (Some(ctx), Some(video)) => {
                let (vb, vc, vt, vh, vw) = video.dims5()?;
                if vb != b || vc != self.cfg.latent_channels || vh != h || vw != w || max_pos >= vt
                {
                    return Err(input_err(
                        "actions.video_latents",
                        format!(
                            "shape {:?} does not match latents [{b}, {}, >{max_pos}, {h}, {w}]",
                            video.dims(),
                            self.cfg.latent_channels
                        ),
                    ));
                }
                let control = self.slot_input(
                    &video.contiguous()?.index_select(&pos_idx, 2)?,
                    inp.cond_mask,
                )?;
                let modes: Vec<AttnMode<'_>> = match cache.as_deref_mut() {
                    Some(c) => c.layers[nb..]
                        .iter_mut()
                        .map(|l| AttnMode::Cached {
                            cache: l,
                            commit,
                            window,
                        })
                        .collect(),
                    None => (0..ctx.num_blocks())
                        .map(|_| AttnMode::Full(mask))
                        .collect(),
                };
                ctx.hints(&control, &x_emb, &binp, modes)?
            }
            _ => Vec::new(),
        };

        let mut x = x_emb;
        let mut routing = Vec::new();
        for (i, block) in self.blocks.iter().enumerate() {
            let mode = match cache.as_deref_mut() {
                Some(c) => AttnMode::Cached {
                    cache: &mut c.layers[i],
                    commit,
                    window,
                },
                None => AttnMode::Full(mask),
            };
            let (y, stats) = block.forward(&x, &binp, mode)?;
            x = y;
            if let Some(s) = stats {
                routing.push(s);
            }
            if i % 2 == 0
                && let Some(hint) = hints.get(i / 2)
            {
                x = (x + hint)?;
            }
        }
        let m = self.final_layer.modulation.forward(&t_emb, &lora)?;
        let xf = layer_norm_no_affine(&x, 1e-6)?.reshape((b, f, n, self.cfg.model_channels))?;
        let xf = xf.broadcast_mul(&(&m[1] + 1.0)?)?.broadcast_add(&m[0])?;
        let y = self.final_layer.linear.forward(&xf)?;
        let velocity = unpatchify(&y, f, hs, ws, p, self.cfg.latent_channels)?;
        Ok(DitOutput { velocity, routing })
    }

    /// `lambda / L_M * sum_l N_r sum_i f_i P_i` (eq:moe_balance); zero without MoE.
    pub fn moe_balance_loss(&self, routing: &[LayerRoutingStats]) -> Result<Option<Tensor>> {
        let Some(moe) = &self.cfg.moe else {
            return Ok(None);
        };
        if routing.is_empty() {
            return Ok(None);
        }
        let terms: Vec<Tensor> = routing.iter().map(|s| s.balance_term.clone()).collect();
        let sum = Tensor::stack(&terms, 0)?.sum_all()?;
        Ok(Some(
            sum.affine(moe.aux_loss_weight / routing.len() as f64, 0.0)?,
        ))
    }

    /// Sign update of every layer's selection bias from one step's token counts.
    pub fn update_selection_biases(&self, routing: &[LayerRoutingStats]) -> Result<()> {
        for (moe, stats) in self.moe_layers().zip(routing) {
            moe.update_bias(&stats.counts)?;
        }
        Ok(())
    }

    /// Initialise every Context Block from main block `2k` (report: "initialized from the
    /// corresponding pretrained Video DiT blocks"); the dense FFN is taken from the block's
    /// dense FFN or its first shared expert. Projections `before_proj`/`after_proj` keep their
    /// zero initialisation, so the model's output is unchanged.
    pub fn init_context_from_main(&self) -> Result<usize> {
        let Some(ctx) = &self.context else {
            return Ok(0);
        };
        let data = self
            .params
            .varmap()
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("poisoned varmap".into()))?;
        let mut copied = 0;
        for k in 0..ctx.num_blocks() {
            let src = format!("blocks.{}.", 2 * k);
            let dst = format!("context.blocks.{k}.");
            for (name, var) in data.iter() {
                let Some(rest) = name.strip_prefix(&dst) else {
                    continue;
                };
                let src_name = match rest.strip_prefix("mlp.") {
                    Some(ffn) if data.contains_key(&format!("{src}mlp.{ffn}")) => {
                        format!("{src}mlp.{ffn}")
                    }
                    Some(ffn) => format!("{src}moe.shared.0.{ffn}"),
                    None => format!("{src}{rest}"),
                };
                if let Some(s) = data.get(&src_name)
                    && s.dims() == var.dims()
                {
                    var.set(s.as_tensor())?;
                    copied += 1;
                }
            }
        }
        Ok(copied)
    }
}
