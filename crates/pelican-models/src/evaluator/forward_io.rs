//! File-level forward pass for `pelican evaluator forward`: read transformers-named inputs from a
//! safetensors file, run the model (optionally with a merged LoRA adapter), write `hidden` and
//! `logits`. This is what parity checks against transformers run on.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};

use super::error::EvaluatorError;
use super::lora::{LoraAdapter, LoraReport};
use super::model::{ModelInputs, Qwen3VlModel};
use super::vision::GridThw;

/// What [`forward_files`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct ForwardSummary {
    /// Sequence length of the single input row.
    pub seq_len: usize,
    /// Hidden size written to `hidden`.
    pub hidden_size: usize,
    /// Vocabulary size written to `logits`.
    pub vocab_size: usize,
    /// Modules patched by the adapter, if one was given.
    pub lora: Option<LoraReport>,
}

fn grids(t: &Tensor, field: &str) -> Result<Vec<GridThw>, EvaluatorError> {
    let rows: Vec<Vec<i64>> = t
        .to_dtype(DType::I64)
        .and_then(|t| t.to_vec2())
        .map_err(|_| {
            EvaluatorError::input(
                field,
                format!("must be an integer [N, 3] tensor, got {:?}", t.dims()),
            )
        })?;
    rows.into_iter()
        .map(|r| {
            if r.len() != 3 || r.iter().any(|&x| x <= 0) {
                return Err(EvaluatorError::input(
                    field,
                    format!("row {r:?} must hold 3 positive entries"),
                ));
            }
            Ok([r[0] as usize, r[1] as usize, r[2] as usize])
        })
        .collect()
}

/// Builds [`ModelInputs`] from tensors named as transformers names them: `input_ids` [B, S]
/// (integer), optional `pixel_values` + `image_grid_thw`, optional `pixel_values_videos` +
/// `video_grid_thw`.
pub fn inputs_from_tensors(t: &HashMap<String, Tensor>) -> Result<ModelInputs, EvaluatorError> {
    let ids = t
        .get("input_ids")
        .ok_or_else(|| EvaluatorError::input("input_ids", "missing"))?;
    let rows: Vec<Vec<i64>> = ids
        .to_dtype(DType::I64)
        .and_then(|t| t.to_vec2())
        .map_err(|_| {
            EvaluatorError::input(
                "input_ids",
                format!("must be an integer [B, S] tensor, got {:?}", ids.dims()),
            )
        })?;
    let input_ids = rows
        .into_iter()
        .map(|r| {
            r.into_iter()
                .map(|id| {
                    u32::try_from(id).map_err(|_| {
                        EvaluatorError::input("input_ids", format!("token id {id} out of range"))
                    })
                })
                .collect::<Result<Vec<u32>, _>>()
        })
        .collect::<Result<Vec<_>, _>>()?;
    let pair = |pix: &str, grid: &str| -> Result<(Option<Tensor>, Vec<GridThw>), EvaluatorError> {
        match (t.get(pix), t.get(grid)) {
            (Some(p), Some(g)) => Ok((Some(p.to_dtype(DType::F32)?), grids(g, grid)?)),
            (None, None) => Ok((None, Vec::new())),
            (Some(_), None) => Err(EvaluatorError::input(
                grid,
                format!("missing while {pix} is present"),
            )),
            (None, Some(_)) => Err(EvaluatorError::input(
                pix,
                format!("missing while {grid} is present"),
            )),
        }
    };
    let (pixel_values, image_grid_thw) = pair("pixel_values", "image_grid_thw")?;
    let (pixel_values_videos, video_grid_thw) = pair("pixel_values_videos", "video_grid_thw")?;
    Ok(ModelInputs {
        input_ids,
        pixel_values,
        image_grid_thw,
        pixel_values_videos,
        video_grid_thw,
    })
}

/// Reads a safetensors file of transformers-named inputs.
pub fn read_inputs(path: &Path) -> Result<ModelInputs, EvaluatorError> {
    let t =
        candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| EvaluatorError::Input {
            field: path.display().to_string(),
            reason: e.to_string(),
        })?;
    inputs_from_tensors(&t)
}

/// `pelican evaluator forward`: loads `model_dir` (plus `adapter_dir`), runs `inputs` (one row)
/// and writes `hidden` f32 [1, S, D] and `logits` f32 [1, S, V] to `out`.
pub fn forward_files(
    model_dir: &Path,
    adapter_dir: Option<&Path>,
    inputs: &Path,
    out: &Path,
    dtype: DType,
    device: &Device,
) -> Result<ForwardSummary, EvaluatorError> {
    let adapter = adapter_dir.map(LoraAdapter::load).transpose()?;
    let (model, lora) = Qwen3VlModel::load(model_dir, adapter.as_ref(), dtype, device)?;
    let inputs = read_inputs(inputs)?;
    if inputs.input_ids.len() != 1 {
        return Err(EvaluatorError::input(
            "input_ids",
            format!("forward takes one row, got {}", inputs.input_ids.len()),
        ));
    }
    let hidden = model.forward(&inputs)?;
    let logits = model.logits(&hidden)?.to_dtype(DType::F32)?;
    let hidden = hidden.to_dtype(DType::F32)?;
    let (_, seq_len, hidden_size) = hidden.dims3()?;
    let vocab_size = logits.dim(2)?;
    let mut map = HashMap::new();
    map.insert("hidden".to_string(), hidden.to_device(&Device::Cpu)?);
    map.insert("logits".to_string(), logits.to_device(&Device::Cpu)?);
    candle_core::safetensors::save(&map, out).map_err(|e| EvaluatorError::Io {
        path: out.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    })?;
    Ok(ForwardSummary {
        seq_len,
        hidden_size,
        vocab_size,
        lora,
    })
}
