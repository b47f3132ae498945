//! Selection.SelectAction: wire bytes -> `SelectActionRequest` -> `ValidSelectAction` (judge
//! settings, rollout part, rule, budget, interpolation) and the response options.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pelican_fuzz::EMBODIMENTS;
use pelican_proto::v1;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Ok(request) = v1::SelectActionRequest::decode(data) else {
        return;
    };
    let _ = pelican_server::services::selection::select_request(&EMBODIMENTS, request);
});
