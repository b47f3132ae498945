//! Simulator episodes in the episode format (`manifest.json` + `episodes.safetensors`,
//! `pelican_data::episodes`) and the training clips made from them.
//!
//! Only what the evaluator learns from is read: `rgb u8 [N, F, H, W, 3]`, `success u8 [N]`,
//! `progress u8 [N]` (0..=4) and `valid u8 [N]`, plus the task's instruction and checklist.
//! The file is read whole and the other tensors (action videos, joints) are dropped at once.
//!
//! Validity negatives. Simulator episodes are valid by construction, so the validity head
//! would never see a negative. [`Corruption`] makes physically impossible clips out of real
//! ones, deterministically from the training seed:
//! - `Shuffle`: frame 0 (the real conditioning frame) stays, the others are permuted (the arm
//!   and objects jump back and forth);
//! - `Splice`: the first part of one episode, the rest of another episode of the same task
//!   (objects and arm teleport at the cut);
//! - `Stall`: the world freezes from a frame in the first half until the second-last frame,
//!   then jumps to the real last frame (a frozen generation that teleports to its end state).
//!
//! A corrupted clip is labelled valid = 0; it trains only the validity head (its success and
//! progress labels would be meaningless, so those losses skip it).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use safetensors::{Dtype, SafeTensors};
use serde::{Deserialize, Serialize};

use pelican_data::episodes::{
    FORMAT, MANIFEST_FILE, Manifest, ManifestTask, TENSORS_FILE, read_manifest, write_manifest,
};

use super::error::{Result, data_err, io_err};
use super::io::{RawTensor, write};
use pelican_models::evaluator::heads::PROGRESS_LEVELS;
use pelican_models::evaluator::{Checklist, RgbFrame};

/// Labels of one episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeLabels {
    /// Task checker at the last frame.
    pub success: bool,
    /// Five-level progress 0..=4 (4 = success).
    pub progress: u8,
    /// Physically valid video.
    pub valid: bool,
}

/// The task shown to the evaluator with every clip of a dataset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TaskText {
    pub name: String,
    pub instruction: String,
    pub checklist: Checklist,
}

/// One dataset folder held in memory.
#[derive(Debug, Clone)]
pub struct EpisodeSet {
    /// Where it was read from (empty for a set built in memory).
    pub dir: PathBuf,
    pub task: TaskText,
    /// Frames per second of the videos.
    pub fps: f64,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    rgb: Vec<u8>,
    labels: Vec<EpisodeLabels>,
}

fn u8_vector(st: &SafeTensors<'_>, name: &str, n: usize, path: &Path) -> Result<Vec<u8>> {
    let t = st
        .tensor(name)
        .map_err(|_| data_err(path, format!("missing tensor `{name}`")))?;
    if t.dtype() != Dtype::U8 || t.shape() != [n] {
        return Err(data_err(
            path,
            format!(
                "`{name}` must be u8 [{n}], got {:?} {:?}",
                t.dtype(),
                t.shape()
            ),
        ));
    }
    Ok(t.data().to_vec())
}

impl EpisodeSet {
    /// Builds a set from frames `rgb` (u8, `[N, F, H, W, 3]` row-major) and labels, checking
    /// sizes and label ranges.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        task: TaskText,
        fps: f64,
        frames: usize,
        height: usize,
        width: usize,
        rgb: Vec<u8>,
        labels: Vec<EpisodeLabels>,
    ) -> Result<Self> {
        let here = Path::new("");
        Self::checked(here, task, fps, frames, height, width, rgb, labels)
    }

    #[allow(clippy::too_many_arguments)]
    fn checked(
        dir: &Path,
        task: TaskText,
        fps: f64,
        frames: usize,
        height: usize,
        width: usize,
        rgb: Vec<u8>,
        labels: Vec<EpisodeLabels>,
    ) -> Result<Self> {
        if frames == 0 || height == 0 || width == 0 {
            return Err(data_err(dir, "frames, height and width must be positive"));
        }
        if !(fps.is_finite() && fps > 0.0) {
            return Err(data_err(dir, format!("fps {fps} must be positive")));
        }
        let per = frames * height * width * 3;
        if rgb.len() != labels.len() * per {
            return Err(data_err(
                dir,
                format!(
                    "rgb holds {} bytes, {} episodes of {frames} x {height} x {width} x 3 need {}",
                    rgb.len(),
                    labels.len(),
                    labels.len() * per
                ),
            ));
        }
        if let Some(i) = labels
            .iter()
            .position(|l| usize::from(l.progress) >= PROGRESS_LEVELS)
        {
            return Err(data_err(
                dir,
                format!(
                    "episode {i}: progress {} is not in 0..={}",
                    labels[i].progress,
                    PROGRESS_LEVELS - 1
                ),
            ));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            task,
            fps,
            frames,
            width,
            height,
            rgb,
            labels,
        })
    }

    /// Reads `dir/manifest.json` and `dir/episodes.safetensors`.
    pub fn load(dir: &Path) -> Result<Self> {
        let m = read_manifest(dir)?;
        let fps = m.fps.ok_or_else(|| {
            data_err(
                &dir.join(MANIFEST_FILE),
                "`fps` is missing (the prompt's timestamps need it)",
            )
        })?;
        let (width, height) = (m.width as usize, m.height as usize);
        let path = dir.join(TENSORS_FILE);
        let bytes = std::fs::read(&path).map_err(io_err(&path))?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| data_err(&path, e.to_string()))?;
        let rgb = st
            .tensor("rgb")
            .map_err(|_| data_err(&path, "missing tensor `rgb`"))?;
        let want = [m.episodes, m.frames, height, width, 3];
        if rgb.dtype() != Dtype::U8 || rgb.shape() != want {
            return Err(data_err(
                &path,
                format!(
                    "`rgb` must be u8 {want:?} (from the manifest), got {:?} {:?}",
                    rgb.dtype(),
                    rgb.shape()
                ),
            ));
        }
        let n = m.episodes;
        let success = u8_vector(&st, "success", n, &path)?;
        let progress = u8_vector(&st, "progress", n, &path)?;
        let valid = u8_vector(&st, "valid", n, &path)?;
        let labels = (0..n)
            .map(|i| EpisodeLabels {
                success: success[i] != 0,
                progress: progress[i],
                valid: valid[i] != 0,
            })
            .collect();
        let task = TaskText {
            name: m.task.name,
            instruction: m.task.instruction,
            checklist: m.task.checklist,
        };
        Self::checked(
            dir,
            task,
            fps,
            m.frames,
            height,
            width,
            rgb.data().to_vec(),
            labels,
        )
    }

    /// Writes the set as a dataset folder (manifest, `rgb` and the label tensors; the
    /// simulator-only tensors `action_video`, `unified`, `joints` are not written).
    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let n = self.labels.len();
        let successes = self.labels.iter().filter(|l| l.success).count();
        let manifest = Manifest {
            format: FORMAT.into(),
            task: ManifestTask {
                name: self.task.name.clone(),
                instruction: self.task.instruction.clone(),
                checklist: self.task.checklist.clone(),
            },
            robot: String::new(),
            camera: String::new(),
            camera_spec: None,
            width: self.width as u32,
            height: self.height as u32,
            frames: self.frames,
            fps: Some(self.fps),
            split: Some("train".into()),
            seeds: None,
            policies: Vec::new(),
            episodes: n,
            successes,
            generator: "pelican-train EpisodeSet::save".into(),
            extra: Default::default(),
        };
        write_manifest(dir, &manifest)?;
        let u8s = |f: &dyn Fn(&EpisodeLabels) -> u8| RawTensor {
            dtype: Dtype::U8,
            shape: vec![n],
            bytes: self.labels.iter().map(f).collect(),
        };
        let mut t = BTreeMap::new();
        t.insert(
            "rgb".to_string(),
            RawTensor {
                dtype: Dtype::U8,
                shape: vec![n, self.frames, self.height, self.width, 3],
                bytes: self.rgb.clone(),
            },
        );
        t.insert("success".into(), u8s(&|l| u8::from(l.success)));
        t.insert("progress".into(), u8s(&|l| l.progress));
        t.insert("valid".into(), u8s(&|l| u8::from(l.valid)));
        write(&t, &dir.join(TENSORS_FILE))
    }

    pub fn len(&self) -> usize {
        self.labels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    pub fn labels(&self, i: usize) -> EpisodeLabels {
        self.labels[i]
    }

    /// The frames of episode `i` (`i < len()`).
    pub fn frames_of(&self, i: usize) -> Vec<RgbFrame> {
        let per_frame = self.height * self.width * 3;
        let start = i * self.frames * per_frame;
        (0..self.frames)
            .map(|f| {
                let a = start + f * per_frame;
                RgbFrame {
                    width: self.width,
                    height: self.height,
                    data: self.rgb[a..a + per_frame].to_vec(),
                }
            })
            .collect()
    }
}

/// A way to turn a real clip into a physically impossible one (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Corruption {
    Shuffle,
    Splice,
    Stall,
}

impl Corruption {
    pub const ALL: [Corruption; 3] = [Self::Shuffle, Self::Splice, Self::Stall];
}

/// Applies `kind` to `frames` (`partner`: the other episode of a splice; without one a
/// splice falls back to a shuffle). Clips of fewer than 3 frames are returned reversed.
pub fn corrupt(
    frames: &[RgbFrame],
    partner: Option<&[RgbFrame]>,
    kind: Corruption,
    rng: &mut ChaCha8Rng,
) -> Vec<RgbFrame> {
    let n = frames.len();
    if n < 3 {
        return frames.iter().rev().cloned().collect();
    }
    match (kind, partner) {
        (Corruption::Splice, Some(other))
            if other.len() == n && other[0].width == frames[0].width =>
        {
            let cut = rng.random_range(n / 3..=(2 * n / 3).max(n / 3));
            frames[..cut].iter().chain(&other[cut..]).cloned().collect()
        }
        (Corruption::Stall, _) => {
            let k = rng.random_range(n / 4..=(n / 2).max(n / 4)).max(1);
            let mut out = frames[..=k].to_vec();
            while out.len() < n - 1 {
                out.push(frames[k].clone());
            }
            out.push(frames[n - 1].clone());
            out
        }
        (Corruption::Shuffle | Corruption::Splice, _) => {
            let mut order: Vec<usize> = (1..n).collect();
            loop {
                for i in (1..order.len()).rev() {
                    let j = rng.random_range(0..=i);
                    order.swap(i, j);
                }
                if order.windows(2).any(|w| w[0] > w[1]) {
                    break;
                }
            }
            std::iter::once(0)
                .chain(order)
                .map(|i| frames[i].clone())
                .collect()
        }
    }
}

/// A toy task for tests and smoke runs, in the simulator's format: a red cube slides over a
/// grey table towards a green plate. Successful episodes (every other one) end with the cube
/// on the plate (progress 4); the others stop part of the way or drift elsewhere (progress
/// 0..=3 by the fraction of the way covered). Deterministic in `seed`.
pub fn synthetic_set(episodes: usize, frames: usize, side: usize, seed: u64) -> Result<EpisodeSet> {
    use rand::SeedableRng;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let per = frames * side * side * 3;
    let mut rgb = Vec::with_capacity(episodes * per);
    let mut labels = Vec::with_capacity(episodes);
    let s = side as f64;
    let cube = (side / 8).max(2) as f64;
    let plate = (side / 5).max(3) as f64;
    for e in 0..episodes {
        let success = e % 2 == 0;
        let start = (
            rng.random_range(0.1..0.4) * s,
            rng.random_range(0.1..0.9) * s,
        );
        let goal = (
            rng.random_range(0.6..0.85) * s,
            rng.random_range(0.15..0.85) * s,
        );
        // Failures cover part of the way, or go somewhere else.
        let (reach, end) = if success {
            (1.0, goal)
        } else if rng.random::<bool>() {
            let f = rng.random_range(0.0..0.9);
            (
                f,
                (
                    start.0 + f * (goal.0 - start.0),
                    start.1 + f * (goal.1 - start.1),
                ),
            )
        } else {
            (0.5, (goal.0, (goal.1 + 0.45 * s) % s))
        };
        let progress = if success {
            4
        } else {
            ((reach * 4.0).floor() as u8).min(3)
        };
        for f in 0..frames {
            let t = if frames > 1 {
                f as f64 / (frames - 1) as f64
            } else {
                0.0
            };
            let (cx, cy) = (
                start.0 + t * (end.0 - start.0),
                start.1 + t * (end.1 - start.1),
            );
            for y in 0..side {
                for x in 0..side {
                    let (fx, fy) = (x as f64 + 0.5, y as f64 + 0.5);
                    let on =
                        |px: f64, py: f64, r: f64| (fx - px).abs() <= r && (fy - py).abs() <= r;
                    let px = if on(cx, cy, cube / 2.0) {
                        [220, 40, 30]
                    } else if on(goal.0, goal.1, plate / 2.0) {
                        [40, 180, 60]
                    } else {
                        let shade = 110 + ((x + y) % 7) as u8;
                        [shade, shade, shade + 10]
                    };
                    rgb.extend_from_slice(&px);
                }
            }
        }
        labels.push(EpisodeLabels {
            success,
            progress,
            valid: true,
        });
    }
    EpisodeSet::new(
        TaskText {
            name: "slide_cube".into(),
            instruction: "slide the red cube onto the green plate".into(),
            checklist: Checklist {
                success: vec!["the cube rests on the plate".into()],
                failure: vec!["the cube is off the plate".into()],
            },
        },
        4.0,
        frames,
        side,
        side,
        rgb,
        labels,
    )
}
