//! What a loaded world model accepts, checked before a request is queued so that a request the
//! model cannot run is refused with the field at fault instead of failing on the model thread.

use super::request::ValidGenerateRollouts;
use crate::memory::MemoryCost;
use crate::validation::{FieldPath, ValidationError};

/// Bytes held per pixel of an RGB8 frame, and of the same frame as an f32 tensor.
const RGB8: u64 = 3;
const RGB_F32: u64 = 12;

/// How a backbone's working memory grows with a request's shapes, fitted to peak-RSS
/// measurements of this build (docs/ARCHITECTURE.md, "Admission") so that it never falls below
/// what was measured, with a margin of 1.5x at the largest measured size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryModel {
    /// Network activations per predicted pixel (all candidates' frames).
    pub bytes_per_pixel: u64,
    /// Attention over each candidate's tokens (`frames x pixels / pixels_per_token`,
    /// squared); 0 for models without attention across the clip.
    pub bytes_per_token_pair: u64,
    /// Frame pixels per attention token (the tokenizer's patch times the DiT's patch).
    pub pixels_per_token: u64,
}

/// What the model thread needs to know before a request is queued.
#[derive(Debug, Clone)]
pub struct ModelLimits {
    /// Instructions of the task table, in task-id order.
    pub tasks: Vec<String>,
    /// Frames per latent frame after the first (rows must be `1 + factor k`).
    pub temporal_factor: usize,
    /// Pixels per latent token along each side (frame sides must be multiples).
    pub spatial_factor: usize,
    /// The one frame size (square) the model takes, when it takes only one: the pixel-space
    /// model pools and upsamples by a fixed factor. Cameras must match it.
    pub frame_size: Option<u32>,
    /// How working memory grows with the request's shapes.
    pub memory: MemoryModel,
}

impl ModelLimits {
    /// Working memory of `request` on this model: the initial frame (bytes and tensor), each
    /// candidate's action video and predicted frames (bytes and tensors), the network's
    /// activations per pixel and, for attention over the clip, per token pair.
    pub fn memory_cost(&self, request: &ValidGenerateRollouts) -> MemoryCost {
        let (w, h) = request.initial_frame.dimensions();
        let pixels = u64::from(w) * u64::from(h);
        let (m, rows) = (request.num_candidates() as u64, request.rows() as u64);
        let frame_pixels = m * rows * pixels;
        let per_pixel = 2 * (RGB8 + RGB_F32) + self.memory.bytes_per_pixel;
        let tokens = rows * pixels / self.memory.pixels_per_token.max(1);
        let attention = m * tokens * tokens * self.memory.bytes_per_token_pair;
        let bytes = pixels * (RGB8 + RGB_F32) + frame_pixels * per_pixel + attention;
        MemoryCost {
            bytes,
            fields: "candidates",
            shapes: format!("{m} candidates x {rows} frames of {w}x{h} pixels (`camera`)"),
        }
    }

    /// Model-dependent checks: row count, frame size and instruction; returns the task id.
    pub fn check(&self, request: &ValidGenerateRollouts) -> Result<u32, ValidationError> {
        let r = self.temporal_factor;
        let rows = request.rows();
        if rows < 1 + r || !(rows - 1).is_multiple_of(r) {
            return Err(FieldPath::root("candidates")
                .index(0)
                .field("values")
                .error(format!(
                    "the world model needs 1 + {r} k rows (k >= 1: {}, {}, ...), got {rows}",
                    1 + r,
                    1 + 2 * r
                )));
        }
        self.check_frame(
            &FieldPath::root("initial_frame"),
            request.initial_frame.dimensions(),
        )?;
        self.task(&FieldPath::root("instruction"), &request.instruction)
    }

    /// The frame size this model takes (`initial_frame` of a rollout or a session).
    pub fn check_frame(
        &self,
        field: &FieldPath,
        (w, h): (u32, u32),
    ) -> Result<(), ValidationError> {
        if let Some(size) = self.frame_size
            && (w, h) != (size, size)
        {
            return Err(field.error(format!(
                "this world model takes {size}x{size} frames (a camera of that size), got {w}x{h}"
            )));
        }
        let s = self.spatial_factor as u32;
        if !w.is_multiple_of(s) || !h.is_multiple_of(s) {
            return Err(field.error(format!(
                "width and height must be multiples of {s} for the tokenizer, got {w}x{h}"
            )));
        }
        Ok(())
    }

    /// The task id of `instruction` in the checkpoint's task table.
    pub fn task(&self, field: &FieldPath, instruction: &str) -> Result<u32, ValidationError> {
        self.tasks
            .iter()
            .position(|t| *t == instruction)
            .map(|i| i as u32)
            .ok_or_else(|| {
                field.error(format!(
                    "must be one of the {} tasks this checkpoint was trained on: {:?}",
                    self.tasks.len(),
                    self.tasks
                ))
            })
    }

    /// Working memory of an imagination session that may hold `max_frames` frames of
    /// `w x h` in chunks of at most `chunk_rows` rows (docs/ARCHITECTURE.md, "Imagination
    /// sessions"): the kept frames twice (the session's copy and the prefix handed to the
    /// evaluator, bytes and f32 tensors), and one chunk's rollout as one candidate of
    /// `chunk_rows` rows costs in [`ModelLimits::memory_cost`].
    pub fn session_memory_cost(
        &self,
        (w, h): (u32, u32),
        max_frames: usize,
        chunk_rows: usize,
    ) -> MemoryCost {
        let pixels = u64::from(w) * u64::from(h);
        let kept = 2 * max_frames as u64 * pixels * (RGB8 + RGB_F32);
        let rows = chunk_rows as u64;
        let per_pixel = 2 * (RGB8 + RGB_F32) + self.memory.bytes_per_pixel;
        let tokens = rows * pixels / self.memory.pixels_per_token.max(1);
        let attention = tokens * tokens * self.memory.bytes_per_token_pair;
        let chunk = pixels * (RGB8 + RGB_F32) + rows * pixels * per_pixel + attention;
        MemoryCost {
            bytes: kept + chunk,
            fields: "open.max_frames",
            shapes: format!(
                "a session of up to {max_frames} frames of {w}x{h} pixels (`camera`) in chunks \
                 of up to {chunk_rows} rows"
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use image::RgbImage;

    use super::*;
    use crate::embodiment::{CameraInput, Embodiments, TrajectoryInput};
    use crate::world_model::RolloutsInput;
    use crate::world_model::request::tests::scaled_camera;

    /// A one-candidate Panda request with `rows` rows from a `size` x `size` frame.
    fn request(
        emb: &Embodiments,
        size: u32,
        rows: usize,
        instruction: &str,
    ) -> ValidGenerateRollouts {
        let values = (0..rows)
            .flat_map(|_| [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8, 0.03])
            .collect();
        ValidGenerateRollouts::new(
            emb,
            RolloutsInput {
                initial_frame: RgbImage::new(size, size),
                instruction: instruction.into(),
                robot: "franka_panda".into(),
                camera: CameraInput::Spec(scaled_camera(emb, size)),
                candidates: vec![TrajectoryInput {
                    layout: Some(crate::embodiment::Layout::UrdfJointOrder),
                    row_width: 8,
                    values,
                    clamp_to_limits: false,
                }],
                seed: 0,
                sampling_steps: 0,
            },
        )
        .unwrap()
    }

    /// A DiT-like model: temporal factor 4, any frame size divisible by `spatial_factor`.
    fn latent_limits(spatial_factor: usize) -> ModelLimits {
        ModelLimits {
            tasks: vec!["pick".into()],
            temporal_factor: 4,
            spatial_factor,
            frame_size: None,
            memory: MemoryModel {
                bytes_per_pixel: 100,
                bytes_per_token_pair: 10,
                pixels_per_token: 256,
            },
        }
    }

    /// A pixel-space model: one frame per step, 64x64 frames only.
    fn pixel_limits() -> ModelLimits {
        ModelLimits {
            tasks: vec!["pick".into()],
            temporal_factor: 1,
            spatial_factor: 1,
            frame_size: Some(64),
            memory: MemoryModel {
                bytes_per_pixel: 40,
                bytes_per_token_pair: 0,
                pixels_per_token: 1,
            },
        }
    }

    #[test]
    fn row_counts_follow_the_temporal_factor() {
        let limits = latent_limits(8);
        let emb = Embodiments::load(&pelican_embodiment::registry::bundled_robots_dir()).unwrap();
        assert_eq!(limits.check(&request(&emb, 64, 5, "pick")).unwrap(), 0);
        assert_eq!(limits.check(&request(&emb, 64, 9, "pick")).unwrap(), 0);
        for rows in [1, 4, 6] {
            let err = limits.check(&request(&emb, 64, rows, "pick")).unwrap_err();
            assert_eq!(err.field, "candidates[0].values", "{rows} rows");
        }
        let err = limits.check(&request(&emb, 64, 5, "place")).unwrap_err();
        assert_eq!(err.field, "instruction");
    }

    #[test]
    fn a_fixed_frame_size_is_enforced_and_any_row_count_from_two_passes() {
        let limits = pixel_limits();
        let emb = Embodiments::load(&pelican_embodiment::registry::bundled_robots_dir()).unwrap();
        for rows in [2, 3, 17] {
            assert_eq!(
                limits.check(&request(&emb, 64, rows, "pick")).unwrap(),
                0,
                "{rows} rows"
            );
        }
        let err = limits.check(&request(&emb, 32, 5, "pick")).unwrap_err();
        assert_eq!(err.field, "initial_frame");
        assert!(err.to_string().contains("64x64"), "{err}");
    }

    #[test]
    fn memory_grows_with_candidates_frames_and_pixels_and_attention_quadratically() {
        let limits = latent_limits(16);
        let emb = Embodiments::load(&pelican_embodiment::registry::bundled_robots_dir()).unwrap();
        let cost = limits.memory_cost(&request(&emb, 64, 5, "pick"));
        // 64x64 pixels; one candidate of 5 frames; 16 tokens per frame, 80 per clip.
        let pixels = 64 * 64;
        let expected = pixels * 15 + 5 * pixels * (2 * 15 + 100) + 80 * 80 * 10;
        assert_eq!(cost.bytes, expected);
        assert_eq!(cost.fields, "candidates");
        assert!(
            cost.shapes.contains("1 candidates x 5 frames of 64x64"),
            "{}",
            cost.shapes
        );
        // Four times the pixels: four times the frames' share, sixteen times attention's.
        let big = limits.memory_cost(&request(&emb, 128, 5, "pick"));
        assert_eq!(
            big.bytes,
            4 * pixels * 15 + 5 * 4 * pixels * 130 + 320 * 320 * 10
        );
    }
}
