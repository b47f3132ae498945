//! Where and in which precision a backend runs: a [`BackendConfig`] of a [`DeviceSpec`]
//! (`cpu`, `cuda:N`, `metal`) and a [`DTypeSpec`] (`f32`, `bf16`, `f16`), parsed from the
//! strings a command line or a config file gives. This build runs `cpu` / `f32`; the others
//! parse, so a config names them today, and are refused when a backend starts, with the reason
//! (docs/ARCHITECTURE.md, "Backends").

use std::fmt;
use std::str::FromStr;

use candle_core::{DType, Device};

use crate::components::Component;
use crate::error::EngineError;

/// A compute device.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub enum DeviceSpec {
    /// The host CPU.
    #[default]
    Cpu,
    /// CUDA device number N.
    Cuda(usize),
    /// The Apple GPU.
    Metal,
}

/// A floating-point precision for weights and activations.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub enum DTypeSpec {
    /// 32-bit IEEE float (the reference numerics).
    #[default]
    F32,
    /// bfloat16.
    Bf16,
    /// IEEE half.
    F16,
}

/// How one backend runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct BackendConfig {
    pub device: DeviceSpec,
    pub dtype: DTypeSpec,
}

/// A device or dtype string that names none.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{given}` is not a {what}; expected {expected}")]
pub struct ParseSpecError {
    what: &'static str,
    given: String,
    expected: &'static str,
}

impl FromStr for DeviceSpec {
    type Err = ParseSpecError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let error = || ParseSpecError {
            what: "device",
            given: s.to_string(),
            expected: "`cpu`, `cuda:N` or `metal`",
        };
        match s {
            "cpu" => Ok(Self::Cpu),
            "metal" => Ok(Self::Metal),
            "cuda" => Ok(Self::Cuda(0)),
            other => other
                .strip_prefix("cuda:")
                .and_then(|n| n.parse().ok())
                .map(Self::Cuda)
                .ok_or_else(error),
        }
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Cpu => f.write_str("cpu"),
            Self::Cuda(n) => write!(f, "cuda:{n}"),
            Self::Metal => f.write_str("metal"),
        }
    }
}

impl FromStr for DTypeSpec {
    type Err = ParseSpecError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "f32" => Ok(Self::F32),
            "bf16" => Ok(Self::Bf16),
            "f16" => Ok(Self::F16),
            _ => Err(ParseSpecError {
                what: "dtype",
                given: s.to_string(),
                expected: "`f32`, `bf16` or `f16`",
            }),
        }
    }
}

impl fmt::Display for DTypeSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
            Self::F16 => "f16",
        })
    }
}

impl fmt::Display for BackendConfig {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.device, self.dtype)
    }
}

impl BackendConfig {
    /// The candle device and dtype, or `Unavailable` naming what this build lacks.
    pub fn resolve(&self, component: Component) -> Result<(Device, DType), EngineError> {
        let unavailable = |reason: String| EngineError::Unavailable { component, reason };
        let device = match self.device {
            DeviceSpec::Cpu => Device::Cpu,
            DeviceSpec::Cuda(n) if candle_core::utils::cuda_is_available() => {
                Device::new_cuda(n).map_err(|e| unavailable(format!("device cuda:{n}: {e}")))?
            }
            DeviceSpec::Cuda(n) => {
                return Err(unavailable(format!(
                    "device cuda:{n}: this build was not built with CUDA support"
                )));
            }
            DeviceSpec::Metal if candle_core::utils::metal_is_available() => {
                Device::new_metal(0).map_err(|e| unavailable(format!("device metal: {e}")))?
            }
            DeviceSpec::Metal => {
                return Err(unavailable(
                    "device metal: this build was not built with Metal support".into(),
                ));
            }
        };
        let dtype = match self.dtype {
            DTypeSpec::F32 => DType::F32,
            other @ (DTypeSpec::Bf16 | DTypeSpec::F16) if device.is_cpu() => {
                // Measured: docs/benchmarks.md, "bf16 on CPU".
                return Err(unavailable(format!(
                    "dtype {other} is not offered on cpu: candle's reduced-precision CPU GEMM \
                     measured 1.5-2x slower than f32 here (docs/benchmarks.md); the models run \
                     in f32"
                )));
            }
            other @ (DTypeSpec::Bf16 | DTypeSpec::F16) => {
                return Err(unavailable(format!(
                    "dtype {other} is not supported yet: the models run in f32"
                )));
            }
        };
        Ok((device, dtype))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_devices_and_dtypes() {
        assert_eq!("cpu".parse(), Ok(DeviceSpec::Cpu));
        assert_eq!("cuda:1".parse(), Ok(DeviceSpec::Cuda(1)));
        assert_eq!("cuda".parse(), Ok(DeviceSpec::Cuda(0)));
        assert_eq!("metal".parse(), Ok(DeviceSpec::Metal));
        assert!("cuda:x".parse::<DeviceSpec>().is_err());
        assert!(
            "tpu"
                .parse::<DeviceSpec>()
                .unwrap_err()
                .to_string()
                .contains("`cpu`")
        );
        assert_eq!("bf16".parse(), Ok(DTypeSpec::Bf16));
        assert!("f64".parse::<DTypeSpec>().is_err());
        for s in ["cpu", "cuda:3", "metal"] {
            assert_eq!(s.parse::<DeviceSpec>().unwrap().to_string(), s);
        }
    }

    #[test]
    fn only_cpu_f32_resolves_in_this_build() {
        let (device, dtype) = BackendConfig::default()
            .resolve(Component::WorldModel)
            .unwrap();
        assert!(device.is_cpu());
        assert_eq!(dtype, DType::F32);
        let half = BackendConfig {
            device: DeviceSpec::Cpu,
            dtype: DTypeSpec::F16,
        };
        let err = half.resolve(Component::Evaluator).unwrap_err().to_string();
        assert!(err.contains("f16") && err.contains("slower"), "{err}");
        if !candle_core::utils::cuda_is_available() {
            let gpu = BackendConfig {
                device: DeviceSpec::Cuda(0),
                dtype: DTypeSpec::F32,
            };
            let err = gpu.resolve(Component::WorldModel).unwrap_err().to_string();
            assert!(err.contains("not built with CUDA"), "{err}");
        }
    }
}
