//! Forward kinematics (report Sec. 3.2, Eq. "FK_j(U, q)"): every link pose in the URDF root
//! frame for revolute, continuous, prismatic, fixed and mimic joints, computed with nalgebra.
//! Proven against pinocchio by `tests/fk_parity.rs`.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::error::{EmbodimentError, Result};
use crate::urdf_model::{Clamp, JointKind, KinematicModel, ModelJoint};

impl KinematicModel {
    /// Value of a joint given the actuated row (mimic joints follow their master).
    pub fn joint_value(&self, joint: &ModelJoint, q: &[f64]) -> f64 {
        match (joint.actuated, joint.mimic) {
            (Some(a), _) => q[a],
            (None, Some(m)) => m.multiplier * q[m.master] + m.offset,
            (None, None) => 0.0,
        }
    }

    /// Every link pose in the root frame for a row in URDF joint order. The row must have
    /// `dof()` finite values; limits are not checked here (see [`KinematicModel::check_row`]).
    pub fn forward(&self, q: &[f64]) -> Result<Vec<Isometry3<f64>>> {
        let mut poses = Vec::new();
        self.forward_into(q, &mut poses)?;
        Ok(poses)
    }

    /// [`KinematicModel::forward`] into a reused buffer (indexed by link).
    pub fn forward_into(&self, q: &[f64], poses: &mut Vec<Isometry3<f64>>) -> Result<()> {
        if q.len() != self.dof() {
            return Err(EmbodimentError::RowWidth {
                row: 0,
                expected: self.dof(),
                got: q.len(),
                layout: "URDF joint order",
            });
        }
        if let Some((column, value)) = q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(EmbodimentError::NonFinite {
                row: 0,
                column,
                what: self.actuated_joint_names()[column].clone(),
                value: *value,
            });
        }
        poses.clear();
        poses.resize(self.link_names().len(), Isometry3::identity());
        for &j in self.topological_joints() {
            let joint = &self.joints()[j];
            let local = joint.origin * joint_motion(joint, self.joint_value(joint, q));
            poses[joint.child] = poses[joint.parent] * local;
        }
        Ok(())
    }
}

/// The motion a joint adds after its origin.
pub(crate) fn joint_motion(joint: &ModelJoint, value: f64) -> Isometry3<f64> {
    match joint.kind {
        JointKind::Revolute | JointKind::Continuous => Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&joint.axis, value),
        ),
        JointKind::Prismatic => Isometry3::from_parts(
            Translation3::from(joint.axis.into_inner() * value),
            UnitQuaternion::identity(),
        ),
        JointKind::Fixed => Isometry3::identity(),
    }
}

/// One link pose as the CLI prints it: position [x, y, z] and row-major rotation r00..r22.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LinkPoseReport {
    /// Position of the link origin in the root frame (m).
    pub position: [f64; 3],
    /// Row-major 3x3 rotation of the link frame in the root frame.
    pub rotation: [f64; 9],
}

impl From<&Isometry3<f64>> for LinkPoseReport {
    fn from(pose: &Isometry3<f64>) -> Self {
        let t = pose.translation.vector;
        let r = pose.rotation.to_rotation_matrix();
        let m = r.matrix();
        let mut rotation = [0.0; 9];
        for row in 0..3 {
            for col in 0..3 {
                rotation[row * 3 + col] = m[(row, col)];
            }
        }
        Self {
            position: [t.x, t.y, t.z],
            rotation,
        }
    }
}

/// `{"links": {"<link>": {"position": [..], "rotation": [..]}}}`, the output of `pelican fk`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FkReport {
    /// Every link pose in the URDF root frame, by link name.
    pub links: BTreeMap<String, LinkPoseReport>,
}

impl KinematicModel {
    /// FK of a configuration given as joint name -> value. Every actuated joint must be given;
    /// values are checked against the URDF limits (rejected unless `clamp` is `Clamp::Clamp`).
    pub fn fk_report(&self, joints: &BTreeMap<String, f64>, clamp: Clamp) -> Result<FkReport> {
        let mut row = self.configuration_from_map(joints.iter().map(|(k, v)| (k.as_str(), *v)))?;
        self.check_row(0, &mut row, clamp)?;
        let poses = self.forward(&row)?;
        let links = self
            .link_names()
            .iter()
            .zip(&poses)
            .map(|(name, pose)| (name.clone(), LinkPoseReport::from(pose)))
            .collect();
        Ok(FkReport { links })
    }
}

/// `pelican fk`: FK from a URDF path and a map joint name -> value.
pub fn fk_report_from_urdf(
    urdf: &Path,
    joints: &BTreeMap<String, f64>,
    clamp: Clamp,
) -> Result<FkReport> {
    KinematicModel::from_urdf_file(urdf)?.fk_report(joints, clamp)
}
