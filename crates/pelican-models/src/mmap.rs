//! Reading safetensors files through a memory map (docs/ARCHITECTURE.md, "Backends"): the
//! tensors are copied straight from the mapped pages onto the device, so loading a model holds
//! its weights once instead of the whole file in a buffer plus the tensors made from it.

use std::collections::HashMap;
use std::path::Path;

use candle_core::safetensors::{Load, MmapedSafetensors};
use candle_core::{Device, Result, Tensor};

/// Every tensor of one safetensors file, on `device` in the file's dtypes.
pub fn load_mmaped(path: &Path, device: &Device) -> Result<HashMap<String, Tensor>> {
    // SAFETY: the map is read only while this function runs and dropped before it returns
    // (each tensor is copied out of it). A file truncated by another process during that window
    // would fault the reader; model folders are written once and replaced, not truncated in
    // place, which is the contract under which candle's own `VarMap::load` maps files too.
    #[allow(unsafe_code)]
    let file = unsafe { MmapedSafetensors::new(path)? };
    file.tensors()
        .into_iter()
        .map(|(name, view)| Ok((name, view.load(device)?)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_what_candle_wrote() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        let a = Tensor::arange(0f32, 6.0, &Device::Cpu)
            .unwrap()
            .reshape((2, 3))
            .unwrap();
        let b = Tensor::new(&[7u32, 8], &Device::Cpu).unwrap();
        let map: HashMap<String, Tensor> = [("a".to_string(), a.clone()), ("b".to_string(), b)]
            .into_iter()
            .collect();
        candle_core::safetensors::save(&map, &path).unwrap();
        let back = load_mmaped(&path, &Device::Cpu).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(
            back["a"].to_vec2::<f32>().unwrap(),
            a.to_vec2::<f32>().unwrap()
        );
        assert_eq!(back["b"].to_vec1::<u32>().unwrap(), vec![7, 8]);
        assert!(load_mmaped(&dir.path().join("missing"), &Device::Cpu).is_err());
    }
}
