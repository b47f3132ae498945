//! Robots and action videos (report Sec. 3.2) for the API: registry queries and validated
//! rendering of skeleton action videos, on top of `pelican-embodiment`.

use std::path::Path;
use std::sync::Arc;

use pelican_embodiment::layout::unified_rows;
use pelican_embodiment::{
    ActionRows, Camera, CameraSpec, Clamp, EmbodimentError, Registry, Robot, UNIFIED_DIM,
    render_action_video, render_overlay,
};

use crate::error::EngineError;
use crate::validation::{FieldPath, ValidationError};

/// Most rows of one action trajectory.
pub const MAX_ACTION_ROWS: usize = 256;

/// Column layout of action rows on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    Unified,
    UrdfJointOrder,
}

/// A trajectory as the caller gave it.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryInput {
    pub layout: Option<Layout>,
    pub row_width: usize,
    pub values: Vec<f64>,
    pub clamp_to_limits: bool,
}

/// A camera as the caller gave it: a registry name or a full specification.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraInput {
    Registry(String),
    Spec(CameraSpec),
}

/// A trajectory checked against a robot: rows in the robot's URDF joint order.
#[derive(Debug, Clone)]
pub struct ValidTrajectory {
    native: Vec<Vec<f64>>,
}

impl ValidTrajectory {
    /// Rows derived from already validated rows (e.g. by interpolation between them).
    pub(crate) fn from_checked_rows(native: Vec<Vec<f64>>) -> Self {
        Self { native }
    }

    pub fn rows(&self) -> &[Vec<f64>] {
        &self.native
    }
}

/// The robot registry the server serves.
#[derive(Debug, Clone)]
pub struct Embodiments {
    registry: Arc<Registry>,
}

fn invalid(field: &FieldPath, error: EmbodimentError) -> EngineError {
    EngineError::Invalid(field.error(error.to_string()))
}

impl Embodiments {
    /// Loads every robot folder under `dir`.
    pub fn load(dir: &Path) -> Result<Self, EngineError> {
        let registry = Registry::load(dir).map_err(|e| EngineError::Unavailable {
            component: crate::components::Component::Embodiment,
            reason: format!("cannot load the robot registry {}: {e}", dir.display()),
        })?;
        Ok(Self {
            registry: Arc::new(registry),
        })
    }

    pub fn registry(&self) -> &Registry {
        &self.registry
    }

    /// The robot named at `field`.
    pub fn robot(&self, field: &FieldPath, name: &str) -> Result<&Robot, EngineError> {
        if name.is_empty() {
            return Err(EngineError::Invalid(field.error(format!(
                "must name a robot of the registry: {:?}",
                self.registry.names()
            ))));
        }
        self.registry.get(name).map_err(|_| EngineError::NotFound {
            kind: "robot",
            name: name.to_string(),
        })
    }

    /// Resolves a camera for `robot`, validating a full specification.
    pub fn camera(
        &self,
        field: &FieldPath,
        robot: &Robot,
        camera: CameraInput,
    ) -> Result<Camera, EngineError> {
        match camera {
            CameraInput::Registry(name) => robot
                .camera(&name)
                .cloned()
                .map_err(|e| invalid(&field.field("registry_name"), e)),
            CameraInput::Spec(spec) => Camera::new(spec).map_err(|e| invalid(field, e)),
        }
    }

    /// Checks a trajectory against `robot` (shape, finiteness, limits) and converts it to URDF
    /// joint order.
    pub fn trajectory(
        &self,
        field: &FieldPath,
        robot: &Robot,
        input: TrajectoryInput,
    ) -> Result<ValidTrajectory, EngineError> {
        let TrajectoryInput {
            layout,
            row_width,
            values,
            clamp_to_limits,
        } = input;
        let layout = layout.ok_or_else(|| {
            EngineError::Invalid(
                field
                    .field("layout")
                    .error("must be ACTION_LAYOUT_UNIFIED_28 or ACTION_LAYOUT_URDF_JOINT_ORDER"),
            )
        })?;
        let expected = match layout {
            Layout::Unified => UNIFIED_DIM,
            Layout::UrdfJointOrder => robot.model().actuated_joints().count(),
        };
        if row_width != expected {
            return Err(EngineError::Invalid(field.field("row_width").error(
                format!(
                    "must be {expected} for {layout:?} rows of {}, got {row_width}",
                    robot.name()
                ),
            )));
        }
        if values.len() % expected != 0 {
            return Err(EngineError::Invalid(field.field("values").error(format!(
                "must hold a whole number of rows of {expected} values, got {} values",
                values.len()
            ))));
        }
        let rows: Vec<Vec<f64>> = values.chunks(expected).map(|r| r.to_vec()).collect();
        if rows.is_empty() || rows.len() > MAX_ACTION_ROWS {
            return Err(EngineError::Invalid(field.field("values").error(format!(
                "must hold 1..={MAX_ACTION_ROWS} rows, got {}",
                rows.len()
            ))));
        }
        let clamp = if clamp_to_limits {
            Clamp::Clamp
        } else {
            Clamp::Reject
        };
        let values_field = field.field("values");
        let native = match layout {
            Layout::UrdfJointOrder => ActionRows::Native(&rows)
                .to_native(robot, clamp)
                .map_err(|e| invalid(&values_field, e))?,
            Layout::Unified => {
                let unified = unified_rows(&rows).map_err(|e| invalid(&values_field, e))?;
                ActionRows::Unified(&unified)
                    .to_native(robot, clamp)
                    .map_err(|e| invalid(&values_field, e))?
            }
        };
        Ok(ValidTrajectory { native })
    }

    /// Renders the skeleton action video of `trajectory`, optionally over `background`.
    pub fn render(
        &self,
        robot: &Robot,
        camera: &Camera,
        trajectory: &ValidTrajectory,
        background: Option<&image::RgbImage>,
    ) -> Result<Vec<image::RgbImage>, EngineError> {
        let rows = ActionRows::Native(&trajectory.native);
        let frames = match background {
            None => render_action_video(robot, camera, rows, Clamp::Reject),
            Some(bg) => {
                let backgrounds = vec![bg.clone(); trajectory.native.len()];
                render_overlay(robot, camera, rows, &backgrounds, Clamp::Reject)
            }
        };
        frames.map_err(|e| EngineError::Internal(format!("rendering validated rows: {e}")))
    }
}

/// Frame-size check of an overlay background against the camera.
pub fn check_background(
    field: &FieldPath,
    camera: &Camera,
    width: u32,
    height: u32,
) -> Result<(), ValidationError> {
    if (width, height) != (camera.width(), camera.height()) {
        return Err(field.error(format!(
            "must be the camera's size {}x{}, got {width}x{height}",
            camera.width(),
            camera.height()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn registry() -> Embodiments {
        Embodiments::load(&pelican_embodiment::registry::bundled_robots_dir()).unwrap()
    }

    #[test]
    fn trajectories_are_checked_with_field_paths() {
        let emb = registry();
        let root = FieldPath::root("actions");
        let robot = emb.robot(&root, "franka_panda").unwrap();
        let err = emb
            .trajectory(
                &root,
                robot,
                TrajectoryInput {
                    layout: Some(Layout::Unified),
                    row_width: 27,
                    values: vec![0.0; 27],
                    clamp_to_limits: false,
                },
            )
            .unwrap_err();
        assert!(
            err.to_string().contains("`actions.row_width`: must be 28"),
            "{err}"
        );
        let err = emb
            .trajectory(
                &root,
                robot,
                TrajectoryInput {
                    layout: Some(Layout::Unified),
                    row_width: 28,
                    values: vec![0.0; 30],
                    clamp_to_limits: false,
                },
            )
            .unwrap_err();
        assert!(err.to_string().contains("whole number of rows"), "{err}");
        let mut row = vec![0.0; 28];
        row[3] = -2.0; // inside the Panda's joint-4 range [-3.07, -0.07]
        let ok = emb
            .trajectory(
                &root,
                robot,
                TrajectoryInput {
                    layout: Some(Layout::Unified),
                    row_width: 28,
                    values: row.clone(),
                    clamp_to_limits: false,
                },
            )
            .unwrap();
        assert_eq!(ok.rows().len(), 1);
        row[0] = 10.0;
        let err = emb
            .trajectory(
                &root,
                robot,
                TrajectoryInput {
                    layout: Some(Layout::Unified),
                    row_width: 28,
                    values: row,
                    clamp_to_limits: false,
                },
            )
            .unwrap_err();
        assert!(err.to_string().starts_with("`actions.values`"), "{err}");
        assert!(err.to_string().contains("limit"), "{err}");
        assert!(matches!(
            emb.robot(&root, "nope"),
            Err(EngineError::NotFound { .. })
        ));
    }
}
