//! The 28-d unified action layout (report Sec. 3.2, Eq. "a_t = [a^L_t; a^R_t]") and the
//! per-robot map Psi between it and URDF joint order.
//!
//! Each side holds `[arm q 7 | gripper 1 | hand 6]`, left side first. A 6-DoF arm leaves its
//! seventh arm slot 0, missing grippers or hands leave their slots 0, and a single-arm robot
//! leaves all 14 slots of the absent side 0. The gripper slot holds the *normalised opening*
//! g in [0, 1] (0 = closed, 1 = fully open), mapped linearly onto the gripper joint between the
//! registry's `closed` and `open` joint values, so that the same number means the same thing on
//! every robot and the rasterizer can colour grippers by it.

use crate::error::{EmbodimentError, Result};
use crate::urdf_model::{Clamp, KinematicModel, check_value};

/// Width of a unified action row.
pub const UNIFIED_DIM: usize = 28;
/// Width of one side.
pub const SIDE_DIM: usize = 14;
/// Arm slots per side.
pub const ARM_SLOTS: usize = 7;
/// Offset of the gripper slot within a side.
pub const GRIPPER_OFFSET: usize = 7;
/// Offset of the hand slots within a side.
pub const HAND_OFFSET: usize = 8;
/// Hand slots per side.
pub const HAND_SLOTS: usize = 6;

/// One unified action row.
pub type UnifiedRow = [f64; UNIFIED_DIM];

/// Left or right side of the unified layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    /// Slots 0..14.
    Left,
    /// Slots 14..28.
    Right,
}

impl Side {
    /// First unified slot of this side.
    pub fn offset(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => SIDE_DIM,
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// Human-readable name of unified slot `i` (`left.arm[0]`, `right.gripper`, `left.hand[5]`).
pub fn slot_name(i: usize) -> String {
    let side = if i < SIDE_DIM { "left" } else { "right" };
    let k = i % SIDE_DIM;
    match k {
        0..ARM_SLOTS => format!("{side}.arm[{k}]"),
        GRIPPER_OFFSET => format!("{side}.gripper"),
        _ => format!("{side}.hand[{}]", k - HAND_OFFSET),
    }
}

/// Gripper part of a side's mapping: the joint and its joint values when closed and open.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperSpec {
    /// Actuated (master) gripper joint; mimic fingers follow it.
    pub joint: String,
    /// Joint value when closed.
    pub closed: f64,
    /// Joint value when fully open.
    pub open: f64,
}

/// Mapping of one side: which URDF joints fill its arm, gripper and hand slots.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SideSpec {
    /// Which side of the unified layout.
    pub side: Side,
    /// Arm joints, in slot order (at most 7).
    pub arm: Vec<String>,
    /// Parallel gripper, if any.
    #[serde(default)]
    pub gripper: Option<GripperSpec>,
    /// Dexterous-hand joints, in slot order (at most 6).
    #[serde(default)]
    pub hand: Vec<String>,
}

/// What a used unified slot drives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SlotTarget {
    /// An arm or hand slot: the joint value itself.
    Joint {
        /// Index among the actuated joints.
        actuated: usize,
    },
    /// A gripper slot: normalised opening mapped onto the joint.
    Gripper {
        /// Index among the actuated joints.
        actuated: usize,
        /// Joint value at opening 0.
        closed: f64,
        /// Joint value at opening 1.
        open: f64,
    },
}

impl SlotTarget {
    fn actuated(self) -> usize {
        match self {
            SlotTarget::Joint { actuated } | SlotTarget::Gripper { actuated, .. } => actuated,
        }
    }
}

/// Psi of one robot: unified layout <-> URDF joint order, and the mask of used slots.
#[derive(Debug, Clone)]
pub struct UnifiedMapping {
    robot: String,
    slots: [Option<SlotTarget>; UNIFIED_DIM],
    /// Unified slot of each actuated joint.
    joint_slot: Vec<usize>,
    joint_names: Vec<String>,
}

impl UnifiedMapping {
    /// Builds Psi from the registry's side specs. Every actuated joint of the URDF must be
    /// mapped exactly once, so that Psi is invertible.
    pub fn new(model: &KinematicModel, sides: &[SideSpec]) -> Result<Self> {
        let err = |message: String| EmbodimentError::Registry {
            robot: model.name().to_string(),
            message,
        };
        let mut slots = [None; UNIFIED_DIM];
        let mut joint_slot = vec![usize::MAX; model.dof()];
        let mut seen_sides = Vec::new();
        let mut assign = |slot: usize, name: &str, gripper: Option<(f64, f64)>| -> Result<()> {
            let actuated = model.actuated_index(name).ok_or_else(|| {
                err(format!(
                    "slot {} names {name:?}, which is not an actuated joint (actuated: {:?})",
                    slot_name(slot),
                    model.actuated_joint_names()
                ))
            })?;
            if joint_slot[actuated] != usize::MAX {
                return Err(err(format!(
                    "joint {name:?} is mapped to more than one slot"
                )));
            }
            joint_slot[actuated] = slot;
            slots[slot] = Some(match gripper {
                None => SlotTarget::Joint { actuated },
                Some((closed, open)) => SlotTarget::Gripper {
                    actuated,
                    closed,
                    open,
                },
            });
            Ok(())
        };
        for spec in sides {
            if seen_sides.contains(&spec.side) {
                return Err(err(format!("side {} is listed twice", spec.side.name())));
            }
            seen_sides.push(spec.side);
            if spec.arm.len() > ARM_SLOTS {
                return Err(err(format!(
                    "side {}: {} arm joints, at most {ARM_SLOTS}",
                    spec.side.name(),
                    spec.arm.len()
                )));
            }
            if spec.hand.len() > HAND_SLOTS {
                return Err(err(format!(
                    "side {}: {} hand joints, at most {HAND_SLOTS}",
                    spec.side.name(),
                    spec.hand.len()
                )));
            }
            let base = spec.side.offset();
            for (k, name) in spec.arm.iter().enumerate() {
                assign(base + k, name, None)?;
            }
            for (k, name) in spec.hand.iter().enumerate() {
                assign(base + HAND_OFFSET + k, name, None)?;
            }
            if let Some(g) = &spec.gripper {
                let ok = g.closed.is_finite() && g.open.is_finite() && g.closed != g.open;
                if !ok {
                    return Err(err(format!(
                        "side {} gripper: closed {} and open {} must be finite and differ",
                        spec.side.name(),
                        g.closed,
                        g.open
                    )));
                }
                if let Some(a) = model.actuated_index(&g.joint)
                    && let Some((lower, upper)) = model.actuated_limits(a)
                {
                    for (what, v) in [("closed", g.closed), ("open", g.open)] {
                        if v < lower || v > upper {
                            return Err(err(format!(
                                "side {} gripper {what} = {v} outside the URDF limit [{lower}, {upper}] of {:?}",
                                spec.side.name(),
                                g.joint
                            )));
                        }
                    }
                }
                assign(base + GRIPPER_OFFSET, &g.joint, Some((g.closed, g.open)))?;
            }
        }
        let names = model.actuated_joint_names();
        if let Some(a) = joint_slot.iter().position(|&s| s == usize::MAX) {
            return Err(err(format!(
                "actuated joint {:?} is not mapped to any unified slot",
                names[a]
            )));
        }
        Ok(Self {
            robot: model.name().to_string(),
            slots,
            joint_slot,
            joint_names: names,
        })
    }

    /// Which unified slots this robot uses.
    pub fn slot_mask(&self) -> [bool; UNIFIED_DIM] {
        std::array::from_fn(|i| self.slots[i].is_some())
    }

    /// The target of a unified slot.
    pub fn slot(&self, i: usize) -> Option<SlotTarget> {
        self.slots.get(i).copied().flatten()
    }

    /// Unified slot of each actuated joint, in URDF joint order.
    pub fn joint_slots(&self) -> &[usize] {
        &self.joint_slot
    }

    /// Psi^-1: one row in URDF joint order -> unified row. Checks width, finiteness, URDF
    /// limits and the gripper range.
    pub fn pack_row(
        &self,
        model: &KinematicModel,
        row_index: usize,
        native: &[f64],
        clamp: Clamp,
    ) -> Result<UnifiedRow> {
        let mut q = native.to_vec();
        model.check_row(row_index, &mut q, clamp)?;
        let mut out = [0.0; UNIFIED_DIM];
        for (a, &slot) in self.joint_slot.iter().enumerate() {
            out[slot] = match self.slots[slot] {
                Some(SlotTarget::Gripper { closed, open, .. }) => {
                    let mut v = q[a];
                    let range = Some((closed.min(open), closed.max(open)));
                    check_value(row_index, a, &self.joint_names[a], &mut v, range, clamp)?;
                    (v - closed) / (open - closed)
                }
                Some(SlotTarget::Joint { .. }) | None => q[a],
            };
        }
        Ok(out)
    }

    /// Psi: one unified row -> row in URDF joint order. Checks width, finiteness, that unused
    /// slots are 0, the opening range [0, 1] and URDF limits.
    pub fn unpack_row(
        &self,
        model: &KinematicModel,
        row_index: usize,
        unified: &[f64],
        clamp: Clamp,
    ) -> Result<Vec<f64>> {
        if unified.len() != UNIFIED_DIM {
            return Err(EmbodimentError::RowWidth {
                row: row_index,
                expected: UNIFIED_DIM,
                got: unified.len(),
                layout: "unified 28-d layout",
            });
        }
        let mut q = vec![0.0; self.joint_slot.len()];
        for (i, &raw) in unified.iter().enumerate() {
            let mut v = raw;
            check_value(row_index, i, &slot_name(i), &mut v, None, clamp)?;
            match self.slots[i] {
                None if v != 0.0 => {
                    return Err(EmbodimentError::UnusedSlot {
                        row: row_index,
                        column: i,
                        slot: slot_name(i),
                        robot: self.robot.clone(),
                        value: v,
                    });
                }
                None => {}
                Some(SlotTarget::Gripper {
                    actuated,
                    closed,
                    open,
                }) => {
                    let what = format!("{} opening", slot_name(i));
                    check_value(row_index, i, &what, &mut v, Some((0.0, 1.0)), clamp)?;
                    q[actuated] = closed + v * (open - closed);
                }
                Some(target @ SlotTarget::Joint { .. }) => {
                    let a = target.actuated();
                    let what = format!("{} = {}", slot_name(i), self.joint_names[a]);
                    check_value(row_index, i, &what, &mut v, model.actuated_limits(a), clamp)?;
                    q[a] = v;
                }
            }
        }
        Ok(q)
    }

    /// [`UnifiedMapping::pack_row`] over many rows.
    pub fn pack(
        &self,
        model: &KinematicModel,
        rows: &[impl AsRef<[f64]>],
        clamp: Clamp,
    ) -> Result<Vec<UnifiedRow>> {
        rows.iter()
            .enumerate()
            .map(|(i, r)| self.pack_row(model, i, r.as_ref(), clamp))
            .collect()
    }

    /// [`UnifiedMapping::unpack_row`] over many rows.
    pub fn unpack(
        &self,
        model: &KinematicModel,
        rows: &[impl AsRef<[f64]>],
        clamp: Clamp,
    ) -> Result<Vec<Vec<f64>>> {
        rows.iter()
            .enumerate()
            .map(|(i, r)| self.unpack_row(model, i, r.as_ref(), clamp))
            .collect()
    }

    /// Normalised gripper opening of `side` for a row in URDF joint order (None without a
    /// gripper on that side).
    pub fn opening_from_native(&self, side: Side, native: &[f64]) -> Option<f64> {
        match self.slots[side.offset() + GRIPPER_OFFSET] {
            Some(SlotTarget::Gripper {
                actuated,
                closed,
                open,
            }) => native
                .get(actuated)
                .map(|q| ((q - closed) / (open - closed)).clamp(0.0, 1.0)),
            Some(SlotTarget::Joint { .. }) | None => None,
        }
    }
}

/// Converts rows of any width (e.g. parsed JSON) into unified rows, rejecting rows that are not
/// 28 wide (with the row index) and non-finite values (with row and slot).
pub fn unified_rows(rows: &[impl AsRef<[f64]>]) -> Result<Vec<UnifiedRow>> {
    rows.iter()
        .enumerate()
        .map(|(row, r)| {
            let r = r.as_ref();
            let out: UnifiedRow = r.try_into().map_err(|_| EmbodimentError::RowWidth {
                row,
                expected: UNIFIED_DIM,
                got: r.len(),
                layout: "unified 28-d layout",
            })?;
            if let Some(column) = out.iter().position(|v| !v.is_finite()) {
                return Err(EmbodimentError::NonFinite {
                    row,
                    column,
                    what: slot_name(column),
                    value: out[column],
                });
            }
            Ok(out)
        })
        .collect()
}
