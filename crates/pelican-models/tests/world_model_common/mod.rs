//! Shared helpers of the world-model integration tests (included with `mod`).
#![allow(dead_code)]

use candle_core::{Device, Tensor};
use pelican_models::world_model::flow::randn;
use pelican_models::world_model::{ActionConditions, DitConfig, Params, TextInput, WorldModel};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub fn tiny_model(seed: u64) -> WorldModel {
    let params = Params::new(seed, &Device::Cpu);
    WorldModel::new(&DitConfig::tiny(), &params).expect("tiny model builds")
}

/// Add `N(0, std)` noise to every trainable parameter, so that zero-initialised pathways
/// (FiLM heads, context projections, AdaLN second linears) become active, as after training.
pub fn perturb_all(model: &WorldModel, std: f64, seed: u64) {
    let mut r = rng(seed);
    let data = model.params().varmap().data().lock().expect("varmap");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let noise = randn(&mut r, var.dims(), &Device::Cpu).expect("noise");
        let v = (var.as_tensor() + noise.affine(std, 0.0).expect("scale")).expect("add");
        var.set(&v).expect("set");
    }
}

/// Set every parameter whose name contains one of `needles` to `N(0, std)`.
pub fn perturb_matching(model: &WorldModel, needles: &[&str], std: f64, seed: u64) -> usize {
    let mut r = rng(seed);
    let data = model.params().varmap().data().lock().expect("varmap");
    let mut names: Vec<&String> = data
        .keys()
        .filter(|n| needles.iter().any(|s| n.contains(s)))
        .collect();
    names.sort();
    for name in &names {
        let var = &data[*name];
        let noise = randn(&mut r, var.dims(), &Device::Cpu).expect("noise");
        var.set(&noise.affine(std, 0.0).expect("scale"))
            .expect("set");
    }
    names.len()
}

pub struct Clip {
    pub latents: Tensor,
    pub actions: ActionConditions,
    pub text: TextInput,
}

/// A random clip for the tiny config: `t_lat` latent frames of `h x w`, batch `b`.
pub fn random_clip(b: usize, t_lat: usize, h: usize, w: usize, seed: u64) -> Clip {
    let cfg = DitConfig::tiny();
    let c = cfg.latent_channels;
    let a = cfg.action.as_ref().map(|a| a.action_dim).unwrap_or(1);
    let frames = 1 + 4 * (t_lat - 1);
    let mut r = rng(seed);
    let dev = Device::Cpu;
    Clip {
        latents: randn(&mut r, &[b, c, t_lat, h, w], &dev).expect("latents"),
        actions: ActionConditions {
            values: Some(randn(&mut r, &[b, frames, a], &dev).expect("values")),
            video_latents: Some(randn(&mut r, &[b, c, t_lat, h, w], &dev).expect("video")),
        },
        text: TextInput::Tasks((0..b as u32).map(|i| i % 3).collect()),
    }
}

pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    let on_cpu = |t: &Tensor| t.to_device(&Device::Cpu).expect("to cpu");
    max_abs(&(on_cpu(a) - on_cpu(b)).expect("sub"))
}

/// Largest absolute value of an f32 tensor.
pub fn max_abs(t: &Tensor) -> f32 {
    t.abs()
        .expect("abs")
        .flatten_all()
        .expect("flat")
        .max(0)
        .expect("max")
        .to_scalar::<f32>()
        .expect("scalar")
}

#[path = "../support/device.rs"]
mod device;
#[allow(unused_imports)] // not every test file that includes this module runs on a device
pub use device::test_device;
