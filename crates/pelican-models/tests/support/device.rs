//! The device of the parity tests (included by the shared test modules with `#[path]`).

use candle_core::Device;

/// The device the parity tests run on: the CPU, or `cuda:N` given in `PELICAN_TEST_DEVICE` to a
/// CUDA build (tools/gpu/check.sh runs the same fixtures on a GPU this way). A value the build
/// cannot open fails the test instead of falling back to the CPU.
pub fn test_device() -> Device {
    match std::env::var("PELICAN_TEST_DEVICE").as_deref() {
        Err(_) | Ok("") | Ok("cpu") => Device::Cpu,
        Ok(spec) => {
            let ordinal = spec
                .strip_prefix("cuda:")
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("PELICAN_TEST_DEVICE={spec}: expected cpu or cuda:N"));
            Device::new_cuda(ordinal).unwrap_or_else(|e| panic!("PELICAN_TEST_DEVICE={spec}: {e}"))
        }
    }
}
