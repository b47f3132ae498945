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
/// Largest camera width or height in pixels, as for images: rendered frames have the camera's
/// size, so an unbounded camera would be an unbounded allocation.
pub const MAX_CAMERA_SIDE: u32 = 4096;
/// Longest registry camera name in bytes (names are echoed in errors).
pub const MAX_CAMERA_NAME_BYTES: usize = 128;
/// Most bytes of one rendered action video, rows x width x height x 3 (256 MiB: 256 rows of
/// 480x640 fit), so one RenderActionVideo cannot claim gigabytes.
pub const MAX_RENDER_BYTES: usize = 256 << 20;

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

/// A trajectory error in the API's terms: which robot, and for a value outside its limit the
/// request option that clamps instead of refusing.
fn invalid_rows(field: &FieldPath, robot: &Robot, error: EmbodimentError) -> EngineError {
    let hint = if matches!(error, EmbodimentError::OutOfLimits { .. }) {
        "; set `clamp_to_limits` on the trajectory to clamp such values instead"
    } else {
        ""
    };
    EngineError::Invalid(field.error(format!("robot `{}`: {error}{hint}", robot.name())))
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
            CameraInput::Registry(name) => {
                let name_field = field.field("registry_name");
                if name.len() > MAX_CAMERA_NAME_BYTES {
                    return Err(EngineError::Invalid(name_field.error(format!(
                        "must be at most {MAX_CAMERA_NAME_BYTES} bytes, got {}",
                        name.len()
                    ))));
                }
                robot
                    .camera(&name)
                    .cloned()
                    .map_err(|e| invalid(&name_field, e))
            }
            CameraInput::Spec(spec) => {
                let (w, h) = (spec.width, spec.height);
                if w == 0 || h == 0 || w > MAX_CAMERA_SIDE || h > MAX_CAMERA_SIDE {
                    return Err(EngineError::Invalid(field.field("intrinsics").error(
                        format!(
                            "width and height must each be in [1, {MAX_CAMERA_SIDE}], got {w}x{h}"
                        ),
                    )));
                }
                Camera::new(spec).map_err(|e| invalid(field, e))
            }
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
        if expected == 0 {
            return Err(EngineError::Invalid(field.error(format!(
                "{} has no actuated joints to give rows for",
                robot.name()
            ))));
        }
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
        // Count before copying: the rows are only built once their number is within the limit.
        let count = values.len() / expected;
        if count == 0 || count > MAX_ACTION_ROWS {
            return Err(EngineError::Invalid(field.field("values").error(format!(
                "must hold 1..={MAX_ACTION_ROWS} rows, got {count}"
            ))));
        }
        let rows: Vec<Vec<f64>> = values.chunks(expected).map(|r| r.to_vec()).collect();
        let clamp = if clamp_to_limits {
            Clamp::Clamp
        } else {
            Clamp::Reject
        };
        let values_field = field.field("values");
        let native = match layout {
            Layout::UrdfJointOrder => ActionRows::Native(&rows)
                .to_native(robot, clamp)
                .map_err(|e| invalid_rows(&values_field, robot, e))?,
            Layout::Unified => {
                let unified = unified_rows(&rows).map_err(|e| invalid(&values_field, e))?;
                ActionRows::Unified(&unified)
                    .to_native(robot, clamp)
                    .map_err(|e| invalid_rows(&values_field, robot, e))?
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

/// Checks that rendering `rows` frames with `camera` stays within [`MAX_RENDER_BYTES`]; the
/// error is reported at `field` (the trajectory).
pub fn check_render_size(
    field: &FieldPath,
    camera: &Camera,
    rows: usize,
) -> Result<(), ValidationError> {
    let bytes = rows as u64 * u64::from(camera.width()) * u64::from(camera.height()) * 3;
    if bytes > MAX_RENDER_BYTES as u64 {
        return Err(field.error(format!(
            "rows x width x height x 3 of the rendered video must be at most {MAX_RENDER_BYTES} \
             bytes, got {rows} x {} x {} x 3 = {bytes}",
            camera.width(),
            camera.height()
        )));
    }
    Ok(())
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

    #[test]
    fn names_are_registry_keys_never_paths() {
        let emb = registry();
        let root = FieldPath::root("robot");
        for name in [
            "../../etc",
            "../franka_panda",
            "franka_panda/../ur5e",
            "/etc/passwd",
        ] {
            assert!(
                matches!(emb.robot(&root, name), Err(EngineError::NotFound { .. })),
                "{name}"
            );
        }
        let robot = emb.robot(&root, "franka_panda").unwrap();
        let camera = FieldPath::root("camera");
        let err = emb
            .camera(
                &camera,
                robot,
                CameraInput::Registry("../../etc/passwd".into()),
            )
            .unwrap_err();
        assert!(
            err.to_string().starts_with("`camera.registry_name`"),
            "{err}"
        );
        let err = emb
            .camera(&camera, robot, CameraInput::Registry("x".repeat(129)))
            .unwrap_err();
        assert!(err.to_string().contains("at most 128 bytes"), "{err}");
    }

    #[test]
    fn camera_size_and_render_size_are_bounded() {
        let emb = registry();
        let root = FieldPath::root("camera");
        let robot = emb.robot(&root, "franka_panda").unwrap();
        let mut spec = robot.cameras().values().next().unwrap().spec().clone();
        spec.width = 100_000;
        let err = emb
            .camera(&root, robot, CameraInput::Spec(spec.clone()))
            .unwrap_err();
        assert!(err.to_string().starts_with("`camera.intrinsics`"), "{err}");
        assert!(err.to_string().contains("[1, 4096]"), "{err}");
        spec.width = 4096;
        spec.height = 4096;
        spec.cx = 2048.0;
        spec.cy = 2048.0;
        let big = emb.camera(&root, robot, CameraInput::Spec(spec)).unwrap();
        let actions = FieldPath::root("actions");
        check_render_size(&actions, &big, 5).unwrap();
        let err = check_render_size(&actions, &big, 6).unwrap_err();
        assert_eq!(err.field, "actions");
        assert!(err.reason.contains(&MAX_RENDER_BYTES.to_string()), "{err}");
    }

    #[test]
    fn too_many_rows_are_refused_before_copying() {
        let emb = registry();
        let root = FieldPath::root("actions");
        let robot = emb.robot(&root, "franka_panda").unwrap();
        let err = emb
            .trajectory(
                &root,
                robot,
                TrajectoryInput {
                    layout: Some(Layout::Unified),
                    row_width: 28,
                    values: vec![0.0; 28 * (MAX_ACTION_ROWS + 1)],
                    clamp_to_limits: false,
                },
            )
            .unwrap_err();
        assert!(err.to_string().contains("1..=256 rows, got 257"), "{err}");
    }
}
