//! The robot a mapping file names (docs/lerobot.md, "Mapping file"): `robot = "ur5e"`, a robot
//! of the registry with its own Psi and cameras, or `urdf = "arm.urdf"`, a URDF shipped with
//! the dataset. A URDF carries no Psi, so it is built from the mapping itself: the element of
//! `actions` mapped to a slot names the URDF joint that fills that slot. Its arm and hand
//! joints fill their side's slots from the first on (as a registry entry lists them), its
//! gripper joint opens from its lower limit (closed) to its upper limit (open), and every
//! actuated joint of the URDF needs a slot, so Psi is invertible. A URDF robot has no registry
//! cameras: its camera is the mapping's `intrinsics` and `extrinsics`.

use std::collections::BTreeMap;
use std::path::Path;

use pelican_data::lerobot::mapping::ColumnMap;
use pelican_data::lerobot::{Mapping, slot_index, slot_name};
use pelican_embodiment::layout::{
    ARM_SLOTS, GRIPPER_OFFSET, GripperSpec, HAND_OFFSET, HAND_SLOTS, SIDE_DIM, SideSpec,
};
use pelican_embodiment::registry::RegistryEntry;
use pelican_embodiment::{KinematicModel, Registry, Robot, Side};

use super::{Result, input};

/// Prefix of the robot name an import of a `urdf` mapping records in its manifest
/// (`urdf:<the URDF's robot name>`), so that it never passes for a registry robot.
pub const URDF_ROBOT_PREFIX: &str = "urdf:";

/// Where registry robots come from.
#[derive(Debug, Clone, Copy)]
pub enum Robots<'a> {
    /// A registry folder, loaded only when the mapping names a registry robot.
    Dir(&'a Path),
    /// A registry already loaded (the engine's).
    Loaded(&'a Registry),
}

/// The robot of a mapping and the name an import records for it.
#[derive(Debug, Clone)]
pub struct MappedRobot {
    /// The kinematic model, Psi and cameras.
    pub robot: Robot,
    /// The registry name, or `urdf:<name>` for a URDF given with the dataset.
    pub name: String,
    /// Whether the robot has registry cameras (`camera = "..."` in the mapping).
    pub from_registry: bool,
}

/// Resolves the mapping's robot (call `Mapping::check` first: exactly one of `robot` and
/// `urdf` is set) and checks that every mapped slot is one the robot uses.
pub fn resolve(mapping: &Mapping, mapping_path: &Path, robots: Robots<'_>) -> Result<MappedRobot> {
    let mapped = match (&mapping.robot, &mapping.urdf) {
        (Some(name), _) => {
            let owned;
            let registry = match robots {
                Robots::Loaded(r) => r,
                Robots::Dir(dir) => {
                    owned = Registry::load(dir).map_err(|e| input(dir, e))?;
                    &owned
                }
            };
            let robot = registry
                .get(name)
                .map_err(|e| input(mapping_path, format!("robot: {e}")))?;
            MappedRobot {
                robot: robot.clone(),
                name: name.clone(),
                from_registry: true,
            }
        }
        (None, Some(urdf)) => {
            let robot = urdf_robot(urdf, mapping, mapping_path)?;
            MappedRobot {
                name: robot.name().to_string(),
                robot,
                from_registry: false,
            }
        }
        (None, None) => {
            return Err(input(
                mapping_path,
                "robot: give `robot` (a registry name) or `urdf`",
            ));
        }
    };
    let used = mapped.robot.mapping().slot_mask();
    for (field, map) in columns(mapping) {
        for slot in map.slots.iter().filter(|s| !s.is_empty()) {
            let i = slot_index(slot).expect("checked by Mapping::check");
            if !used[i] {
                return Err(input(
                    mapping_path,
                    format!(
                        "{field}.slots: `{slot}` is not a slot robot `{}` uses",
                        mapped.name
                    ),
                ));
            }
        }
    }
    Ok(mapped)
}

fn columns(mapping: &Mapping) -> impl Iterator<Item = (&'static str, &ColumnMap)> {
    std::iter::once(("actions", &mapping.actions))
        .chain(mapping.states.as_ref().map(|s| ("states", s)))
}

/// The robot of a URDF given with the dataset, its Psi built from the mapping's `actions`
/// joints and slots (see the module documentation); errors name the joint, the mapping field
/// and the URDF file.
fn urdf_robot(urdf: &Path, mapping: &Mapping, mapping_path: &Path) -> Result<Robot> {
    let model =
        KinematicModel::from_urdf_file(urdf).map_err(|e| input(urdf, format!("urdf: {e}")))?;
    let actuated = model.actuated_joint_names();
    let file = urdf.display();
    // the URDF joint of each unified slot, from the actions
    let mut joint_of: [Option<String>; 2 * SIDE_DIM] = Default::default();
    let actions = &mapping.actions;
    for (e, (joint, slot)) in actions.joints.iter().zip(&actions.slots).enumerate() {
        if slot.is_empty() {
            continue;
        }
        if model.actuated_index(joint).is_none() {
            return Err(input(
                mapping_path,
                format!(
                    "actions.joints: `{joint}` (element {e}, slot `{slot}`) is not an actuated \
                     joint of the URDF {file} (its actuated joints: {actuated:?})"
                ),
            ));
        }
        if let Some((i, _)) = joint_of
            .iter()
            .enumerate()
            .find(|(_, j)| j.as_deref() == Some(joint.as_str()))
        {
            return Err(input(
                mapping_path,
                format!(
                    "actions.joints: URDF joint `{joint}` of {file} is mapped to both `{}` and \
                     `{slot}`",
                    slot_name(i)
                ),
            ));
        }
        joint_of[slot_index(slot).expect("checked by Mapping::check")] = Some(joint.clone());
    }
    if let Some(missing) = actuated
        .iter()
        .find(|name| !joint_of.iter().any(|j| j.as_ref() == Some(*name)))
    {
        return Err(input(
            mapping_path,
            format!(
                "actions.joints: actuated joint `{missing}` of the URDF {file} has no element \
                 with a slot in the mapping (joints {:?}); every actuated joint needs one",
                actions.joints
            ),
        ));
    }
    if let Some(states) = &mapping.states {
        for (e, (joint, slot)) in states.joints.iter().zip(&states.slots).enumerate() {
            if slot.is_empty() {
                continue;
            }
            let i = slot_index(slot).expect("checked by Mapping::check");
            if let Some(expected) = &joint_of[i]
                && expected != joint
            {
                return Err(input(
                    mapping_path,
                    format!(
                        "states.joints: `{joint}` (element {e}) maps to `{slot}`, which the \
                         actions give to URDF joint `{expected}` of {file}"
                    ),
                ));
            }
        }
    }
    let mut sides = Vec::new();
    for side in [Side::Left, Side::Right] {
        let base = side.offset();
        let run = |offset: usize, len: usize| -> Result<Vec<String>> {
            let part = &joint_of[base + offset..base + offset + len];
            let n = part.iter().take_while(|j| j.is_some()).count();
            if let Some(k) = part[n..].iter().position(Option::is_some) {
                return Err(input(
                    mapping_path,
                    format!(
                        "actions.slots: `{}` is mapped but `{}` is not: the joints of a URDF \
                         robot fill a side's arm and hand slots from the first on",
                        slot_name(base + offset + n + k),
                        slot_name(base + offset + n)
                    ),
                ));
            }
            Ok(part[..n].iter().flatten().cloned().collect())
        };
        let arm = run(0, ARM_SLOTS)?;
        let hand = run(HAND_OFFSET, HAND_SLOTS)?;
        let gripper = match &joint_of[base + GRIPPER_OFFSET] {
            None => None,
            Some(joint) => {
                let a = model.actuated_index(joint).expect("checked above");
                let (closed, open) = model.actuated_limits(a).ok_or_else(|| {
                    input(
                        mapping_path,
                        format!(
                            "actions.slots: gripper joint `{joint}` of the URDF {file} has no \
                             position limits; its opening runs from the lower (closed) to the \
                             upper (open) limit"
                        ),
                    )
                })?;
                Some(GripperSpec {
                    joint: joint.clone(),
                    closed,
                    open,
                })
            }
        };
        if !(arm.is_empty() && hand.is_empty() && gripper.is_none()) {
            sides.push(SideSpec {
                side,
                arm,
                gripper,
                hand,
            });
        }
    }
    let entry = RegistryEntry {
        name: format!("{URDF_ROBOT_PREFIX}{}", model.name()),
        description: format!("URDF {file} given with a LeRobot dataset"),
        urdf: file.to_string(),
        sides,
        slot_mask: None,
        cameras: BTreeMap::new(),
    };
    Robot::from_parts(entry, urdf.to_path_buf(), model).map_err(|e| input(urdf, e))
}
