//! Evaluator.ScoreRollouts: wire bytes -> `ScoreRolloutsRequest` -> frames decoded (PNG, JPEG,
//! raw) within the decode budget -> `ValidScoreRollouts`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pelican_proto::v1;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Ok(request) = v1::ScoreRolloutsRequest::decode(data) else {
        return;
    };
    let _ = pelican_server::services::evaluator::score_request(request);
});
