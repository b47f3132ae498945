//! Rollouts.GenerateRollouts: wire bytes -> `GenerateRolloutsRequest` -> `ValidGenerateRollouts`
//! (frame decoding, robot, camera, trajectories, pixel budget) and the output format.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pelican_fuzz::EMBODIMENTS;
use pelican_proto::v1;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Ok(request) = v1::GenerateRolloutsRequest::decode(data) else {
        return;
    };
    let _ = pelican_server::services::rollouts::rollouts_request(&EMBODIMENTS, request);
});
