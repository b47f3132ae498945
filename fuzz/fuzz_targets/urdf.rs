//! URDF parsing: arbitrary text -> `KinematicModel::from_urdf_str` (urdf-rs XML parsing, tree
//! building, joint and limit checks), then forward kinematics at the zero configuration of
//! every model that parses.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pelican_embodiment::KinematicModel;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(model) = KinematicModel::from_urdf_str(text) {
        let zeros = vec![0.0; model.dof()];
        let _ = model.forward(&zeros);
    }
});
