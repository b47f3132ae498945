//! Embodiments.DescribeRobot: wire bytes -> `DescribeRobotRequest` -> a registry robot (names
//! are looked up, never used as paths) -> its wire description.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pelican_engine::validation::FieldPath;
use pelican_fuzz::EMBODIMENTS;
use pelican_proto::v1;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Ok(v1::DescribeRobotRequest { robot }) = v1::DescribeRobotRequest::decode(data) else {
        return;
    };
    if let Ok(found) = pelican_server::services::embodiments::robot(
        &EMBODIMENTS,
        &FieldPath::root("robot"),
        &robot,
    ) {
        let _ = pelican_server::convert::robot_description(found);
    }
});
