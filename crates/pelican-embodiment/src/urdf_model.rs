//! The kinematic tree of a URDF (report Sec. 3.2, "URDF-rendered action video"), read with
//! urdf-rs. Only what forward kinematics needs is kept: links, joint origins, axes, limits and
//! mimic relations. Visual, collision and inertial elements (including mesh file names) are
//! ignored, so URDFs that name meshes load as skeletons.
//!
//! "URDF joint order" in this crate means the actuated joints (revolute, continuous and
//! prismatic joints that do not mimic another joint) in the order the URDF file lists them.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use crate::error::{EmbodimentError, Result};

/// Largest URDF text parsed, in bytes. The robots of the registry are 5-11 kB; the limit keeps a
/// hostile or broken file from making the XML parser allocate without bound.
pub const MAX_URDF_BYTES: usize = 1 << 20;

/// Most links (and so joints) of one URDF: far above any arm or bimanual rig, and a bound on
/// the work of forward kinematics and of rendering a frame.
pub const MAX_URDF_LINKS: usize = 1024;

/// Kind of a supported URDF joint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum JointKind {
    /// Rotation about the axis within [lower, upper].
    Revolute,
    /// Rotation about the axis without limits.
    Continuous,
    /// Translation along the axis within [lower, upper].
    Prismatic,
    /// Rigid connection.
    Fixed,
}

/// A joint that copies another: value = multiplier * master + offset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mimic {
    /// Index of the master among the actuated joints.
    pub master: usize,
    /// URDF multiplier (default 1).
    pub multiplier: f64,
    /// URDF offset (default 0).
    pub offset: f64,
}

/// One joint of the tree.
#[derive(Debug, Clone)]
pub struct ModelJoint {
    /// URDF joint name.
    pub name: String,
    /// Joint kind.
    pub kind: JointKind,
    /// Index of the parent link.
    pub parent: usize,
    /// Index of the child link.
    pub child: usize,
    /// Joint origin: parent-link frame to joint frame.
    pub origin: Isometry3<f64>,
    /// Unit joint axis in the joint frame.
    pub axis: Unit<Vector3<f64>>,
    /// Position limits (revolute and prismatic joints only).
    pub limits: Option<(f64, f64)>,
    /// Speed limit from the URDF `<limit velocity=..>` (rad/s or m/s); None when the URDF
    /// gives none (urdf-rs reads a missing value as 0).
    pub max_velocity: Option<f64>,
    /// Set for joints that follow another joint.
    pub mimic: Option<Mimic>,
    /// Index among the actuated joints, for actuated joints.
    pub actuated: Option<usize>,
}

/// The kinematic tree of one URDF.
#[derive(Debug, Clone)]
pub struct KinematicModel {
    name: String,
    links: Vec<String>,
    link_index: HashMap<String, usize>,
    joints: Vec<ModelJoint>,
    /// Joint indices ordered so that a joint's parent link is placed before it.
    order: Vec<usize>,
    parent_joint: Vec<Option<usize>>,
    actuated: Vec<usize>,
    root: usize,
}

impl KinematicModel {
    /// Reads a URDF file (at most [`MAX_URDF_BYTES`]; a larger file is refused before it is
    /// read).
    pub fn from_urdf_file(path: &Path) -> Result<Self> {
        use std::io::Read;
        let file = std::fs::File::open(path).map_err(crate::error::io_error(path))?;
        let mut text = String::new();
        file.take(MAX_URDF_BYTES as u64 + 1)
            .read_to_string(&mut text)
            .map_err(crate::error::io_error(path))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Reads URDF text.
    pub fn from_urdf_str(text: &str) -> Result<Self> {
        Self::parse(text, "string")
    }

    fn parse(text: &str, origin: &str) -> Result<Self> {
        if text.len() > MAX_URDF_BYTES {
            return Err(EmbodimentError::UrdfParse {
                origin: origin.to_string(),
                message: format!(
                    "{} bytes is larger than the limit of {MAX_URDF_BYTES} bytes",
                    text.len()
                ),
            });
        }
        let robot = urdf_rs::read_from_string(text).map_err(|e| EmbodimentError::UrdfParse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        Self::from_urdf(&robot)
    }

    /// Builds the tree from a parsed urdf-rs robot.
    pub fn from_urdf(robot: &urdf_rs::Robot) -> Result<Self> {
        let structure = |message: String| EmbodimentError::UrdfStructure {
            robot: robot.name.clone(),
            message,
        };
        if robot.links.len() > MAX_URDF_LINKS || robot.joints.len() > MAX_URDF_LINKS {
            return Err(structure(format!(
                "{} links and {} joints: at most {MAX_URDF_LINKS} of each",
                robot.links.len(),
                robot.joints.len()
            )));
        }
        let mut links = Vec::with_capacity(robot.links.len());
        let mut link_index = HashMap::new();
        for link in &robot.links {
            if link_index.insert(link.name.clone(), links.len()).is_some() {
                return Err(structure(format!("link {:?} is defined twice", link.name)));
            }
            links.push(link.name.clone());
        }
        if links.is_empty() {
            return Err(structure("no links".into()));
        }
        let mut actuated_names: HashMap<&str, usize> = HashMap::new();
        let mut actuated = Vec::new();
        for (j, joint) in robot.joints.iter().enumerate() {
            let movable = !matches!(joint.joint_type, urdf_rs::JointType::Fixed);
            if movable && joint.mimic.is_none() {
                actuated_names.insert(joint.name.as_str(), actuated.len());
                actuated.push(j);
            }
        }
        let mut joints = Vec::with_capacity(robot.joints.len());
        let mut parent_joint = vec![None; links.len()];
        let mut seen_joint_names = HashMap::new();
        for (j, joint) in robot.joints.iter().enumerate() {
            if seen_joint_names.insert(joint.name.clone(), j).is_some() {
                return Err(structure(format!(
                    "joint {:?} is defined twice",
                    joint.name
                )));
            }
            let kind = match joint.joint_type {
                urdf_rs::JointType::Revolute => JointKind::Revolute,
                urdf_rs::JointType::Continuous => JointKind::Continuous,
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                urdf_rs::JointType::Fixed => JointKind::Fixed,
                urdf_rs::JointType::Floating
                | urdf_rs::JointType::Planar
                | urdf_rs::JointType::Spherical => {
                    return Err(structure(format!(
                        "joint {:?} has type {:?}; supported: revolute, continuous, prismatic, fixed",
                        joint.name, joint.joint_type
                    )));
                }
            };
            let find = |name: &str, role: &str| {
                link_index.get(name).copied().ok_or_else(|| {
                    structure(format!(
                        "joint {:?} names unknown {role} link {name:?}",
                        joint.name
                    ))
                })
            };
            let parent = find(&joint.parent.link, "parent")?;
            let child = find(&joint.child.link, "child")?;
            if parent_joint[child].is_some() {
                return Err(structure(format!(
                    "link {:?} is the child of more than one joint",
                    joint.child.link
                )));
            }
            parent_joint[child] = Some(j);
            let [x, y, z] = joint.origin.xyz.0;
            let [roll, pitch, yaw] = joint.origin.rpy.0;
            let values = [x, y, z, roll, pitch, yaw];
            if values.iter().any(|v| !v.is_finite()) {
                return Err(structure(format!(
                    "joint {:?} origin is not finite",
                    joint.name
                )));
            }
            let origin = Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_euler_angles(roll, pitch, yaw),
            );
            let raw_axis = Vector3::from(joint.axis.xyz.0);
            let axis = if kind == JointKind::Fixed {
                Unit::new_normalize(Vector3::x())
            } else {
                Unit::try_new(raw_axis, 1e-12)
                    .filter(|_| raw_axis.iter().all(|v| v.is_finite()))
                    .ok_or_else(|| {
                        structure(format!(
                            "joint {:?} has a zero or non-finite axis",
                            joint.name
                        ))
                    })?
            };
            let limits = match kind {
                JointKind::Revolute | JointKind::Prismatic => {
                    let (lower, upper) = (joint.limit.lower, joint.limit.upper);
                    if lower.is_nan() || upper.is_nan() || lower > upper {
                        return Err(structure(format!(
                            "joint {:?} has invalid limits [{lower}, {upper}]",
                            joint.name
                        )));
                    }
                    Some((lower, upper))
                }
                JointKind::Continuous | JointKind::Fixed => None,
            };
            let mimic =
                match (&joint.mimic, kind) {
                    (None, _) => None,
                    (Some(_), JointKind::Fixed) => None,
                    (Some(m), _) => {
                        let master = actuated_names.get(m.joint.as_str()).copied().ok_or_else(|| {
                        structure(format!(
                            "joint {:?} mimics {:?}, which is not an actuated non-mimic joint",
                            joint.name, m.joint
                        ))
                    })?;
                        Some(Mimic {
                            master,
                            multiplier: m.multiplier.unwrap_or(1.0),
                            offset: m.offset.unwrap_or(0.0),
                        })
                    }
                };
            let velocity = joint.limit.velocity;
            let max_velocity = (kind != JointKind::Fixed && velocity.is_finite() && velocity > 0.0)
                .then_some(velocity);
            joints.push(ModelJoint {
                name: joint.name.clone(),
                kind,
                parent,
                child,
                origin,
                axis,
                limits,
                max_velocity,
                mimic,
                actuated: actuated_names.get(joint.name.as_str()).copied(),
            });
        }
        let roots: Vec<usize> = (0..links.len())
            .filter(|&l| parent_joint[l].is_none())
            .collect();
        let root = match roots.as_slice() {
            [root] => *root,
            _ => {
                let names: Vec<&str> = roots.iter().map(|&l| links[l].as_str()).collect();
                return Err(structure(format!(
                    "expected exactly one root link, found {names:?}"
                )));
            }
        };
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
        for (j, joint) in joints.iter().enumerate() {
            children[joint.parent].push(j);
        }
        let mut order = Vec::with_capacity(joints.len());
        let mut stack = vec![root];
        while let Some(link) = stack.pop() {
            for &j in children[link].iter().rev() {
                order.push(j);
                stack.push(joints[j].child);
            }
        }
        if order.len() != joints.len() {
            return Err(structure("the joints do not form a tree (cycle)".into()));
        }
        Ok(Self {
            name: robot.name.clone(),
            links,
            link_index,
            joints,
            order,
            parent_joint,
            actuated,
            root,
        })
    }

    /// URDF robot name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Link names in URDF order; link indices refer to this list.
    pub fn link_names(&self) -> &[String] {
        &self.links
    }

    /// Index of a link by name.
    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.link_index.get(name).copied()
    }

    /// Index of the root link.
    pub fn root_link(&self) -> usize {
        self.root
    }

    /// All joints in URDF order.
    pub fn joints(&self) -> &[ModelJoint] {
        &self.joints
    }

    /// Joint indices in an order where every parent link is placed before its children.
    pub(crate) fn topological_joints(&self) -> &[usize] {
        &self.order
    }

    /// The joint whose child is `link` (None for the root).
    pub fn parent_joint(&self, link: usize) -> Option<&ModelJoint> {
        self.parent_joint[link].map(|j| &self.joints[j])
    }

    /// Number of actuated joints (the width of a row in URDF joint order).
    pub fn dof(&self) -> usize {
        self.actuated.len()
    }

    /// The actuated joints in URDF joint order.
    pub fn actuated_joints(&self) -> impl ExactSizeIterator<Item = &ModelJoint> + '_ {
        self.actuated.iter().map(|&j| &self.joints[j])
    }

    /// Names of the actuated joints in URDF joint order.
    pub fn actuated_joint_names(&self) -> Vec<String> {
        self.actuated_joints().map(|j| j.name.clone()).collect()
    }

    /// Index among the actuated joints of a joint name.
    pub fn actuated_index(&self, name: &str) -> Option<usize> {
        self.actuated_joints().position(|j| j.name == name)
    }

    /// Position limits of actuated joint `a` (None for continuous joints).
    pub fn actuated_limits(&self, a: usize) -> Option<(f64, f64)> {
        self.joints[self.actuated[a]].limits
    }

    /// Kinematic edges (parent link, child link) for rendering, one per joint.
    pub fn edges(&self) -> Vec<(usize, usize)> {
        self.joints.iter().map(|j| (j.parent, j.child)).collect()
    }

    /// Turns a map joint name -> value into a row in URDF joint order. Every actuated joint must
    /// be given; unknown names and mimic joints (which follow their master) are rejected.
    pub fn configuration_from_map<'a>(
        &self,
        values: impl IntoIterator<Item = (&'a str, f64)>,
    ) -> Result<Vec<f64>> {
        let mut row = vec![f64::NAN; self.dof()];
        let mut given = vec![false; self.dof()];
        for (name, value) in values {
            let a = self
                .actuated_index(name)
                .ok_or_else(|| EmbodimentError::UnknownJoint {
                    robot: self.name.clone(),
                    name: name.to_string(),
                    known: self.actuated_joint_names(),
                })?;
            row[a] = value;
            given[a] = true;
        }
        let missing: Vec<String> = self
            .actuated_joints()
            .zip(&given)
            .filter(|(_, g)| !**g)
            .map(|(j, _)| j.name.clone())
            .collect();
        if !missing.is_empty() {
            return Err(EmbodimentError::MissingJoints { missing });
        }
        Ok(row)
    }

    /// Checks one row in URDF joint order: width, finiteness and URDF limits. With
    /// `Clamp::Clamp` out-of-limit values are clamped in place instead of rejected.
    pub fn check_row(&self, row_index: usize, row: &mut [f64], clamp: Clamp) -> Result<()> {
        if row.len() != self.dof() {
            return Err(EmbodimentError::RowWidth {
                row: row_index,
                expected: self.dof(),
                got: row.len(),
                layout: "URDF joint order",
            });
        }
        for (column, (value, joint)) in row.iter_mut().zip(self.actuated_joints()).enumerate() {
            check_value(row_index, column, &joint.name, value, joint.limits, clamp)?;
        }
        Ok(())
    }
}

/// Whether out-of-limit values are an error (the default) or are clamped (explicit opt-in).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Clamp {
    /// Reject values outside the limits.
    #[default]
    Reject,
    /// Clamp values into the limits.
    Clamp,
}

/// Checks one value: finite, and inside `limits` (or clamped into them when asked).
pub(crate) fn check_value(
    row: usize,
    column: usize,
    what: &str,
    value: &mut f64,
    limits: Option<(f64, f64)>,
    clamp: Clamp,
) -> Result<()> {
    if !value.is_finite() {
        return Err(EmbodimentError::NonFinite {
            row,
            column,
            what: what.to_string(),
            value: *value,
        });
    }
    if let Some((lower, upper)) = limits
        && (*value < lower || *value > upper)
    {
        match clamp {
            Clamp::Clamp => *value = value.clamp(lower, upper),
            Clamp::Reject => {
                return Err(EmbodimentError::OutOfLimits {
                    row,
                    column,
                    what: what.to_string(),
                    value: *value,
                    lower,
                    upper,
                });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(links: usize) -> String {
        let mut text = String::from("<robot name=\"chain\">");
        for i in 0..links {
            text.push_str(&format!("<link name=\"l{i}\"/>"));
        }
        for i in 1..links {
            text.push_str(&format!(
                "<joint name=\"j{i}\" type=\"fixed\"><parent link=\"l{}\"/><child link=\"l{i}\"/></joint>",
                i - 1
            ));
        }
        text.push_str("</robot>");
        text
    }

    #[test]
    fn text_over_the_byte_limit_is_refused_before_parsing() {
        let mut text = chain(2);
        text.push_str(&" ".repeat(MAX_URDF_BYTES));
        let err = KinematicModel::from_urdf_str(&text)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!("limit of {MAX_URDF_BYTES} bytes")),
            "{err}"
        );
        // The same text within the limit parses.
        let ok = KinematicModel::from_urdf_str(&chain(2)).unwrap();
        assert_eq!(ok.dof(), 0);
    }

    #[test]
    fn files_over_the_byte_limit_are_refused() {
        let dir = std::env::temp_dir().join(format!("pelican-urdf-limit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("big.urdf");
        std::fs::write(&path, chain(2) + &" ".repeat(MAX_URDF_BYTES)).unwrap();
        let err = KinematicModel::from_urdf_file(&path)
            .unwrap_err()
            .to_string();
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(err.contains("larger than the limit"), "{err}");
    }

    #[test]
    fn more_links_than_the_limit_are_refused() {
        assert!(KinematicModel::from_urdf_str(&chain(MAX_URDF_LINKS)).is_ok());
        let err = KinematicModel::from_urdf_str(&chain(MAX_URDF_LINKS + 1))
            .unwrap_err()
            .to_string();
        assert!(err.contains(&format!("at most {MAX_URDF_LINKS}")), "{err}");
    }
}
