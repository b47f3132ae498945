//! Embodiment layer of pelican (report Sec. 3.2 and Sec. 4.9; docs/ARCHITECTURE.md "Contracts").
//!
//! Turns robot configurations into the two synchronized action conditions of the world model:
//! the 28-d unified action value and the camera-aligned, URDF-rendered skeleton action video.
//!
//! Module map:
//! - [`error`]: the crate's one error enum.
//! - [`urdf_model`]: the kinematic tree read from a URDF with urdf-rs; URDF joint order; limit
//!   checks.
//! - [`fk`]: forward kinematics of every link (nalgebra), and the `pelican fk` report.
//! - [`layout`]: the unified 28-d layout and Psi (pack / unpack, slot mask).
//! - [`registry`]: the robot registry under `robots/` (URDF + `robot.toml`), registry queries.
//! - [`camera`]: pinhole + Brown-Conrady projection with OpenCV axes.
//! - [`raster`]: anti-aliased RGB8 lines and discs that touch only pixels near primitives.
//! - [`render`]: the skeleton action-video renderer (black background or overlay).
//! - [`video_io`]: PNG and GIF writers and `pelican render`'s render-to-directory.
//! - [`chunk`]: chunk interpolation and action-value encoder inputs.
//! - [`ik`]: damped-least-squares IK and Cartesian retargeting between robots.
//! - [`motions`]: scripted example motions (Panda pick via IK, bimanual wave).
//!
//! Entry points for the service and the CLI (each command is one call):
//! - `pelican fk`: [`fk_report_from_urdf`]`(urdf, &joints, Clamp::Reject)` -> [`FkReport`],
//!   serialised as `{"links":{"<link>":{"position":[x,y,z],"rotation":[r00..r22]}}}`.
//! - `pelican project`: `serde_json::from_value::<`[`Camera`]`>(..)?` then
//!   [`Camera::project`]`(&points)` -> `Vec<Option<[f64; 2]>>` (None behind the camera).
//! - `pelican render`: [`Registry::load`] -> [`Registry::get`] -> [`Robot::camera`] ->
//!   [`render_to_dir`]`(robot, camera, ActionRows::Unified(..) | ActionRows::Native(..),
//!   clamp, dir, fps)` writes `frame_0000.png..` and `action_video.gif`;
//!   [`render_action_video`] / [`render_overlay`] return frames in memory. Plain rows become
//!   unified rows with [`layout::unified_rows`].
//! - Registry queries: [`Registry::names`], [`Robot::describe`] -> [`RobotDescription`]
//!   (joint names, limits, unified slots, slot mask, sides, cameras).
//! - Engine: [`UnifiedMapping::pack`] / [`UnifiedMapping::unpack`] (Psi^-1 / Psi),
//!   [`chunk::interpolate_chunk`], [`chunk::action_value_inputs`], [`ik::retarget`].
//!
//! The bundled registry lives in `robots/` ([`registry::bundled_robots_dir`]).

pub mod camera;
pub mod chunk;
pub mod error;
pub mod fk;
pub mod ik;
pub mod layout;
pub mod motions;
pub mod raster;
pub mod registry;
pub mod render;
pub mod urdf_model;
pub mod video_io;

pub use camera::{Camera, CameraSpec};
pub use error::{EmbodimentError, Result};
pub use fk::{FkReport, LinkPoseReport, fk_report_from_urdf};
pub use layout::{Side, UNIFIED_DIM, UnifiedMapping, UnifiedRow};
pub use raster::Canvas;
pub use registry::{Registry, Robot, RobotDescription};
pub use render::{ActionRows, RenderStyle, SkeletonRenderer, render_action_video, render_overlay};
pub use urdf_model::{Clamp, KinematicModel, MAX_URDF_BYTES, MAX_URDF_LINKS};
pub use video_io::{RenderOutput, render_to_dir, write_gif, write_png};
