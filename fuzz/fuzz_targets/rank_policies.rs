//! Evaluation.RankPolicies: wire bytes -> `RankPoliciesRequest` -> `ValidRankPolicies`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pelican_proto::v1;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Ok(request) = v1::RankPoliciesRequest::decode(data) else {
        return;
    };
    let _ = pelican_server::convert::rank_request(request);
});
