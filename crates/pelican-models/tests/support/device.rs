//! The device of the parity tests and of the side-by-side bench (included with `#[path]` by
//! the shared test modules and by pelican-train's `side_by_side` bench), so that
//! tools/gpu/check.sh can run both on a GPU build.
#![allow(dead_code)]

use candle_core::Device;

/// `cpu` or `cuda:N`, opened; an error names the spec and why (a CPU build cannot open
/// `cuda:N`).
pub fn parse_device(spec: &str) -> Result<Device, String> {
    match spec {
        "" | "cpu" => Ok(Device::Cpu),
        _ => {
            let ordinal = spec
                .strip_prefix("cuda:")
                .and_then(|n| n.parse().ok())
                .ok_or_else(|| format!("{spec}: expected cpu or cuda:N"))?;
            Device::new_cuda(ordinal).map_err(|e| format!("{spec}: {e}"))
        }
    }
}

/// The device the parity tests run on: the CPU, or `cuda:N` given in `PELICAN_TEST_DEVICE` to a
/// CUDA build. A value the build cannot open fails the test instead of falling back to the CPU.
pub fn test_device() -> Device {
    let spec = std::env::var("PELICAN_TEST_DEVICE").unwrap_or_default();
    parse_device(&spec).unwrap_or_else(|e| panic!("PELICAN_TEST_DEVICE={e}"))
}
