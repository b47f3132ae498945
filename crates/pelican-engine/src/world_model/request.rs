//! A rollout request checked against the limits that hold for every world model: a known
//! robot and camera, a frame of the camera's size, a non-empty instruction, 1..=32 valid
//! trajectories of one row count, and a bounded action-video size.

use image::RgbImage;
use pelican_embodiment::chunk::interpolate_chunk;
use pelican_embodiment::{Camera, Robot};

use super::{MAX_CANDIDATES, MAX_INSTRUCTION_BYTES, MAX_ROLLOUT_PIXELS, MAX_SAMPLING_STEPS};
use crate::embodiment::{
    CameraInput, Embodiments, MAX_ACTION_ROWS, TrajectoryInput, ValidTrajectory,
};
use crate::error::EngineError;
use crate::validation::{FieldPath, ValidationError, check_count};

/// A rollout request as the caller gave it (the initial frame already decoded).
#[derive(Debug, Clone)]
pub struct RolloutsInput {
    pub initial_frame: RgbImage,
    pub instruction: String,
    pub robot: String,
    pub camera: CameraInput,
    pub candidates: Vec<TrajectoryInput>,
    pub seed: u64,
    /// 0: the causal student; otherwise Euler steps of the bidirectional model.
    pub sampling_steps: u32,
}

/// A rollout request whose model-independent limits hold: a known robot and camera, a frame of
/// the camera's size, a non-empty instruction, 1..=32 valid trajectories of one row count.
#[derive(Debug, Clone)]
pub struct ValidGenerateRollouts {
    pub(super) initial_frame: RgbImage,
    pub(super) instruction: String,
    pub(super) robot: Robot,
    pub(super) camera: Camera,
    pub(super) candidates: Vec<ValidTrajectory>,
    pub(super) seed: u64,
    pub(super) sampling_steps: u32,
}

impl ValidGenerateRollouts {
    pub fn new(embodiments: &Embodiments, input: RolloutsInput) -> Result<Self, EngineError> {
        let RolloutsInput {
            initial_frame,
            instruction,
            robot,
            camera,
            candidates,
            seed,
            sampling_steps,
        } = input;
        let instruction_field = FieldPath::root("instruction");
        if instruction.is_empty() {
            return Err(instruction_field.error("must not be empty").into());
        }
        if instruction.len() > MAX_INSTRUCTION_BYTES {
            return Err(instruction_field
                .error(format!(
                    "must be at most {MAX_INSTRUCTION_BYTES} bytes, got {}",
                    instruction.len()
                ))
                .into());
        }
        if sampling_steps > MAX_SAMPLING_STEPS {
            return Err(FieldPath::root("sampling_steps")
                .error(format!(
                    "must be at most {MAX_SAMPLING_STEPS}, got {sampling_steps}"
                ))
                .into());
        }
        let robot = embodiments
            .robot(&FieldPath::root("robot"), &robot)?
            .clone();
        let camera = embodiments.camera(&FieldPath::root("camera"), &robot, camera)?;
        let (w, h) = initial_frame.dimensions();
        if (w, h) != (camera.width(), camera.height()) {
            return Err(FieldPath::root("initial_frame")
                .error(format!(
                    "must be the camera's size {}x{}, got {w}x{h}",
                    camera.width(),
                    camera.height()
                ))
                .into());
        }
        let root = FieldPath::root("candidates");
        check_count(&root, candidates.len(), 1, MAX_CANDIDATES)?;
        let mut valid: Vec<ValidTrajectory> = Vec::with_capacity(candidates.len());
        for (i, trajectory) in candidates.into_iter().enumerate() {
            let field = root.index(i);
            let t = embodiments.trajectory(&field, &robot, trajectory)?;
            let rows = valid.first().map(|first| first.rows().len());
            if let Some(expected) = rows.filter(|&n| n != t.rows().len()) {
                return Err(field
                    .field("values")
                    .error(format!(
                        "every candidate must have the same number of rows: candidates[0] has \
                         {expected}, this one has {}",
                        t.rows().len()
                    ))
                    .into());
            }
            valid.push(t);
        }
        let request = Self {
            initial_frame,
            instruction,
            robot,
            camera,
            candidates: valid,
            seed,
            sampling_steps,
        };
        request.check_pixels(&root)?;
        Ok(request)
    }

    /// The action videos of all candidates stay within [`MAX_ROLLOUT_PIXELS`].
    fn check_pixels(&self, field: &FieldPath) -> Result<(), ValidationError> {
        let (m, rows) = (self.num_candidates() as u64, self.rows() as u64);
        let (w, h) = (
            u64::from(self.camera.width()),
            u64::from(self.camera.height()),
        );
        let pixels = m * rows * w * h;
        if pixels > MAX_ROLLOUT_PIXELS {
            return Err(field.error(format!(
                "candidates x rows x width x height must be at most {MAX_ROLLOUT_PIXELS} pixels \
                 (action videos are rendered at the camera's size), got {m} x {rows} x {w} x {h} \
                 = {pixels}"
            )));
        }
        Ok(())
    }

    pub fn num_candidates(&self) -> usize {
        self.candidates.len()
    }

    /// Rows per candidate (all candidates have the same count).
    pub fn rows(&self) -> usize {
        self.candidates[0].rows().len()
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    pub fn initial_frame(&self) -> &RgbImage {
        &self.initial_frame
    }

    pub fn instruction(&self) -> &str {
        &self.instruction
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Candidate rows in the robot's URDF joint order.
    pub fn candidate_rows(&self) -> impl ExactSizeIterator<Item = &[Vec<f64>]> + '_ {
        self.candidates.iter().map(|c| c.rows())
    }

    /// Resamples every candidate to `rows` rows (report Sec. 4.7: a policy's chunk is
    /// interpolated to the world model's frame count): linear interpolation along the
    /// polyline from the first row (the current state) through the others, so joint limits
    /// that held for the given rows hold for the new ones.
    pub fn resample(self, rows: usize) -> Result<Self, EngineError> {
        let field = FieldPath::root("interpolate_to");
        check_count(&field, rows, 2, MAX_ACTION_ROWS)?;
        let candidates = self
            .candidates
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let native = c.rows();
                interpolate_chunk(&native[0], &native[1..], rows)
                    .map(ValidTrajectory::from_checked_rows)
                    .map_err(|e| {
                        EngineError::Invalid(
                            FieldPath::root("candidates")
                                .index(i)
                                .error(format!("cannot interpolate: {e}")),
                        )
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let resampled = Self { candidates, ..self };
        resampled.check_pixels(&field)?;
        Ok(resampled)
    }

    /// Feeds everything that determines the rollouts into `hasher` (content-addressed caches).
    pub fn fingerprint(&self, hasher: &mut sha2::Sha256) {
        use sha2::Digest;
        let (w, h) = self.initial_frame.dimensions();
        hasher.update(w.to_le_bytes());
        hasher.update(h.to_le_bytes());
        hasher.update(self.initial_frame.as_raw());
        for text in [self.instruction.as_str(), self.robot.name()] {
            hasher.update((text.len() as u64).to_le_bytes());
            hasher.update(text.as_bytes());
        }
        // Debug formatting of f64 round-trips exactly, so equal specs hash equally.
        let camera = format!("{:?}", self.camera.spec());
        hasher.update((camera.len() as u64).to_le_bytes());
        hasher.update(camera.as_bytes());
        hasher.update((self.candidates.len() as u64).to_le_bytes());
        for c in &self.candidates {
            hasher.update((c.rows().len() as u64).to_le_bytes());
            for v in c.rows().iter().flatten() {
                hasher.update(v.to_bits().to_le_bytes());
            }
        }
        hasher.update(self.seed.to_le_bytes());
        hasher.update(self.sampling_steps.to_le_bytes());
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// The Panda's first registry camera scaled to `size x size` pixels.
    pub(in crate::world_model) fn scaled_camera(
        emb: &Embodiments,
        size: u32,
    ) -> pelican_embodiment::CameraSpec {
        let robot = emb.registry().get("franka_panda").unwrap();
        let spec = robot.cameras().values().next().unwrap().spec().clone();
        let (sx, sy) = (
            f64::from(size) / f64::from(spec.width),
            f64::from(size) / f64::from(spec.height),
        );
        pelican_embodiment::CameraSpec {
            fx: spec.fx * sx,
            fy: spec.fy * sy,
            cx: spec.cx * sx,
            cy: spec.cy * sy,
            width: size,
            height: size,
            ..spec
        }
    }

    #[test]
    fn action_video_pixels_are_bounded() {
        let emb = Embodiments::load(&pelican_embodiment::registry::bundled_robots_dir()).unwrap();
        let request = |size: u32, candidates: usize, rows: usize| {
            let values: Vec<f64> = (0..rows)
                .flat_map(|_| [0.0, -0.3, 0.0, -2.0, 0.0, 1.8, 0.8, 0.03])
                .collect();
            ValidGenerateRollouts::new(
                &emb,
                RolloutsInput {
                    initial_frame: RgbImage::new(size, size),
                    instruction: "pick".into(),
                    robot: "franka_panda".into(),
                    camera: CameraInput::Spec(scaled_camera(&emb, size)),
                    candidates: (0..candidates)
                        .map(|_| TrajectoryInput {
                            layout: Some(crate::embodiment::Layout::UrdfJointOrder),
                            row_width: 8,
                            values: values.clone(),
                            clamp_to_limits: false,
                        })
                        .collect(),
                    seed: 0,
                    sampling_steps: 0,
                },
            )
        };
        // 32 x 64 x 512 x 512 = 2^29 pixels: at the limit.
        request(512, 32, 64).unwrap();
        let err = request(512, 32, 65).unwrap_err().to_string();
        assert!(err.starts_with("`candidates`"), "{err}");
        assert!(err.contains(&MAX_ROLLOUT_PIXELS.to_string()), "{err}");
        // Interpolation multiplies the rows: checked again.
        let small = request(2048, 1, 2).unwrap();
        let err = small.resample(256).unwrap_err().to_string();
        assert!(err.starts_with("`interpolate_to`"), "{err}");
    }
}
