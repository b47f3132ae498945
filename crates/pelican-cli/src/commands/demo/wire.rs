//! Conversions between the demo's in-memory values and `pelican.v1` messages.

use image::RgbImage;
use pelican_models::evaluator::Checklist;
use pelican_proto::v1;

use crate::error::CliError;

pub fn image(frame: &RgbImage) -> v1::Image {
    v1::Image {
        data: Some(v1::image::Data::Raw(v1::RawImage {
            width: frame.width(),
            height: frame.height(),
            rgb8: frame.as_raw().clone(),
        })),
    }
}

pub fn video(frames: Vec<v1::Image>, fps: f64) -> v1::Video {
    v1::Video { frames, fps }
}

/// Rows in the robot's URDF joint order.
pub fn trajectory(rows: &[Vec<f64>]) -> v1::ActionTrajectory {
    v1::ActionTrajectory {
        layout: v1::ActionLayout::UrdfJointOrder as i32,
        row_width: rows.first().map_or(0, |r| r.len()) as u32,
        values: rows.iter().flatten().copied().collect(),
        clamp_to_limits: false,
    }
}

pub fn checklist(c: &Checklist) -> v1::Checklist {
    v1::Checklist {
        success_criteria: c.success.clone(),
        failure_modes: c.failure.clone(),
    }
}

pub fn camera(name: &str) -> v1::Camera {
    v1::Camera {
        registry_name: name.to_string(),
        ..Default::default()
    }
}

/// A raw RGB8 frame back into an image.
pub fn decode_raw(frame: &v1::Image) -> Result<RgbImage, CliError> {
    match &frame.data {
        Some(v1::image::Data::Raw(raw)) => {
            RgbImage::from_raw(raw.width, raw.height, raw.rgb8.clone()).ok_or_else(|| {
                CliError::Model("a raw frame's size does not match its bytes".into())
            })
        }
        _ => Err(CliError::Model(
            "expected raw RGB8 frames from the server".into(),
        )),
    }
}

/// A gRPC failure of the demo's own calls, with the RPC named.
pub fn rpc(name: &'static str) -> impl FnOnce(tonic::Status) -> CliError {
    move |status| CliError::Model(format!("{name}: {}: {}", status.code(), status.message()))
}
