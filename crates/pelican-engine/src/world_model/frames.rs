//! Conversions between RGB8 frames and the tokenizers' `[1, 3, T, H, W]` tensors in
//! `[-1, 1]`, and the mapping of model errors onto the engine's.

use candle_core::{Device, Tensor};
use image::RgbImage;
use pelican_models::world_model::WorldModelError;

use crate::error::EngineError;

pub(super) fn internal(e: candle_core::Error) -> EngineError {
    EngineError::Internal(format!("world model tensors: {e}"))
}

pub(super) fn rollout_error(e: WorldModelError) -> EngineError {
    match e {
        WorldModelError::Cancelled { .. } => EngineError::Cancelled {
            stage: "rollout".into(),
        },
        WorldModelError::DeadlineExceeded { .. } => EngineError::DeadlineExceeded {
            stage: "rollout".into(),
        },
        other @ (WorldModelError::Candle(_)
        | WorldModelError::Config { .. }
        | WorldModelError::Input { .. }
        | WorldModelError::Io { .. }
        | WorldModelError::Json { .. }
        | WorldModelError::Checkpoint { .. }) => {
            EngineError::Internal(format!("world model: {other}"))
        }
    }
}

/// RGB8 frames -> `[1, 3, T, H, W]` in `[-1, 1]` (the tokenizer's input range).
pub fn frames_to_tensor(frames: &[RgbImage]) -> Result<Tensor, EngineError> {
    let (w, h) = frames
        .first()
        .map(|f| f.dimensions())
        .ok_or_else(|| EngineError::Internal("no frames to encode".into()))?;
    let (w, h, t) = (w as usize, h as usize, frames.len());
    let mut data = vec![0f32; 3 * t * h * w];
    for (ti, frame) in frames.iter().enumerate() {
        for (i, px) in frame.pixels().enumerate() {
            for c in 0..3 {
                data[((c * t + ti) * h * w) + i] = f32::from(px[c]) / 127.5 - 1.0;
            }
        }
    }
    Tensor::from_vec(data, (1, 3, t, h, w), &Device::Cpu).map_err(internal)
}

/// `[1, 3, T, H, W]` in `[-1, 1]` -> RGB8 frames (rounded to the nearest level).
pub fn tensor_to_frames(video: &Tensor) -> Result<Vec<RgbImage>, candle_core::Error> {
    let (_, _, t, h, w) = video.dims5()?;
    let data = video.flatten_all()?.to_vec1::<f32>()?;
    let to_u8 = |v: f32| ((v.clamp(-1.0, 1.0) + 1.0) * 127.5).round() as u8;
    Ok((0..t)
        .map(|ti| {
            RgbImage::from_fn(w as u32, h as u32, |x, y| {
                let i = y as usize * w + x as usize;
                image::Rgb([0, 1, 2].map(|c| to_u8(data[(c * t + ti) * h * w + i])))
            })
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip_through_the_tokenizer_range() {
        let a = RgbImage::from_fn(8, 4, |x, y| image::Rgb([x as u8 * 30, y as u8 * 60, 255]));
        let b = RgbImage::from_fn(8, 4, |x, _| image::Rgb([0, 128, x as u8]));
        let t = frames_to_tensor(&[a.clone(), b.clone()]).unwrap();
        assert_eq!(t.dims(), &[1, 3, 2, 4, 8]);
        let back = tensor_to_frames(&t).unwrap();
        assert_eq!(back, vec![a, b]);
    }
}
