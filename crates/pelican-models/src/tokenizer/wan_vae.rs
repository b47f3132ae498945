//! The Wan2.1 causal 3-D VAE (`diffusers.AutoencoderKLWan`, Wan2.1 layout), ported faithfully
//! and configurable in width (notes Sec. 2).
//!
//! Wan encodes in chunks of 1, 4, 4, ... frames and decodes one latent frame at a time, with
//! per-convolution caches of the last two frames. For every causal convolution that chunked
//! schedule equals one causal pass over the whole sequence, so this port processes whole
//! sequences and reproduces the chunk semantics only where they differ:
//! - `downsample3d`: frame 0 passes through, the temporal stride-2 convolution runs over the
//!   full sequence (windows `(0,1,2), (2,3,4), ...`).
//! - `upsample3d`: frame 0 passes through ("Rep"), the temporal convolution runs causally over
//!   frames `1..` and its two channel halves are interleaved in time.
//!
//! Loads a diffusers folder (`config.json` + `diffusion_pytorch_model.safetensors`).

use std::collections::HashMap;
use std::path::Path;

use candle_core::{D, DType, Device, Tensor};
use serde::Deserialize;

use super::{VideoTokenizer, check_video};
use crate::ops::attention;
use crate::ops::conv3d::causal_conv3d;
use crate::world_model::error::{Result, WorldModelError, config_err, input_err};

fn d_base() -> usize {
    96
}
fn d_z() -> usize {
    16
}
fn d_mult() -> Vec<usize> {
    vec![1, 2, 4, 4]
}
fn d_res() -> usize {
    2
}
fn d_tds() -> Vec<bool> {
    vec![false, true, true]
}
fn d_three() -> usize {
    3
}

/// The fields of diffusers' `AutoencoderKLWan` config that shape the network.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct WanVaeConfig {
    #[serde(default = "d_base")]
    pub base_dim: usize,
    #[serde(default)]
    pub decoder_base_dim: Option<usize>,
    #[serde(default = "d_z")]
    pub z_dim: usize,
    #[serde(default = "d_mult")]
    pub dim_mult: Vec<usize>,
    #[serde(default = "d_res")]
    pub num_res_blocks: usize,
    #[serde(default)]
    pub attn_scales: Vec<f64>,
    #[serde(default = "d_tds")]
    pub temperal_downsample: Vec<bool>,
    #[serde(default)]
    pub latents_mean: Vec<f32>,
    #[serde(default)]
    pub latents_std: Vec<f32>,
    #[serde(default)]
    pub is_residual: bool,
    #[serde(default = "d_three")]
    pub in_channels: usize,
    #[serde(default = "d_three")]
    pub out_channels: usize,
    #[serde(default)]
    pub patch_size: Option<usize>,
}

impl WanVaeConfig {
    fn validate(&self) -> Result<()> {
        if self.is_residual {
            return Err(config_err(
                "is_residual",
                "Wan2.2 residual blocks are not supported (Wan2.1 only)",
            ));
        }
        if self.patch_size.is_some_and(|p| p > 1) {
            return Err(config_err(
                "patch_size",
                "patchified (Wan2.2) VAEs are not supported",
            ));
        }
        if !self.attn_scales.is_empty() {
            return Err(config_err("attn_scales", "must be empty (Wan2.1)"));
        }
        if self.dim_mult.is_empty() || self.temperal_downsample.len() + 1 != self.dim_mult.len() {
            return Err(config_err(
                "temperal_downsample",
                "needs len(dim_mult) - 1 entries",
            ));
        }
        if self.in_channels != 3 || self.out_channels != 3 {
            return Err(config_err("in_channels", "RGB only (3 in, 3 out)"));
        }
        if self.latents_mean.len() != self.z_dim || self.latents_std.len() != self.z_dim {
            return Err(config_err(
                "latents_mean",
                format!("latents_mean/std need {} entries", self.z_dim),
            ));
        }
        Ok(())
    }
}

struct Weights {
    map: HashMap<String, Tensor>,
    path: std::path::PathBuf,
}

impl Weights {
    fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let t = self
            .map
            .get(name)
            .ok_or_else(|| WorldModelError::Checkpoint {
                path: self.path.clone(),
                reason: format!("missing tensor {name}"),
            })?;
        if t.elem_count() != shape.iter().product::<usize>() {
            return Err(WorldModelError::Checkpoint {
                path: self.path.clone(),
                reason: format!("{name} has shape {:?}, expected {shape:?}", t.dims()),
            });
        }
        Ok(t.to_dtype(DType::F32)?.reshape(shape)?)
    }
}

#[derive(Clone, Debug)]
struct CausalConv {
    w: Tensor,
    b: Tensor,
    front: usize,
    pad_s: usize,
    stride_t: usize,
}

impl CausalConv {
    fn load(
        w: &Weights,
        p: &str,
        cin: usize,
        cout: usize,
        k: [usize; 3],
        pad: [usize; 2],
        stride_t: usize,
    ) -> Result<Self> {
        Ok(Self {
            w: w.get(&format!("{p}.weight"), &[cout, cin, k[0], k[1], k[2]])?,
            b: w.get(&format!("{p}.bias"), &[cout])?,
            front: 2 * pad[0],
            pad_s: pad[1],
            stride_t,
        })
    }

    fn k3(w: &Weights, p: &str, cin: usize, cout: usize) -> Result<Self> {
        Self::load(w, p, cin, cout, [3, 3, 3], [1, 1], 1)
    }

    fn k1(w: &Weights, p: &str, cin: usize, cout: usize) -> Result<Self> {
        Self::load(w, p, cin, cout, [1, 1, 1], [0, 0], 1)
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        Ok(causal_conv3d(
            x,
            &self.w,
            Some(&self.b),
            self.front,
            None,
            self.pad_s,
            self.stride_t,
            1,
        )?)
    }
}

/// `F.normalize(x, dim=1) * sqrt(C) * gamma`.
fn rms_channels(x: &Tensor, gamma: &Tensor) -> Result<Tensor> {
    let c = x.dim(1)?;
    let norm = x.sqr()?.sum_keepdim(1)?.sqrt()?.clamp(1e-12f32, f32::MAX)?;
    let mut shape = vec![1usize; x.rank()];
    shape[1] = c;
    Ok(x.broadcast_div(&norm)?
        .affine((c as f64).sqrt(), 0.0)?
        .broadcast_mul(&gamma.reshape(shape)?)?)
}

/// Apply a per-frame 2-D op to `[B, C, T, H, W]`.
fn per_frame(x: &Tensor, f: impl Fn(&Tensor) -> Result<Tensor>) -> Result<Tensor> {
    let (b, c, t, h, w) = x.dims5()?;
    let y = f(&x.permute((0, 2, 1, 3, 4))?.reshape((b * t, c, h, w))?)?;
    let (_, c2, h2, w2) = y.dims4()?;
    Ok(y.reshape((b, t, c2, h2, w2))?
        .permute((0, 2, 1, 3, 4))?
        .contiguous()?)
}

#[derive(Clone, Debug)]
struct ResBlock {
    g1: Tensor,
    c1: CausalConv,
    g2: Tensor,
    c2: CausalConv,
    shortcut: Option<CausalConv>,
}

impl ResBlock {
    fn load(w: &Weights, p: &str, cin: usize, cout: usize) -> Result<Self> {
        Ok(Self {
            g1: w.get(&format!("{p}.norm1.gamma"), &[cin])?,
            c1: CausalConv::k3(w, &format!("{p}.conv1"), cin, cout)?,
            g2: w.get(&format!("{p}.norm2.gamma"), &[cout])?,
            c2: CausalConv::k3(w, &format!("{p}.conv2"), cout, cout)?,
            shortcut: if cin != cout {
                Some(CausalConv::k1(w, &format!("{p}.conv_shortcut"), cin, cout)?)
            } else {
                None
            },
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let h = match &self.shortcut {
            Some(s) => s.forward(x)?,
            None => x.clone(),
        };
        let y = self.c1.forward(&rms_channels(x, &self.g1)?.silu()?)?;
        let y = self.c2.forward(&rms_channels(&y, &self.g2)?.silu()?)?;
        Ok((y + h)?)
    }
}

#[derive(Clone, Debug)]
struct AttnBlock {
    gamma: Tensor,
    qkv_w: Tensor,
    qkv_b: Tensor,
    proj_w: Tensor,
    proj_b: Tensor,
}

impl AttnBlock {
    fn load(w: &Weights, p: &str, c: usize) -> Result<Self> {
        Ok(Self {
            gamma: w.get(&format!("{p}.norm.gamma"), &[c])?,
            qkv_w: w.get(&format!("{p}.to_qkv.weight"), &[3 * c, c, 1, 1])?,
            qkv_b: w.get(&format!("{p}.to_qkv.bias"), &[3 * c])?,
            proj_w: w.get(&format!("{p}.proj.weight"), &[c, c, 1, 1])?,
            proj_b: w.get(&format!("{p}.proj.bias"), &[c])?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = per_frame(x, |f| {
            let (bt, c, h, w) = f.dims4()?;
            let n = rms_channels(f, &self.gamma)?;
            let qkv = n
                .conv2d(&self.qkv_w, 0, 1, 1, 1)?
                .broadcast_add(&self.qkv_b.reshape((1, 3 * c, 1, 1))?)?;
            let qkv = qkv.reshape((bt, 1, 3 * c, h * w))?.transpose(2, 3)?;
            let q = qkv.narrow(D::Minus1, 0, c)?;
            let k = qkv.narrow(D::Minus1, c, c)?;
            let v = qkv.narrow(D::Minus1, 2 * c, c)?;
            let o = attention(&q, &k, &v, None)?; // [bt, 1, hw, c]
            let o = o.squeeze(1)?.transpose(1, 2)?.reshape((bt, c, h, w))?;
            Ok(o.conv2d(&self.proj_w, 0, 1, 1, 1)?
                .broadcast_add(&self.proj_b.reshape((1, c, 1, 1))?)?)
        })?;
        Ok((y + x)?)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    Down2d,
    Down3d,
    Up2d,
    Up3d,
}

#[derive(Clone, Debug)]
struct Resample {
    mode: Mode,
    w: Tensor,
    b: Tensor,
    time: Option<CausalConv>,
}

impl Resample {
    fn load(wts: &Weights, p: &str, dim: usize, mode: Mode) -> Result<Self> {
        let out = match mode {
            Mode::Down2d | Mode::Down3d => dim,
            Mode::Up2d | Mode::Up3d => dim / 2,
        };
        let time = match mode {
            Mode::Down3d => Some(CausalConv::load(
                wts,
                &format!("{p}.time_conv"),
                dim,
                dim,
                [3, 1, 1],
                [0, 0],
                2,
            )?),
            Mode::Up3d => Some(CausalConv::load(
                wts,
                &format!("{p}.time_conv"),
                dim,
                2 * dim,
                [3, 1, 1],
                [1, 0],
                1,
            )?),
            Mode::Down2d | Mode::Up2d => None,
        };
        Ok(Self {
            mode,
            w: wts.get(&format!("{p}.resample.1.weight"), &[out, dim, 3, 3])?,
            b: wts.get(&format!("{p}.resample.1.bias"), &[out])?,
            time,
        })
    }

    fn spatial(&self, x: &Tensor) -> Result<Tensor> {
        let bias = self.b.reshape((1, self.b.dim(0)?, 1, 1))?;
        per_frame(x, |f| {
            let y = match self.mode {
                Mode::Down2d | Mode::Down3d => {
                    let padded = f.pad_with_zeros(2, 0, 1)?.pad_with_zeros(3, 0, 1)?;
                    padded.conv2d(&self.w, 0, 2, 1, 1)?
                }
                Mode::Up2d | Mode::Up3d => {
                    let (_, _, h, w) = f.dims4()?;
                    f.upsample_nearest2d(2 * h, 2 * w)?
                        .conv2d(&self.w, 1, 1, 1, 1)?
                }
            };
            Ok(y.broadcast_add(&bias)?)
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let t = x.dim(2)?;
        match (self.mode, &self.time) {
            (Mode::Up3d, Some(tc)) if t > 1 => {
                let rest = tc.forward(&x.narrow(2, 1, t - 1)?)?;
                let (b, c2, tr, h, w) = rest.dims5()?;
                let c = c2 / 2;
                let inter = rest
                    .reshape(vec![b, 2, c, tr, h, w])?
                    .permute(vec![0, 2, 3, 1, 4, 5])?
                    .reshape((b, c, 2 * tr, h, w))?;
                self.spatial(&Tensor::cat(&[&x.narrow(2, 0, 1)?, &inter], 2)?)
            }
            (Mode::Down3d, Some(tc)) => {
                let y = self.spatial(x)?;
                if t >= 3 {
                    let rest = tc.forward(&y)?;
                    Ok(Tensor::cat(&[&y.narrow(2, 0, 1)?, &rest], 2)?)
                } else {
                    Ok(y.narrow(2, 0, 1)?)
                }
            }
            _ => self.spatial(x),
        }
    }
}

#[derive(Clone, Debug)]
enum Layer {
    Res(ResBlock),
    Resample(Resample),
}

#[derive(Clone, Debug)]
struct Mid {
    r0: ResBlock,
    attn: AttnBlock,
    r1: ResBlock,
}

impl Mid {
    fn load(w: &Weights, p: &str, c: usize) -> Result<Self> {
        Ok(Self {
            r0: ResBlock::load(w, &format!("{p}.resnets.0"), c, c)?,
            attn: AttnBlock::load(w, &format!("{p}.attentions.0"), c)?,
            r1: ResBlock::load(w, &format!("{p}.resnets.1"), c, c)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.r1.forward(&self.attn.forward(&self.r0.forward(x)?)?)
    }
}

#[derive(Clone, Debug)]
struct Coder {
    conv_in: CausalConv,
    pre: Option<Mid>,
    layers: Vec<Layer>,
    post: Option<Mid>,
    norm_out: Tensor,
    conv_out: CausalConv,
}

impl Coder {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut x = self.conv_in.forward(x)?;
        if let Some(m) = &self.pre {
            x = m.forward(&x)?;
        }
        for l in &self.layers {
            x = match l {
                Layer::Res(r) => r.forward(&x)?,
                Layer::Resample(r) => r.forward(&x)?,
            };
        }
        if let Some(m) = &self.post {
            x = m.forward(&x)?;
        }
        self.conv_out
            .forward(&rms_channels(&x, &self.norm_out)?.silu()?)
    }
}

/// The Wan2.1 VAE.
#[derive(Clone, Debug)]
pub struct WanVae {
    cfg: WanVaeConfig,
    encoder: Coder,
    quant: CausalConv,
    post_quant: CausalConv,
    decoder: Coder,
    mean: Tensor,
    std: Tensor,
}

impl WanVae {
    /// Load a diffusers `AutoencoderKLWan` folder.
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let cfg_path = dir.join("config.json");
        let text = std::fs::read_to_string(&cfg_path).map_err(|source| WorldModelError::Io {
            path: cfg_path.clone(),
            source,
        })?;
        let cfg: WanVaeConfig =
            serde_json::from_str(&text).map_err(|source| WorldModelError::Json {
                path: cfg_path,
                source,
            })?;
        let path = dir.join("diffusion_pytorch_model.safetensors");
        let map = candle_core::safetensors::load(&path, device)?;
        Self::from_weights(cfg, &Weights { map, path })
    }

    fn from_weights(cfg: WanVaeConfig, w: &Weights) -> Result<Self> {
        cfg.validate()?;
        let z = cfg.z_dim;
        let nm = cfg.dim_mult.len();
        // Encoder.
        let base = cfg.base_dim;
        let dims: Vec<usize> = std::iter::once(1)
            .chain(cfg.dim_mult.iter().copied())
            .map(|u| base * u)
            .collect();
        let mut layers = Vec::new();
        let mut j = 0;
        let mut out_dim = dims[0];
        for i in 0..nm {
            let mut in_dim = dims[i];
            out_dim = dims[i + 1];
            for _ in 0..cfg.num_res_blocks {
                layers.push(Layer::Res(ResBlock::load(
                    w,
                    &format!("encoder.down_blocks.{j}"),
                    in_dim,
                    out_dim,
                )?));
                j += 1;
                in_dim = out_dim;
            }
            if i != nm - 1 {
                let mode = if cfg.temperal_downsample[i] {
                    Mode::Down3d
                } else {
                    Mode::Down2d
                };
                layers.push(Layer::Resample(Resample::load(
                    w,
                    &format!("encoder.down_blocks.{j}"),
                    out_dim,
                    mode,
                )?));
                j += 1;
            }
        }
        let encoder = Coder {
            conv_in: CausalConv::k3(w, "encoder.conv_in", cfg.in_channels, dims[0])?,
            pre: None,
            layers,
            post: Some(Mid::load(w, "encoder.mid_block", out_dim)?),
            norm_out: w.get("encoder.norm_out.gamma", &[out_dim])?,
            conv_out: CausalConv::k3(w, "encoder.conv_out", out_dim, 2 * z)?,
        };
        // Decoder.
        let dbase = cfg.decoder_base_dim.unwrap_or(base);
        let mut ddims = vec![dbase * cfg.dim_mult[nm - 1]];
        ddims.extend(cfg.dim_mult.iter().rev().map(|u| dbase * u));
        let up: Vec<bool> = cfg.temperal_downsample.iter().rev().copied().collect();
        let mut dlayers = Vec::new();
        let mut dout = ddims[0];
        for i in 0..nm {
            let mut in_dim = if i > 0 { ddims[i] / 2 } else { ddims[i] };
            dout = ddims[i + 1];
            for r in 0..=cfg.num_res_blocks {
                dlayers.push(Layer::Res(ResBlock::load(
                    w,
                    &format!("decoder.up_blocks.{i}.resnets.{r}"),
                    in_dim,
                    dout,
                )?));
                in_dim = dout;
            }
            if i != nm - 1 {
                let mode = if up[i] { Mode::Up3d } else { Mode::Up2d };
                dlayers.push(Layer::Resample(Resample::load(
                    w,
                    &format!("decoder.up_blocks.{i}.upsamplers.0"),
                    dout,
                    mode,
                )?));
            }
        }
        let decoder = Coder {
            conv_in: CausalConv::k3(w, "decoder.conv_in", z, ddims[0])?,
            pre: Some(Mid::load(w, "decoder.mid_block", ddims[0])?),
            layers: dlayers,
            post: None,
            norm_out: w.get("decoder.norm_out.gamma", &[dout])?,
            conv_out: CausalConv::k3(w, "decoder.conv_out", dout, cfg.out_channels)?,
        };
        let dev = w
            .map
            .values()
            .next()
            .map(|t| t.device().clone())
            .unwrap_or(Device::Cpu);
        Ok(Self {
            quant: CausalConv::k1(w, "quant_conv", 2 * z, 2 * z)?,
            post_quant: CausalConv::k1(w, "post_quant_conv", z, z)?,
            mean: Tensor::from_vec(cfg.latents_mean.clone(), (1, z, 1, 1, 1), &dev)?,
            std: Tensor::from_vec(cfg.latents_std.clone(), (1, z, 1, 1, 1), &dev)?,
            encoder,
            decoder,
            cfg,
        })
    }

    pub fn config(&self) -> &WanVaeConfig {
        &self.cfg
    }

    /// Posterior mean `mu` (diffusers `encode(x).latent_dist.mode()`), unnormalised.
    pub fn encode_mean(&self, video: &Tensor) -> Result<Tensor> {
        check_video(video, 4, 8)?;
        let h = self.quant.forward(&self.encoder.forward(video)?)?;
        Ok(h.narrow(1, 0, self.cfg.z_dim)?)
    }

    /// Decode unnormalised latents (diffusers `decode(z).sample`), clamped to `[-1, 1]`.
    pub fn decode_raw(&self, z: &Tensor) -> Result<Tensor> {
        let c = z
            .dims5()
            .map_err(|_| input_err("latents", "expected [B, C, T, H, W]"))?
            .1;
        if c != self.cfg.z_dim {
            return Err(input_err(
                "latents",
                format!("{c} channels, VAE has {}", self.cfg.z_dim),
            ));
        }
        let x = self.decoder.forward(&self.post_quant.forward(z)?)?;
        Ok(x.clamp(-1f32, 1f32)?)
    }
}

impl VideoTokenizer for WanVae {
    fn latent_channels(&self) -> usize {
        self.cfg.z_dim
    }

    fn temporal_factor(&self) -> usize {
        4
    }

    fn spatial_factor(&self) -> usize {
        8
    }

    /// `(mu - mean) / std`, the normalisation of Wan2.1 and Cosmos `wan2pt1.py`.
    fn encode(&self, video: &Tensor) -> Result<Tensor> {
        let mu = self.encode_mean(video)?;
        Ok(mu
            .broadcast_sub(&self.mean.to_device(mu.device())?)?
            .broadcast_div(&self.std.to_device(mu.device())?)?)
    }

    fn decode(&self, latents: &Tensor) -> Result<Tensor> {
        let z = latents
            .broadcast_mul(&self.std.to_device(latents.device())?)?
            .broadcast_add(&self.mean.to_device(latents.device())?)?;
        self.decode_raw(&z)
    }
}
