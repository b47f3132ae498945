//! The Wan2.1 VAE port against diffusers `AutoencoderKLWan` (fixtures from
//! `tools/fixtures/world_model/gen_wan_vae_fixtures.py`, torch CPU float32).
#![cfg(feature = "world-model")]

use std::path::PathBuf;

use candle_core::Device;
use pelican_models::tokenizer::{VideoTokenizer, WanVae};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/world_model")
}

fn max_abs(a: &candle_core::Tensor, b: &candle_core::Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

#[test]
fn wan_vae_matches_diffusers_on_a_tiny_random_config() {
    let dev = Device::Cpu;
    let vae = WanVae::load(&fixtures().join("wan_vae_tiny"), &dev).expect("load diffusers folder");
    let io = candle_core::safetensors::load(fixtures().join("wan_vae_tiny_io.safetensors"), &dev)
        .expect("io");
    let mu = vae.encode_mean(&io["video"]).expect("encode");
    let e = max_abs(&mu, &io["mu"]);
    println!("encoder mean: max abs error {e:.2e} vs diffusers");
    assert!(e <= 1e-4, "encoder mean differs from diffusers by {e}");
    let dec = vae.decode_raw(&io["z"]).expect("decode");
    let e = max_abs(&dec, &io["decoded"]);
    println!("decoder: max abs error {e:.2e} vs diffusers");
    assert!(e <= 1e-4, "decoder differs from diffusers by {e}");
    // The normalised tokenizer interface inverts its own normalisation.
    let z = vae.encode(&io["video"]).expect("encode");
    assert_eq!(z.dims(), &[1, 4, 3, 2, 2]);
    let cfg = vae.config();
    let m0 = cfg.latents_mean[0];
    let s0 = cfg.latents_std[0];
    let want = ((mu.narrow(1, 0, 1).unwrap() - f64::from(m0)).unwrap() / f64::from(s0)).unwrap();
    assert!(max_abs(&z.narrow(1, 0, 1).unwrap(), &want) < 1e-6);
}

#[test]
fn wan_vae_rejects_bad_inputs() {
    let vae = WanVae::load(&fixtures().join("wan_vae_tiny"), &Device::Cpu).expect("load");
    let bad = candle_core::Tensor::zeros((1, 3, 8, 16, 16), candle_core::DType::F32, &Device::Cpu)
        .unwrap();
    let err = vae.encode(&bad).unwrap_err().to_string();
    assert!(err.contains("8 frames"), "{err}");
    let missing = vae_dir_without_weights();
    assert!(WanVae::load(missing.path(), &Device::Cpu).is_err());
}

fn vae_dir_without_weights() -> tempfile::TempDir {
    let d = tempfile::tempdir().unwrap();
    std::fs::copy(
        fixtures().join("wan_vae_tiny/config.json"),
        d.path().join("config.json"),
    )
    .unwrap();
    d
}
