//! Embodiments.RenderActionVideo: wire bytes -> `RenderActionVideoRequest` -> `ValidRender`
//! (robot, camera, trajectory, overlay image decoding, rendered size); small valid requests
//! are also rendered and encoded, so projection and rasterisation see fuzzed cameras and rows.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pelican_fuzz::EMBODIMENTS;
use pelican_proto::v1;
use pelican_server::services::embodiments::{render, render_request};
use prost::Message;

/// Largest video rendered per input (rows x width x height), to keep executions fast.
const MAX_PIXELS: u64 = 64 * 64 * 8;

fuzz_target!(|data: &[u8]| {
    let Ok(request) = v1::RenderActionVideoRequest::decode(data) else {
        return;
    };
    let small = match render_request(&EMBODIMENTS, request.clone()) {
        Ok(valid) => valid.pixels() <= MAX_PIXELS,
        Err(_) => return,
    };
    if small {
        let _ = render(&EMBODIMENTS, request);
    }
});
