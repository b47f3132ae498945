//! Helpers shared by the evaluator test files (`mod evaluator_common;`).
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Tensor};
use pelican_models::evaluator::RgbFrame;

/// Every processed input of the fixtures (`inputs_{case}.safetensors`).
pub const CASES: [&str; 6] = [
    "text",
    "image",
    "video",
    "image_video",
    "resized",
    "scoring",
];

/// The committed fixtures of tools/fixtures/evaluator/gen_qwen3vl_fixtures.py.
pub fn fixtures() -> PathBuf {
    // `CARGO_MANIFEST_DIR` at run time where set (cargo test sets it; tools/gpu/check.sh sets
    // it for test binaries built on another machine), else where this was compiled.
    let crate_dir = std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")), PathBuf::from);
    crate_dir.join("tests/fixtures/evaluator")
}

/// Loads a fixture safetensors file.
pub fn load(rel: &str) -> HashMap<String, Tensor> {
    let path = fixtures().join(rel);
    candle_core::safetensors::load(&path, &Device::Cpu).unwrap_or_else(|e| panic!("{path:?}: {e}"))
}

/// Largest absolute element-wise difference.
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let on_cpu = |t: &Tensor| t.to_device(&Device::Cpu).expect("to cpu");
    (on_cpu(a) - on_cpu(b))
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar()
        .unwrap()
}

/// An (h, w, 3) u8 tensor as a frame.
pub fn frame(t: &Tensor) -> RgbFrame {
    let (h, w, _) = t.dims3().unwrap();
    RgbFrame::new(w, h, t.flatten_all().unwrap().to_vec1::<u8>().unwrap()).unwrap()
}

/// `inputs.json`: messages, rendered text and frame indices of every fixture input.
pub fn spec() -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fixtures().join("inputs.json")).unwrap()).unwrap()
}

#[path = "../support/device.rs"]
mod device;
#[allow(unused_imports)] // not every test file that includes this module runs on a device
pub use device::test_device;
