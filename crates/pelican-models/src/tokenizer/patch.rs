//! Patch tokenizer: the Wan interface at CPU cost (notes Sec. 7 "Tokenizer").
//!
//! Each latent cell is the space-to-depth vector of `r_t` frames x `s` x `s` x 3 pixels (768
//! values for 4 x 8 x 8 x 3), mapped linearly to `C_z` channels by the top principal
//! components of the training cells, then normalised per channel with the latents' mean and
//! std (as Wan normalises its latents). Frame 0 forms its own group, replicated `r_t` times.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use super::{VideoTokenizer, check_video};
use crate::world_model::error::{Result, WorldModelError, config_err, input_err};
use crate::world_model::params::normal;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PatchTokenizerConfig {
    pub latent_channels: usize,
    pub temporal_factor: usize,
    pub spatial_factor: usize,
}

impl Default for PatchTokenizerConfig {
    fn default() -> Self {
        Self {
            latent_channels: 16,
            temporal_factor: 4,
            spatial_factor: 8,
        }
    }
}

impl PatchTokenizerConfig {
    pub fn cell_dim(&self) -> usize {
        self.temporal_factor * 3 * self.spatial_factor * self.spatial_factor
    }
}

#[derive(Clone, Debug)]
pub struct PatchTokenizer {
    cfg: PatchTokenizerConfig,
    /// `[C_z, cell]`, orthonormal rows.
    components: Tensor,
    pixel_mean: Tensor,
    latent_mean: Tensor,
    latent_std: Tensor,
}

impl PatchTokenizer {
    pub fn config(&self) -> &PatchTokenizerConfig {
        &self.cfg
    }

    /// Space-to-depth cells `[B * G * Hs * Ws, cell]` of a validated video.
    fn cells(&self, video: &Tensor) -> Result<(Tensor, [usize; 4])> {
        let (r, s) = (self.cfg.temporal_factor, self.cfg.spatial_factor);
        let (b, t, h, w) = check_video(video, r, s)?;
        let g = 1 + (t - 1) / r;
        let first = video.narrow(2, 0, 1)?;
        let mut parts = vec![first.clone(); r];
        if t > 1 {
            parts.push(video.narrow(2, 1, t - 1)?);
        }
        let v = Tensor::cat(&parts, 2)?;
        let (hs, ws) = (h / s, w / s);
        let v = v
            .reshape(vec![b, 3, g, r, hs, s, ws, s])?
            .permute(vec![0, 2, 4, 6, 3, 1, 5, 7])?
            .reshape((b * g * hs * ws, self.cfg.cell_dim()))?;
        Ok((v, [b, g, hs, ws]))
    }

    /// Fit the components and normalisation on training videos (each `[B, 3, T, H, W]`).
    pub fn fit(cfg: PatchTokenizerConfig, videos: &[Tensor]) -> Result<Self> {
        let dim = cfg.cell_dim();
        if cfg.latent_channels == 0 || cfg.latent_channels > dim {
            return Err(config_err(
                "latent_channels",
                format!("must be in 1..={dim}"),
            ));
        }
        if videos.is_empty() {
            return Err(input_err("videos", "need at least one training video"));
        }
        let probe = Self {
            cfg: cfg.clone(),
            components: Tensor::zeros((cfg.latent_channels, dim), DType::F32, &Device::Cpu)?,
            pixel_mean: Tensor::zeros(dim, DType::F32, &Device::Cpu)?,
            latent_mean: Tensor::zeros(cfg.latent_channels, DType::F32, &Device::Cpu)?,
            latent_std: Tensor::ones(cfg.latent_channels, DType::F32, &Device::Cpu)?,
        };
        let cells: Vec<Tensor> = videos
            .iter()
            .map(|v| Ok(probe.cells(&v.to_device(&Device::Cpu)?)?.0))
            .collect::<Result<_>>()?;
        let x = Tensor::cat(&cells, 0)?.to_dtype(DType::F64)?;
        let n = x.dim(0)?;
        let mean = x.mean(0)?;
        let xc = x.broadcast_sub(&mean)?;
        let cov = xc
            .t()?
            .matmul(&xc)?
            .affine(1.0 / (n.max(2) - 1) as f64, 0.0)?;
        let cov_v = cov.flatten_all()?.to_vec1::<f64>()?;
        let cov = nalgebra::DMatrix::from_row_slice(dim, dim, &cov_v);
        let vectors = top_eigenvectors(&cov, cfg.latent_channels)?;
        let mut comps = Vec::with_capacity(cfg.latent_channels * dim);
        for col in vectors.column_iter() {
            // Deterministic sign: the largest-magnitude entry is positive.
            let (mut best, mut sign) = (0.0f64, 1.0f64);
            for &v in col.iter() {
                if v.abs() > best {
                    best = v.abs();
                    sign = v.signum();
                }
            }
            comps.extend(col.iter().map(|v| (v * sign) as f32));
        }
        let components = Tensor::from_vec(comps, (cfg.latent_channels, dim), &Device::Cpu)?;
        let pixel_mean = mean.to_dtype(DType::F32)?;
        let z = x
            .to_dtype(DType::F32)?
            .broadcast_sub(&pixel_mean)?
            .matmul(&components.t()?)?;
        let latent_mean = z.mean(0)?;
        let latent_std = z
            .broadcast_sub(&latent_mean)?
            .sqr()?
            .mean(0)?
            .sqrt()?
            .clamp(1e-6, f64::MAX)?;
        Ok(Self {
            cfg,
            components,
            pixel_mean,
            latent_mean,
            latent_std,
        })
    }

    /// Save as `tokenizer.safetensors` + `tokenizer.json` in `dir`.
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|source| WorldModelError::Io {
            path: dir.into(),
            source,
        })?;
        let mut t = HashMap::new();
        t.insert("components".to_string(), self.components.clone());
        t.insert("pixel_mean".to_string(), self.pixel_mean.clone());
        t.insert("latent_mean".to_string(), self.latent_mean.clone());
        t.insert("latent_std".to_string(), self.latent_std.clone());
        candle_core::safetensors::save(&t, dir.join("tokenizer.safetensors"))?;
        let path = dir.join("tokenizer.json");
        let json =
            serde_json::to_string_pretty(&self.cfg).map_err(|source| WorldModelError::Json {
                path: path.clone(),
                source,
            })?;
        std::fs::write(&path, json).map_err(|source| WorldModelError::Io { path, source })
    }

    /// Load what [`PatchTokenizer::save`] wrote.
    pub fn load(dir: &Path, device: &Device) -> Result<Self> {
        let path = dir.join("tokenizer.json");
        let text = std::fs::read_to_string(&path).map_err(|source| WorldModelError::Io {
            path: path.clone(),
            source,
        })?;
        let cfg: PatchTokenizerConfig =
            serde_json::from_str(&text).map_err(|source| WorldModelError::Json { path, source })?;
        let st_path = dir.join("tokenizer.safetensors");
        let mut t = candle_core::safetensors::load(&st_path, device)?;
        let mut take = |name: &str, shape: &[usize]| -> Result<Tensor> {
            let v = t.remove(name).ok_or_else(|| WorldModelError::Checkpoint {
                path: st_path.clone(),
                reason: format!("missing tensor {name}"),
            })?;
            if v.dims() != shape {
                return Err(WorldModelError::Checkpoint {
                    path: st_path.clone(),
                    reason: format!("{name} has shape {:?}, expected {shape:?}", v.dims()),
                });
            }
            Ok(v)
        };
        let (c, d) = (cfg.latent_channels, cfg.cell_dim());
        Ok(Self {
            components: take("components", &[c, d])?,
            pixel_mean: take("pixel_mean", &[d])?,
            latent_mean: take("latent_mean", &[c])?,
            latent_std: take("latent_std", &[c])?,
            cfg,
        })
    }

    fn on(&self, dev: &Device) -> Result<[Tensor; 4]> {
        Ok([
            self.components.to_device(dev)?,
            self.pixel_mean.to_device(dev)?,
            self.latent_mean.to_device(dev)?,
            self.latent_std.to_device(dev)?,
        ])
    }
}

/// The `k` leading eigenvectors (columns, by decreasing eigenvalue) of a symmetric PSD matrix.
/// Small matrices use a full decomposition; large ones (the 768-dim default) block subspace
/// iteration with oversampling followed by Rayleigh-Ritz, which costs a few GEMMs instead of a
/// dense 768 x 768 eigensolve.
fn top_eigenvectors(cov: &nalgebra::DMatrix<f64>, k: usize) -> Result<nalgebra::DMatrix<f64>> {
    let dim = cov.nrows();
    let ritz = |q: &nalgebra::DMatrix<f64>| {
        let small = q.transpose() * cov * q;
        let eig = nalgebra::SymmetricEigen::new(small);
        let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let picked = nalgebra::DMatrix::from_columns(
            &order[..k]
                .iter()
                .map(|&i| eig.eigenvectors.column(i).into_owned())
                .collect::<Vec<_>>(),
        );
        q * picked
    };
    if dim <= 256 {
        return Ok(ritz(&nalgebra::DMatrix::identity(dim, dim)));
    }
    let width = (k + 16).min(dim);
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed);
    let mut q = nalgebra::DMatrix::from_fn(dim, width, |_, _| normal(&mut rng))
        .qr()
        .q();
    // The large product runs in candle's GEMM (nalgebra's generic code is compiled at this
    // crate's opt-level); only the thin QR runs in nalgebra. nalgebra is column-major, so the
    // column-major buffer of `cov` is `cov^T = cov` row-major and that of `q` is `q^T`.
    let cov_t = Tensor::from_vec(cov.as_slice().to_vec(), (dim, dim), &Device::Cpu)?;
    for _ in 0..40 {
        let qt = Tensor::from_vec(q.as_slice().to_vec(), (width, dim), &Device::Cpu)?;
        let z = qt.matmul(&cov_t)?.flatten_all()?.to_vec1::<f64>()?;
        q = nalgebra::DMatrix::from_column_slice(dim, width, &z)
            .qr()
            .q();
    }
    Ok(ritz(&q))
}

impl VideoTokenizer for PatchTokenizer {
    fn latent_channels(&self) -> usize {
        self.cfg.latent_channels
    }

    fn temporal_factor(&self) -> usize {
        self.cfg.temporal_factor
    }

    fn spatial_factor(&self) -> usize {
        self.cfg.spatial_factor
    }

    fn encode(&self, video: &Tensor) -> Result<Tensor> {
        let [comp, pmean, lmean, lstd] = self.on(video.device())?;
        let (cells, [b, g, hs, ws]) = self.cells(video)?;
        let z = cells.broadcast_sub(&pmean)?.matmul(&comp.t()?)?;
        let z = z.broadcast_sub(&lmean)?.broadcast_div(&lstd)?;
        let c = self.cfg.latent_channels;
        Ok(z.reshape((b, g, hs, ws, c))?
            .permute((0, 4, 1, 2, 3))?
            .contiguous()?)
    }

    fn decode(&self, latents: &Tensor) -> Result<Tensor> {
        let [comp, pmean, lmean, lstd] = self.on(latents.device())?;
        let (b, c, g, hs, ws) = latents
            .dims5()
            .map_err(|_| input_err("latents", "expected [B, C, G, H, W]"))?;
        if c != self.cfg.latent_channels {
            return Err(input_err(
                "latents",
                format!("{c} channels, tokenizer has {}", self.cfg.latent_channels),
            ));
        }
        let (r, s) = (self.cfg.temporal_factor, self.cfg.spatial_factor);
        let z = latents
            .permute((0, 2, 3, 4, 1))?
            .reshape((b * g * hs * ws, c))?;
        let z = z.broadcast_mul(&lstd)?.broadcast_add(&lmean)?;
        let v = z.matmul(&comp)?.broadcast_add(&pmean)?;
        let v = v
            .reshape(vec![b, g, hs, ws, r, 3, s, s])?
            .permute(vec![0, 5, 1, 4, 2, 6, 3, 7])?
            .reshape((b, 3, g * r, hs * s, ws * s))?;
        let first = v.narrow(2, 0, r)?.mean_keepdim(2)?;
        let out = if g > 1 {
            Tensor::cat(&[&first, &v.narrow(2, r, (g - 1) * r)?], 2)?
        } else {
            first
        };
        Ok(out.clamp(-1f32, 1f32)?)
    }
}
