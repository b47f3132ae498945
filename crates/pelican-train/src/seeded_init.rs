//! Seeded initialisation of candle variables: candle's CPU device cannot be seeded, so a
//! `VarMap` fills new variables from an unseeded generator. This backend draws each variable
//! from a ChaCha stream keyed by the run's seed and the variable's name, so the same seed gives
//! the same network whatever order its layers are built in.

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::{Init, VarBuilder, VarMap, var_builder::SimpleBackend};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, Uniform};

struct SeededVarMap {
    varmap: VarMap,
    seed: u64,
}

/// FNV-1a: a hash that is stable across Rust versions (unlike `DefaultHasher`).
fn fnv1a(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn draw(shape: &Shape, init: Init, rng: &mut ChaCha8Rng, device: &Device) -> Result<Tensor> {
    let n = shape.elem_count();
    let values: Vec<f32> = match init {
        Init::Const(v) => vec![v as f32; n],
        Init::Randn { mean, stdev } => {
            let normal = Normal::new(mean, stdev)
                .map_err(|e| candle_core::Error::Msg(format!("normal init: {e}")))?;
            (0..n).map(|_| normal.sample(rng) as f32).collect()
        }
        Init::Uniform { lo, up } => {
            let uniform = Uniform::new(lo, up)
                .map_err(|e| candle_core::Error::Msg(format!("uniform init: {e}")))?;
            (0..n).map(|_| uniform.sample(rng) as f32).collect()
        }
        Init::Kaiming { .. } => {
            candle_core::bail!("seeded init: Kaiming hints are not supported, use Randn")
        }
    };
    Tensor::from_vec(values, shape.clone(), device)
}

impl SimpleBackend for SeededVarMap {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut data = self
            .varmap
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
        if let Some(var) = data.get(name) {
            if var.shape() != &s {
                candle_core::bail!("variable {name}: shape {:?}, asked {s:?}", var.shape());
            }
            return Ok(var.as_tensor().clone());
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ fnv1a(name));
        let var = Var::from_tensor(&draw(&s, h, &mut rng, dev)?.to_dtype(dtype)?)?;
        let tensor = var.as_tensor().clone();
        data.insert(name.to_string(), var);
        Ok(tensor)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        candle_core::bail!("seeded init: variable {name} needs a shape and an init")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.varmap
            .data()
            .lock()
            .is_ok_and(|d| d.contains_key(name))
    }
}

/// A `VarBuilder` whose new variables land in `varmap`, drawn from `seed`.
pub fn seeded_var_builder(varmap: &VarMap, seed: u64, device: &Device) -> VarBuilder<'static> {
    let backend: Box<dyn SimpleBackend> = Box::new(SeededVarMap {
        varmap: varmap.clone(),
        seed,
    });
    VarBuilder::from_backend(backend, DType::F32, device.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_and_name_give_the_same_values() -> Result<()> {
        let dev = Device::Cpu;
        let init = Init::Randn {
            mean: 0.0,
            stdev: 1.0,
        };
        let (a, b, c) = (VarMap::new(), VarMap::new(), VarMap::new());
        let ta = seeded_var_builder(&a, 7, &dev).get_with_hints((3, 4), "w", init)?;
        let tb = seeded_var_builder(&b, 7, &dev).get_with_hints((3, 4), "w", init)?;
        let tc = seeded_var_builder(&c, 8, &dev).get_with_hints((3, 4), "w", init)?;
        assert_eq!(ta.to_vec2::<f32>()?, tb.to_vec2::<f32>()?);
        assert_ne!(ta.to_vec2::<f32>()?, tc.to_vec2::<f32>()?);
        assert_eq!(a.all_vars().len(), 1);
        Ok(())
    }
}
