//! The whole Qwen3-VL model: checkpoint loading (HF folder as-is), placeholder replacement by
//! visual embeddings, DeepStack wiring, 3-D position ids and the text decoder.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use super::config::Qwen3VlConfig;
use super::error::{EvaluatorError, read_text};
use super::layers::Weights;
use super::lora::{LoraAdapter, LoraReport};
use super::rope_index::{rope_index, token_types};
use super::text::{DeepStackInjection, Rope, TextDecoder};
use super::vision::{GridThw, VisionOutput, VisionTower};

/// One forward pass's inputs, with transformers' names. Rows of `input_ids` must have equal
/// length (pad on the right with any text token; causal attention keeps padding invisible to
/// the real tokens before it).
#[derive(Debug, Default, Clone)]
pub struct ModelInputs {
    pub input_ids: Vec<Vec<u32>>,
    /// (patches, patch_dim) for all images, in order.
    pub pixel_values: Option<Tensor>,
    pub image_grid_thw: Vec<GridThw>,
    /// (patches, patch_dim) for all videos, in order.
    pub pixel_values_videos: Option<Tensor>,
    pub video_grid_thw: Vec<GridThw>,
}

/// A loaded Qwen3-VL model.
#[derive(Debug)]
pub struct Qwen3VlModel {
    cfg: Qwen3VlConfig,
    vision: VisionTower,
    text: TextDecoder,
    dtype: DType,
    device: Device,
}

/// Reads every tensor of an HF checkpoint folder: `model.safetensors`, or the shards listed by
/// `model.safetensors.index.json`.
pub fn read_checkpoint(dir: &Path) -> Result<HashMap<String, Tensor>, EvaluatorError> {
    let single = dir.join("model.safetensors");
    let index = dir.join("model.safetensors.index.json");
    let files: Vec<PathBuf> = if single.exists() {
        vec![single]
    } else if index.exists() {
        let text = read_text(&index)?;
        let json: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| EvaluatorError::Config {
                field: "model.safetensors.index.json".into(),
                reason: e.to_string(),
            })?;
        let map = json
            .get("weight_map")
            .and_then(|m| m.as_object())
            .ok_or_else(|| EvaluatorError::Config {
                field: "model.safetensors.index.json: weight_map".into(),
                reason: "missing or not an object".into(),
            })?;
        let mut shards: Vec<String> = map
            .values()
            .filter_map(|v| v.as_str().map(str::to_string))
            .collect();
        shards.sort();
        shards.dedup();
        shards.into_iter().map(|s| dir.join(s)).collect()
    } else {
        return Err(EvaluatorError::Io {
            path: single,
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "neither model.safetensors nor model.safetensors.index.json",
            ),
        });
    };
    let mut all = HashMap::new();
    for f in files {
        let t = crate::mmap::load_mmaped(&f, &Device::Cpu).map_err(|e| EvaluatorError::Weight {
            name: f.display().to_string(),
            reason: e.to_string(),
        })?;
        all.extend(t);
    }
    Ok(all)
}

impl Qwen3VlModel {
    /// Loads an HF folder, optionally merging a PEFT LoRA adapter into the text tower first.
    pub fn load(
        dir: &Path,
        adapter: Option<&LoraAdapter>,
        dtype: DType,
        device: &Device,
    ) -> Result<(Self, Option<LoraReport>), EvaluatorError> {
        let cfg = Qwen3VlConfig::from_dir(dir)?;
        let mut tensors = read_checkpoint(dir)?;
        let report = match adapter {
            Some(a) => Some(a.merge_into(&mut tensors)?),
            None => None,
        };
        let w = Weights::new(tensors, dtype, device)?;
        Ok((Self::from_weights(cfg, &w)?, report))
    }

    /// Builds the model from already-loaded weights.
    pub fn from_weights(cfg: Qwen3VlConfig, w: &Weights) -> Result<Self, EvaluatorError> {
        Ok(Self {
            vision: VisionTower::load(w, &cfg.vision)?,
            text: TextDecoder::load(w, &cfg.text, cfg.tie_word_embeddings)?,
            dtype: w.dtype(),
            device: w.device().clone(),
            cfg,
        })
    }

    pub fn config(&self) -> &Qwen3VlConfig {
        &self.cfg
    }

    /// The vision tower (exposed for stage timings).
    pub fn vision(&self) -> &VisionTower {
        &self.vision
    }

    pub fn dtype(&self) -> DType {
        self.dtype
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Final-norm hidden states (batch, seq, hidden) for every position.
    pub fn forward(&self, inputs: &ModelInputs) -> Result<Tensor, EvaluatorError> {
        self.check_rows(&inputs.input_ids)?;
        let positions = self.positions(inputs)?;
        let rows: Vec<&[u32]> = inputs.input_ids.iter().map(Vec::as_slice).collect();
        let (embeds, deepstack) = self.embed(&rows, inputs)?;
        let rope = Rope::new(&self.cfg.text, &positions, self.dtype, &self.device)?;
        Ok(self.text.forward(&embeds, &rope, deepstack.as_ref())?)
    }

    /// Like [`Self::forward`] for rows that all start with the same `prefix_len` text tokens:
    /// the prefix runs once (batch 1) and every row's remaining tokens attend to its cached
    /// keys / values. Returns hidden states (batch, seq - prefix_len, hidden) of the suffixes.
    pub fn forward_with_prefix(
        &self,
        inputs: &ModelInputs,
        prefix_len: usize,
    ) -> Result<Tensor, EvaluatorError> {
        let s = self.check_rows(&inputs.input_ids)?;
        if prefix_len == 0 || prefix_len >= s {
            return Err(EvaluatorError::input(
                "prefix_len",
                format!("{prefix_len} must lie in 1..{s} (the row length)"),
            ));
        }
        let first = &inputs.input_ids[0][..prefix_len];
        if let Some(bad) = inputs
            .input_ids
            .iter()
            .position(|r| &r[..prefix_len] != first)
        {
            return Err(EvaluatorError::input(
                "input_ids",
                format!("row {bad} does not share the prefix"),
            ));
        }
        if first
            .iter()
            .any(|&id| id == self.cfg.image_token_id || id == self.cfg.video_token_id)
        {
            return Err(EvaluatorError::input(
                "prefix_len",
                "the shared prefix must hold text tokens only",
            ));
        }
        let positions = self.positions(inputs)?;
        let slice = |rows: &[[Vec<i64>; 3]], range: std::ops::Range<usize>| -> Vec<[Vec<i64>; 3]> {
            rows.iter()
                .map(|p| {
                    [
                        p[0][range.clone()].to_vec(),
                        p[1][range.clone()].to_vec(),
                        p[2][range.clone()].to_vec(),
                    ]
                })
                .collect()
        };
        let prefix_rope = Rope::new(
            &self.cfg.text,
            &slice(&positions[..1], 0..prefix_len),
            self.dtype,
            &self.device,
        )?;
        let suffix_rope = Rope::new(
            &self.cfg.text,
            &slice(&positions, prefix_len..s),
            self.dtype,
            &self.device,
        )?;
        let (prefix_embeds, _) = self.embed(&[first], &ModelInputs::default())?;
        let cache = self.text.forward_prefix(&prefix_embeds, &prefix_rope)?;
        let rows: Vec<&[u32]> = inputs.input_ids.iter().map(|r| &r[prefix_len..]).collect();
        let (embeds, deepstack) = self.embed(&rows, inputs)?;
        Ok(self
            .text
            .forward_suffix(&embeds, &suffix_rope, deepstack.as_ref(), &cache)?)
    }

    fn check_rows(&self, rows: &[Vec<u32>]) -> Result<usize, EvaluatorError> {
        let s = rows.first().map_or(0, Vec::len);
        if rows.is_empty() || s == 0 {
            return Err(EvaluatorError::input(
                "input_ids",
                "needs at least one non-empty row",
            ));
        }
        if let Some(bad) = rows.iter().position(|r| r.len() != s) {
            return Err(EvaluatorError::input(
                "input_ids",
                format!(
                    "row {bad} has length {} but row 0 has {s}; pad rows to one length",
                    rows[bad].len()
                ),
            ));
        }
        let vocab = self.cfg.text.vocab_size;
        if let Some(&bad) = rows.iter().flatten().find(|&&id| id as usize >= vocab) {
            return Err(EvaluatorError::input(
                "input_ids",
                format!("token id {bad} is not below vocab_size = {vocab}"),
            ));
        }
        Ok(s)
    }

    fn positions(&self, inputs: &ModelInputs) -> Result<Vec<[Vec<i64>; 3]>, EvaluatorError> {
        rope_index(
            &inputs.input_ids,
            self.cfg.image_token_id,
            self.cfg.video_token_id,
            &inputs.image_grid_thw,
            &inputs.video_grid_thw,
            self.cfg.vision.spatial_merge_size,
        )
    }

    /// Embeddings (rows, seq, hidden) of `rows` with every placeholder replaced by the visual
    /// embeddings of `media`, in order, plus the DeepStack features for those positions.
    fn embed(
        &self,
        rows: &[&[u32]],
        media: &ModelInputs,
    ) -> Result<(Tensor, Option<DeepStackInjection>), EvaluatorError> {
        let b = rows.len();
        let s = rows.first().map_or(0, |r| r.len());
        let image = self.encode(
            media.pixel_values.as_ref(),
            &media.image_grid_thw,
            "pixel_values",
        )?;
        let video = self.encode(
            media.pixel_values_videos.as_ref(),
            &media.video_grid_thw,
            "pixel_values_videos",
        )?;
        let flat: Vec<u32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
        let types = token_types(&flat, self.cfg.image_token_id, self.cfg.video_token_id);
        let n_img = types.iter().filter(|&&t| t == 1).count();
        let n_vid = types.iter().filter(|&&t| t == 2).count();
        let rows_of = |o: &Option<VisionOutput>| o.as_ref().map_or(Ok(0), |o| o.embeds.dim(0));
        let (img_rows, vid_rows) = (rows_of(&image)?, rows_of(&video)?);
        if n_img != img_rows {
            return Err(EvaluatorError::input(
                "pixel_values",
                format!("{img_rows} image embeddings for {n_img} image placeholder tokens"),
            ));
        }
        if n_vid != vid_rows {
            return Err(EvaluatorError::input(
                "pixel_values_videos",
                format!("{vid_rows} video embeddings for {n_vid} video placeholder tokens"),
            ));
        }
        // Gather every position's embedding from [text; image; video] in one index_select.
        let total = b * s;
        let mut gather = Vec::with_capacity(total);
        let mut visual_pos = Vec::with_capacity(n_img + n_vid);
        let mut visual_src = Vec::with_capacity(n_img + n_vid);
        let (mut ki, mut kv) = (0u32, 0u32);
        for (p, &t) in types.iter().enumerate() {
            match t {
                1 => {
                    gather.push(total as u32 + ki);
                    visual_pos.push(p as u32);
                    visual_src.push(ki);
                    ki += 1;
                }
                2 => {
                    gather.push(total as u32 + n_img as u32 + kv);
                    visual_pos.push(p as u32);
                    visual_src.push(n_img as u32 + kv);
                    kv += 1;
                }
                _ => gather.push(p as u32),
            }
        }
        let ids = Tensor::from_vec(flat, total, &self.device)?;
        let mut parts = vec![self.text.embed(&ids)?];
        parts.extend(image.iter().map(|o| o.embeds.clone()));
        parts.extend(video.iter().map(|o| o.embeds.clone()));
        let table = Tensor::cat(&parts, 0)?;
        let gather = Tensor::from_vec(gather, total, &self.device)?;
        let embeds = table
            .index_select(&gather, 0)?
            .reshape((b, s, self.cfg.text.hidden_size))?;
        let deepstack = self.deepstack(image.as_ref(), video.as_ref(), visual_pos, visual_src)?;
        Ok((embeds, deepstack))
    }

    /// LM-head logits of hidden states.
    pub fn logits(&self, hidden: &Tensor) -> Result<Tensor, EvaluatorError> {
        Ok(self.text.logits(hidden)?)
    }

    fn encode(
        &self,
        pixels: Option<&Tensor>,
        grids: &[GridThw],
        field: &str,
    ) -> Result<Option<VisionOutput>, EvaluatorError> {
        match pixels {
            Some(p) => Ok(Some(self.vision.forward(p, grids, field)?)),
            None if grids.is_empty() => Ok(None),
            None => Err(EvaluatorError::input(
                field,
                "grids were given without pixel values",
            )),
        }
    }

    fn deepstack(
        &self,
        image: Option<&VisionOutput>,
        video: Option<&VisionOutput>,
        visual_pos: Vec<u32>,
        visual_src: Vec<u32>,
    ) -> Result<Option<DeepStackInjection>, EvaluatorError> {
        let levels = self.cfg.vision.deepstack_visual_indexes.len();
        if visual_pos.is_empty() || levels == 0 {
            return Ok(None);
        }
        let n = visual_pos.len();
        let src = Tensor::from_vec(visual_src, n, &self.device)?;
        let mut out = Vec::with_capacity(levels);
        for l in 0..levels {
            let parts: Vec<Tensor> = image
                .iter()
                .chain(video.iter())
                .map(|o| o.deepstack[l].clone())
                .collect();
            out.push(Tensor::cat(&parts, 0)?.index_select(&src, 0)?);
        }
        Ok(Some(DeepStackInjection {
            positions: Tensor::from_vec(visual_pos, n, &self.device)?,
            levels: out,
        }))
    }
}
