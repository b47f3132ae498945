//! The network of the pixel-space world model: a FiLM-conditioned convolutional U-Net on
//! channel-last images (`[B, H, W, C]`), with 3x3 convolutions as im2col + GEMM, LayerNorm over
//! channels, exact-erf GELU, space-to-depth downsampling and depth-to-space upsampling. Every
//! op has a backward pass, so the same code trains (pelican-train) and serves.

use candle_core::{D, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use super::config::PixelConfig;
use super::im2col::im2col_3x3;
use crate::ops::channel::{bias_add, film};
use crate::ops::fused::{gelu, layer_norm_no_affine};

const LN_EPS: f64 = 1e-5;

/// Kaiming-normal initialisation for a layer with `fan_in` inputs.
fn kaiming(fan_in: usize) -> Init {
    Init::Randn {
        mean: 0.0,
        stdev: (2.0 / fan_in as f64).sqrt(),
    }
}

/// `y = x W + b` over the last dimension, `W [in, out]`.
#[derive(Debug, Clone)]
struct Dense {
    w: Tensor,
    b: Tensor,
}

impl Dense {
    fn new(vb: VarBuilder, fan_in: usize, out: usize, init: Init) -> Result<Self> {
        Ok(Self {
            w: vb.get_with_hints((fan_in, out), "weight", init)?,
            b: vb.get_with_hints(out, "bias", Init::Const(0.0))?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let fan_in = self.w.dim(0)?;
        let rows = x.elem_count() / fan_in;
        let y = bias_add(&x.reshape((rows, fan_in))?.matmul(&self.w)?, &self.b)?;
        let mut out = dims;
        let last = out.len() - 1;
        out[last] = self.w.dim(1)?;
        y.reshape(out)
    }
}

/// 3x3 "same" convolution: im2col then one GEMM with `W [9 C_in, C_out]`.
#[derive(Debug, Clone)]
struct Conv3x3(Dense);

impl Conv3x3 {
    fn new(vb: VarBuilder, c_in: usize, c_out: usize, init: Init) -> Result<Self> {
        Ok(Self(Dense::new(vb, 9 * c_in, c_out, init)?))
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.0.forward(&im2col_3x3(x)?)
    }
}

/// `x + conv(gelu(film(norm(conv(gelu(norm(x)))))))`, FiLM `(1 + gamma) h + beta` from the
/// conditioning embedding (report Sec. 3.3 conditions its DiT blocks the same way).
#[derive(Debug, Clone)]
struct ResBlock {
    conv1: Conv3x3,
    conv2: Conv3x3,
    film: Dense,
    skip: Option<Dense>,
    c_out: usize,
}

impl ResBlock {
    fn new(vb: VarBuilder, c_in: usize, c_out: usize, embed: usize) -> Result<Self> {
        Ok(Self {
            conv1: Conv3x3::new(vb.pp("conv1"), c_in, c_out, kaiming(9 * c_in))?,
            conv2: Conv3x3::new(vb.pp("conv2"), c_out, c_out, Init::Const(0.0))?,
            film: Dense::new(vb.pp("film"), embed, 2 * c_out, Init::Const(0.0))?,
            skip: (c_in != c_out)
                .then(|| Dense::new(vb.pp("skip"), c_in, c_out, kaiming(c_in)))
                .transpose()?,
            c_out,
        })
    }

    fn forward(&self, x: &Tensor, emb: &Tensor) -> Result<Tensor> {
        let h = self
            .conv1
            .forward(&gelu(&layer_norm_no_affine(x, LN_EPS)?)?)?;
        let modulation = self.film.forward(emb)?;
        let gamma = modulation.narrow(D::Minus1, 0, self.c_out)?;
        let beta = modulation.narrow(D::Minus1, self.c_out, self.c_out)?;
        let h = film(&layer_norm_no_affine(&h, LN_EPS)?, &gamma, &beta)?;
        let h = self.conv2.forward(&gelu(&h)?)?;
        let skip = match &self.skip {
            Some(s) => s.forward(x)?,
            None => x.clone(),
        };
        skip + h
    }
}

/// `[B, H, W, C]` -> `[B, H/2, W/2, 4 C]`.
fn space_to_depth(x: &Tensor) -> Result<Tensor> {
    let (b, h, w, c) = x.dims4()?;
    x.reshape((b, h / 2, 2, w / 2, 2, c))?
        .permute((0, 1, 3, 2, 4, 5))?
        .reshape((b, h / 2, w / 2, 4 * c))
}

/// `[B, H, W, 4 C]` -> `[B, 2 H, 2 W, C]`.
fn depth_to_space(x: &Tensor) -> Result<Tensor> {
    let (b, h, w, c4) = x.dims4()?;
    let c = c4 / 4;
    x.reshape((b, h, w, 2, 2, c))?
        .permute((0, 1, 3, 2, 4, 5))?
        .reshape((b, 2 * h, 2 * w, c))
}

#[derive(Debug, Clone)]
struct Level {
    down_blocks: Vec<ResBlock>,
    up_blocks: Vec<ResBlock>,
    /// To the next coarser level (absent at the coarsest).
    down: Option<Dense>,
    /// From the next coarser level (absent at the coarsest).
    up: Option<Dense>,
}

/// Input channels: the previous frame and the action-video frames `t - 1` and `t`.
pub const IN_CHANNELS: usize = 9;

/// The U-Net: `(frame t-1, action video t-1 and t, joints, task) -> frame t`, all at the
/// work resolution, output added to the previous frame (the head starts at zero, so an
/// untrained model copies its input).
#[derive(Debug, Clone)]
pub struct PixelUnet {
    cfg: PixelConfig,
    stem: Conv3x3,
    levels: Vec<Level>,
    mid: Vec<ResBlock>,
    head: Conv3x3,
    joints_in: Dense,
    joints_out: Dense,
    tasks: Tensor,
}

impl PixelUnet {
    /// Builds the network from `vb` (a `VarMap` to train, safetensors to serve).
    pub fn new(cfg: &PixelConfig, vb: VarBuilder) -> Result<Self> {
        let e = cfg.embed_dim;
        let c0 = cfg.channels[0];
        let n = cfg.channels.len();
        let mut levels = Vec::with_capacity(n);
        for (i, &c) in cfg.channels.iter().enumerate() {
            let vl = vb.pp(format!("level{i}"));
            let down_blocks = (0..cfg.blocks_per_level)
                .map(|j| ResBlock::new(vl.pp(format!("down{j}")), c, c, e))
                .collect::<Result<Vec<_>>>()?;
            // The first block on the way up takes the skip concatenated with the upsampled path.
            let up_blocks = (0..cfg.blocks_per_level)
                .map(|j| {
                    let c_in = if j == 0 && i + 1 < n { 2 * c } else { c };
                    ResBlock::new(vl.pp(format!("up{j}")), c_in, c, e)
                })
                .collect::<Result<Vec<_>>>()?;
            let (down, up) = match cfg.channels.get(i + 1) {
                Some(&next) => (
                    Some(Dense::new(vl.pp("down"), 4 * c, next, kaiming(4 * c))?),
                    Some(Dense::new(vl.pp("up"), next, 4 * c, kaiming(next))?),
                ),
                None => (None, None),
            };
            levels.push(Level {
                down_blocks,
                up_blocks,
                down,
                up,
            });
        }
        let c_last = cfg.channels[n - 1];
        let mid = (0..cfg.mid_blocks)
            .map(|j| ResBlock::new(vb.pp(format!("mid{j}")), c_last, c_last, e))
            .collect::<Result<Vec<_>>>()?;
        let joints = 3 * cfg.action_dim;
        Ok(Self {
            cfg: cfg.clone(),
            stem: Conv3x3::new(vb.pp("stem"), IN_CHANNELS, c0, kaiming(9 * IN_CHANNELS))?,
            levels,
            mid,
            head: Conv3x3::new(vb.pp("head"), c0, 3, Init::Const(0.0))?,
            joints_in: Dense::new(vb.pp("joints_in"), joints, e, kaiming(joints))?,
            joints_out: Dense::new(vb.pp("joints_out"), e, e, kaiming(e))?,
            tasks: vb.get_with_hints(
                (cfg.num_tasks, e),
                "tasks",
                Init::Randn {
                    mean: 0.0,
                    stdev: 0.02,
                },
            )?,
        })
    }

    pub fn config(&self) -> &PixelConfig {
        &self.cfg
    }

    /// The conditioning embedding `[B, E]` from joints `[B, 3 A]` (u_{t-1}, u_t and the
    /// scaled delta) and task ids `[B]` (u32).
    fn embed(&self, joints: &Tensor, tasks: &Tensor) -> Result<Tensor> {
        let h = gelu(&self.joints_in.forward(joints)?)?;
        let h = (self.joints_out.forward(&h)? + self.tasks.embedding(tasks)?)?;
        gelu(&h)
    }

    /// One step at the work resolution. `inputs` `[B, R, R, 9]` (previous frame, action
    /// video t-1 and t, each in [-1, 1]); returns frame t `[B, R, R, 3]` (not clamped).
    pub fn step(&self, inputs: &Tensor, joints: &Tensor, tasks: &Tensor) -> Result<Tensor> {
        let emb = self.embed(joints, tasks)?;
        let prev = inputs.narrow(D::Minus1, 0, 3)?;
        let mut h = self.stem.forward(inputs)?;
        let mut skips = Vec::with_capacity(self.levels.len());
        for level in &self.levels {
            for block in &level.down_blocks {
                h = block.forward(&h, &emb)?;
            }
            if let Some(down) = &level.down {
                skips.push(h.clone());
                h = down.forward(&space_to_depth(&h)?)?;
            }
        }
        for block in &self.mid {
            h = block.forward(&h, &emb)?;
        }
        for level in self.levels.iter().rev() {
            if let Some(up) = &level.up {
                let skip = skips.pop().ok_or_else(|| {
                    candle_core::Error::Msg("pixel U-Net: skip stack out of order".into())
                })?;
                h = Tensor::cat(&[&skip, &depth_to_space(&up.forward(&h)?)?], D::Minus1)?;
            }
            for block in &level.up_blocks {
                h = block.forward(&h, &emb)?;
            }
        }
        let out = self
            .head
            .forward(&gelu(&layer_norm_no_affine(&h, LN_EPS)?)?)?;
        prev + out
    }
}
