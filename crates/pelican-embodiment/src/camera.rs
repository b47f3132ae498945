//! Pinhole camera with optional Brown-Conrady distortion (report Sec. 3.2, Eq. "p = Pi(K,
//! T_cam, T_j)"). `T_cam` maps reference (URDF root) coordinates to camera coordinates in
//! OpenCV axes: x right, y down, z forward. The distortion model and its coefficient order
//! (k1, k2, p1, p2, k3) are OpenCV's; `tests/camera_parity.rs` proves the projection against
//! `cv2.projectPoints`.

use nalgebra::{Matrix3, Point3, Vector3};

use crate::error::{EmbodimentError, Result};

/// Points closer to the image plane than this (camera z, metres) are "behind the camera".
pub const MIN_DEPTH: f64 = 1e-9;

/// Wire form of a camera, as in registry TOML and CLI JSON:
/// `{"fx","fy","cx","cy","width","height","T_cam":[16 row-major],"distortion":[k1,k2,p1,p2,k3]?}`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// Focal length in x (px).
    pub fx: f64,
    /// Focal length in y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Image width (px).
    pub width: u32,
    /// Image height (px).
    pub height: u32,
    /// Reference-to-camera 4x4 transform, row-major.
    #[serde(rename = "T_cam")]
    pub t_cam: Vec<f64>,
    /// Brown-Conrady coefficients k1, k2, p1, p2, k3 (none: no distortion).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Vec<f64>>,
}

/// A validated camera.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "CameraSpec", into = "CameraSpec")]
pub struct Camera {
    spec: CameraSpec,
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    distortion: Option<[f64; 5]>,
}

impl TryFrom<CameraSpec> for Camera {
    type Error = EmbodimentError;

    fn try_from(spec: CameraSpec) -> Result<Self> {
        Camera::new(spec)
    }
}

impl From<Camera> for CameraSpec {
    fn from(camera: Camera) -> Self {
        camera.spec
    }
}

fn camera_err(field: &'static str, message: impl Into<String>) -> EmbodimentError {
    EmbodimentError::Camera {
        field,
        message: message.into(),
    }
}

impl Camera {
    /// Validates a camera: positive finite focal lengths, finite principal point, non-zero
    /// size, a rigid `T_cam` (orthonormal rotation with determinant 1 to 1e-6, bottom row
    /// 0 0 0 1) and five finite distortion coefficients if given.
    pub fn new(spec: CameraSpec) -> Result<Self> {
        for (field, v) in [("fx", spec.fx), ("fy", spec.fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(camera_err(
                    field,
                    format!("must be finite and > 0, got {v}"),
                ));
            }
        }
        for (field, v) in [("cx", spec.cx), ("cy", spec.cy)] {
            if !v.is_finite() {
                return Err(camera_err(field, format!("must be finite, got {v}")));
            }
        }
        if spec.width == 0 || spec.height == 0 {
            return Err(camera_err(
                "width/height",
                format!("must be > 0, got {}x{}", spec.width, spec.height),
            ));
        }
        if spec.t_cam.len() != 16 {
            return Err(camera_err(
                "T_cam",
                format!("needs 16 row-major values, got {}", spec.t_cam.len()),
            ));
        }
        if let Some(i) = spec.t_cam.iter().position(|v| !v.is_finite()) {
            return Err(camera_err("T_cam", format!("entry {i} is not finite")));
        }
        let m = &spec.t_cam;
        let bottom = [m[12], m[13], m[14], m[15]];
        if bottom != [0.0, 0.0, 0.0, 1.0] {
            return Err(camera_err(
                "T_cam",
                format!("bottom row must be [0, 0, 0, 1], got {bottom:?}"),
            ));
        }
        let rotation = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
        let orthonormal_error = (rotation.transpose() * rotation - Matrix3::identity())
            .abs()
            .max();
        if orthonormal_error > 1e-6 || rotation.determinant() < 0.0 {
            return Err(camera_err(
                "T_cam",
                format!(
                    "rotation part must be a proper rotation (|R^T R - I| = {orthonormal_error:.3e}, det = {:.6})",
                    rotation.determinant()
                ),
            ));
        }
        let translation = Vector3::new(m[3], m[7], m[11]);
        let distortion = match &spec.distortion {
            None => None,
            Some(d) if d.len() != 5 => {
                return Err(camera_err(
                    "distortion",
                    format!("needs [k1, k2, p1, p2, k3], got {} values", d.len()),
                ));
            }
            Some(d) if d.iter().any(|v| !v.is_finite()) => {
                return Err(camera_err("distortion", "coefficients must be finite"));
            }
            Some(d) => Some([d[0], d[1], d[2], d[3], d[4]]),
        };
        Ok(Self {
            spec,
            rotation,
            translation,
            distortion,
        })
    }

    /// The wire form.
    pub fn spec(&self) -> &CameraSpec {
        &self.spec
    }

    /// Image width (px).
    pub fn width(&self) -> u32 {
        self.spec.width
    }

    /// Image height (px).
    pub fn height(&self) -> u32 {
        self.spec.height
    }

    /// Reference point -> camera coordinates.
    pub fn to_camera(&self, p: &Point3<f64>) -> Vector3<f64> {
        self.rotation * p.coords + self.translation
    }

    /// Camera coordinates -> pixel (None when z < MIN_DEPTH, i.e. behind the camera).
    pub fn project_camera_point(&self, pc: &Vector3<f64>) -> Option<[f64; 2]> {
        if pc.z.is_nan() || pc.z < MIN_DEPTH {
            return None;
        }
        let (mut x, mut y) = (pc.x / pc.z, pc.y / pc.z);
        if let Some([k1, k2, p1, p2, k3]) = self.distortion {
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            (x, y) = (xd, yd);
        }
        Some([
            self.spec.fx * x + self.spec.cx,
            self.spec.fy * y + self.spec.cy,
        ])
    }

    /// Reference point -> pixel (None behind the camera).
    pub fn project_point(&self, p: &Point3<f64>) -> Option<[f64; 2]> {
        self.project_camera_point(&self.to_camera(p))
    }

    /// Projects many reference points; points behind the camera are None.
    pub fn project(&self, points: &[[f64; 3]]) -> Vec<Option<[f64; 2]>> {
        points
            .iter()
            .map(|p| self.project_point(&Point3::new(p[0], p[1], p[2])))
            .collect()
    }
}
