//! safetensors files written the way transformers and peft write them (with the
//! `{"format": "pt"}` header metadata that `transformers` checks), and raw reads.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Tensor};
use safetensors::Dtype;
use safetensors::tensor::TensorView;

use super::error::{Result, ckpt_err};

/// One tensor to write: dtype, shape and little-endian bytes.
pub(crate) struct RawTensor {
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub bytes: Vec<u8>,
}

impl RawTensor {
    /// An f32 tensor's bytes (converted to f32 first).
    pub fn from_tensor(t: &Tensor) -> Result<Self> {
        let values: Vec<f32> = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1()?;
        Ok(Self {
            dtype: Dtype::F32,
            shape: t.dims().to_vec(),
            bytes: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        })
    }
}

/// Writes `tensors` to `path` with `{"format": "pt"}` metadata.
pub(crate) fn write(tensors: &BTreeMap<String, RawTensor>, path: &Path) -> Result<()> {
    let views = tensors
        .iter()
        .map(|(k, t)| {
            TensorView::new(t.dtype, t.shape.clone(), &t.bytes)
                .map(|v| (k.clone(), v))
                .map_err(|e| ckpt_err(path, format!("tensor {k}: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let meta = HashMap::from([("format".to_string(), "pt".to_string())]);
    safetensors::serialize_to_file(views, Some(meta), path)
        .map_err(|e| ckpt_err(path, e.to_string()))
}

/// Writes f32 tensors by name.
pub(crate) fn write_f32(tensors: &BTreeMap<String, Tensor>, path: &Path) -> Result<()> {
    let raw = tensors
        .iter()
        .map(|(k, t)| Ok((k.clone(), RawTensor::from_tensor(t)?)))
        .collect::<Result<BTreeMap<_, _>>>()?;
    write(&raw, path)
}

/// Reads every tensor of a safetensors file onto the CPU.
pub(crate) fn read(path: &Path) -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(path, &candle_core::Device::Cpu)
        .map_err(|e| ckpt_err(path, e.to_string()))
}
