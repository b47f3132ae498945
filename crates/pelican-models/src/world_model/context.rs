//! Action-video pathway (report Sec. 3.3, eq:action_video_encoding, eq:action_video_injection),
//! VACE / Cosmos-Transfer style (notes Sec. 5).
//!
//! The action-video latents `Z_act` (plus condition and padding masks) get their own patch
//! embedding; `c = before_proj(c) + x_embedded` with `before_proj` zero-initialised; Context
//! Block `k` is a DiT block with a dense FFN, run with the same timestep and text context, and
//! emits `R_k = after_proj_k(c)` (zero-initialised), added after main block `2k`.

use candle_core::Tensor;

use super::block::{AttnMode, BlockInputs, DitBlock, FeedForward};
use super::config::DitConfig;
use super::embed::PatchEmbed;
use super::error::Result;
use super::moe::Ffn;
use super::params::{Init, Params};
use crate::ops::Linear;

#[derive(Clone, Debug)]
pub struct ContextBranch {
    embed: PatchEmbed,
    before_proj: Linear,
    blocks: Vec<DitBlock>,
    after_proj: Vec<Linear>,
}

impl ContextBranch {
    pub fn new(p: &Params, cfg: &DitConfig, num_blocks: usize, ffn_hidden: usize) -> Result<Self> {
        let d = cfg.model_channels;
        let blocks = (0..num_blocks)
            .map(|k| {
                let q = p.pp(format!("blocks.{k}"));
                let ffn = FeedForward::Dense(Ffn::new(&q.pp("mlp"), d, ffn_hidden)?);
                DitBlock::new(&q, cfg, ffn, None)
            })
            .collect::<Result<Vec<_>>>()?;
        let after_proj = (0..num_blocks)
            .map(|k| p.linear(&format!("after_proj.{k}"), d, d, true, Init::Zeros))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            embed: PatchEmbed::new(
                &p.pp("control_embedder"),
                cfg.in_channels(),
                cfg.patch_spatial,
                d,
            )?,
            before_proj: p.linear("before_proj", d, d, true, Init::Zeros)?,
            blocks,
            after_proj,
        })
    }

    pub fn num_blocks(&self) -> usize {
        self.blocks.len()
    }

    /// Hints `R_k [B, L, D]` from the control input `[B, C_in, F, H, W]` and the embedded
    /// main-stream input `x [B, L, D]`. `modes[k]` is Context Block `k`'s attention mode.
    pub fn hints(
        &self,
        control: &Tensor,
        x_embedded: &Tensor,
        inp: &BlockInputs<'_>,
        modes: Vec<AttnMode<'_>>,
    ) -> Result<Vec<Tensor>> {
        let mut c = (self.before_proj.forward(&self.embed.forward(control)?)? + x_embedded)?;
        let mut hints = Vec::with_capacity(self.blocks.len());
        for ((block, proj), mode) in self.blocks.iter().zip(&self.after_proj).zip(modes) {
            c = block.forward(&c, inp, mode)?.0;
            hints.push(proj.forward(&c)?);
        }
        Ok(hints)
    }
}
