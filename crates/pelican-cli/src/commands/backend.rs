//! `--device` / `--dtype` of the commands that build model backends (docs/ARCHITECTURE.md,
//! "Backends"): resolved before any long work, so a device or dtype this build lacks fails at
//! once with the engine's reason, and read from a training config's `device` / `dtype` keys.

use candle_core::{DType, Device};
use pelican_engine::EngineError;
use pelican_engine::backend::BackendConfig;
use pelican_engine::components::Component;

use crate::cli::BackendArgs;
use crate::error::CliError;

/// Fails now, naming the device or dtype, when this build cannot run `component` on `config`.
pub fn check(config: &BackendConfig, component: Component) -> Result<(), CliError> {
    config.resolve(component)?;
    Ok(())
}

/// The candle device a trainer runs on: `config` resolved (training runs in f32, so another
/// dtype is refused by name).
pub fn training_device(config: &BackendConfig, component: Component) -> Result<Device, CliError> {
    let (device, dtype) = config.resolve(component)?;
    if dtype != DType::F32 {
        return Err(EngineError::Unavailable {
            component,
            reason: format!("training runs in f32, not {}", config.dtype),
        }
        .into());
    }
    Ok(device)
}

/// Removes the `device` / `dtype` keys from a training config (JSON object) and parses them, so
/// the trainer's own settings parse as before.
pub fn take_config_keys(value: &mut serde_json::Value) -> Result<BackendArgs, String> {
    let Some(object) = value.as_object_mut() else {
        return Ok(BackendArgs::default());
    };
    let mut take = |key: &str| -> Result<Option<String>, String> {
        match object.remove(key) {
            None => Ok(None),
            Some(serde_json::Value::String(s)) => Ok(Some(s)),
            Some(other) => Err(format!("`{key}` must be a string, got {other}")),
        }
    };
    let device = take("device")?;
    let dtype = take("dtype")?;
    Ok(BackendArgs {
        device: device
            .map(|s| s.parse())
            .transpose()
            .map_err(|e| format!("`device`: {e}"))?,
        dtype: dtype
            .map(|s| s.parse())
            .transpose()
            .map_err(|e| format!("`dtype`: {e}"))?,
    })
}

#[cfg(test)]
mod tests {
    use pelican_engine::backend::{DTypeSpec, DeviceSpec};

    use super::*;

    #[test]
    fn config_keys_are_taken_and_flags_win() {
        let mut v = serde_json::json!({"steps": 3, "device": "cuda:1", "dtype": "f32"});
        let file = take_config_keys(&mut v).unwrap();
        assert_eq!(v, serde_json::json!({"steps": 3}));
        assert_eq!(file.device, Some(DeviceSpec::Cuda(1)));
        let none = BackendArgs::default();
        assert_eq!(none.over(&file).device, DeviceSpec::Cuda(1));
        let flag = BackendArgs {
            device: Some(DeviceSpec::Cpu),
            dtype: None,
        };
        assert_eq!(flag.over(&file).device, DeviceSpec::Cpu);
        assert_eq!(flag.over(&file).dtype, DTypeSpec::F32);
        assert_eq!(none.config(), BackendConfig::default());
        let mut bad = serde_json::json!({"device": "tpu"});
        assert!(take_config_keys(&mut bad).unwrap_err().contains("`device`"));
        let mut bad = serde_json::json!({"dtype": 16});
        assert!(take_config_keys(&mut bad).unwrap_err().contains("string"));
    }

    #[test]
    fn training_refuses_what_the_build_lacks() {
        let cpu = BackendConfig::default();
        assert!(
            training_device(&cpu, Component::WorldModel)
                .unwrap()
                .is_cpu()
        );
        let half = BackendConfig {
            device: DeviceSpec::Cpu,
            dtype: DTypeSpec::Bf16,
        };
        let err = training_device(&half, Component::Evaluator)
            .unwrap_err()
            .to_string();
        assert!(err.contains("bf16"), "{err}");
    }
}
