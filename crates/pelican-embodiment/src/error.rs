//! The one error type of the embodiment layer. Every variant names the offending field, row,
//! column or joint and, where one applies, the limit that was broken.

use std::path::PathBuf;

/// Errors of the embodiment layer (registry, layout, kinematics, camera, rendering, IK).
#[derive(Debug, thiserror::Error)]
pub enum EmbodimentError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The URDF text could not be parsed.
    #[error("URDF {origin}: {message}")]
    UrdfParse {
        /// Where the URDF came from (a path or "string").
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// The URDF parsed but describes something this layer cannot model.
    #[error("URDF {robot}: {message}")]
    UrdfStructure {
        /// The URDF robot name.
        robot: String,
        /// What is wrong.
        message: String,
    },
    /// A registry entry (robot.toml) is malformed or inconsistent with its URDF.
    #[error("robot registry entry {robot}: {message}")]
    Registry {
        /// The robot folder or name.
        robot: String,
        /// What is wrong.
        message: String,
    },
    /// A robot name is not in the registry.
    #[error("unknown robot {name:?}; known robots: {known:?}")]
    UnknownRobot {
        /// The requested name.
        name: String,
        /// The registered names.
        known: Vec<String>,
    },
    /// A joint name is not an actuated joint of the robot.
    #[error("unknown joint {name:?} for {robot}; actuated joints: {known:?}")]
    UnknownJoint {
        /// The robot (URDF name).
        robot: String,
        /// The requested joint.
        name: String,
        /// The actuated joint names.
        known: Vec<String>,
    },
    /// A joint configuration map does not give a value for every actuated joint.
    #[error("missing values for actuated joints {missing:?}")]
    MissingJoints {
        /// The joints without a value.
        missing: Vec<String>,
    },
    /// A row has the wrong number of columns.
    #[error("row {row}: expected {expected} values ({layout}), got {got}")]
    RowWidth {
        /// Zero-based row index.
        row: usize,
        /// Expected width.
        expected: usize,
        /// Actual width.
        got: usize,
        /// Which layout was expected.
        layout: &'static str,
    },
    /// A value is NaN or infinite.
    #[error("row {row}, column {column} ({what}): value {value} is not finite")]
    NonFinite {
        /// Zero-based row index.
        row: usize,
        /// Zero-based column index.
        column: usize,
        /// Joint or slot name.
        what: String,
        /// The value.
        value: f64,
    },
    /// A value lies outside its allowed range and clamping was not requested.
    #[error(
        "row {row}, column {column} ({what}): value {value} outside the limit [{lower}, {upper}]"
    )]
    OutOfLimits {
        /// Zero-based row index.
        row: usize,
        /// Zero-based column index.
        column: usize,
        /// Joint or slot name.
        what: String,
        /// The value.
        value: f64,
        /// Lower limit.
        lower: f64,
        /// Upper limit.
        upper: f64,
    },
    /// A unified slot the robot does not use holds a non-zero value.
    #[error(
        "row {row}, column {column} ({slot}): slot is unused by {robot} and must be 0, got {value}"
    )]
    UnusedSlot {
        /// Zero-based row index.
        row: usize,
        /// Zero-based column index.
        column: usize,
        /// Unified slot name.
        slot: String,
        /// The robot.
        robot: String,
        /// The value.
        value: f64,
    },
    /// A camera description is invalid.
    #[error("camera field {field}: {message}")]
    Camera {
        /// The offending field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A generic argument problem (sizes, counts, options).
    #[error("{field}: {message}")]
    InvalidArgument {
        /// The offending argument or field.
        field: &'static str,
        /// What is wrong.
        message: String,
    },
    /// Encoding a PNG or GIF failed.
    #[error("encoding {path}: {message}")]
    Encode {
        /// The output file.
        path: PathBuf,
        /// The encoder's message.
        message: String,
    },
}

/// Result alias of the embodiment layer.
pub type Result<T> = std::result::Result<T, EmbodimentError>;

pub(crate) fn io_error(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> EmbodimentError {
    let path = path.into();
    move |source| EmbodimentError::Io { path, source }
}

pub(crate) fn invalid(field: &'static str, message: impl Into<String>) -> EmbodimentError {
    EmbodimentError::InvalidArgument {
        field,
        message: message.into(),
    }
}
