//! Readers of an episode dataset: [`EpisodeDataset::load`] takes every tensor (tools and
//! tests), [`load_selected`] only what an evaluation run needs of chosen episodes (the
//! initial frame, the commanded joint rows and the labels), read by byte ranges.

use std::path::{Path, PathBuf};

use image::RgbImage;
use safetensors::Dtype;

use super::manifest::{Manifest, read_manifest};
use super::packed::{PackedFile, f32s};
use super::{MANIFEST_FILE, TENSORS_FILE, UNIFIED_DIM};
use crate::error::{Result, format_error};

/// A dataset read back whole: the manifest and every tensor as a flat little-endian-decoded
/// array (row-major, shapes as in the [format](super)). No tensor library needed.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeDataset {
    /// The manifest.
    pub manifest: Manifest,
    /// Episodes N.
    pub episodes: usize,
    /// Frames F.
    pub frames: usize,
    /// Frame height H.
    pub height: usize,
    /// Frame width W.
    pub width: usize,
    /// Joints J (URDF joint order).
    pub joints_dim: usize,
    /// u8 `[N, F, H, W, 3]`.
    pub rgb: Vec<u8>,
    /// u8 `[N, F, H, W, 3]`.
    pub action_video: Vec<u8>,
    /// f32 `[N, F, 28]`.
    pub unified: Vec<f32>,
    /// f32 `[N, F, J]`.
    pub joints: Vec<f32>,
    /// u8 `[N]`.
    pub success: Vec<u8>,
    /// u8 `[N]`.
    pub progress: Vec<u8>,
    /// u8 `[N]`.
    pub valid: Vec<u8>,
    /// u32 `[N]`.
    pub policy: Vec<u32>,
    /// i64 `[N]`.
    pub seed: Vec<i64>,
}

impl EpisodeDataset {
    /// Reads `dir/manifest.json` and `dir/episodes.safetensors`, checking dtypes and shapes
    /// against the manifest.
    pub fn load(dir: &Path) -> Result<Self> {
        let manifest = read_manifest(dir)?;
        let mut file = PackedFile::open(&dir.join(TENSORS_FILE))?;
        let n = manifest.episodes;
        let (f, h, w) = (
            manifest.frames,
            manifest.height as usize,
            manifest.width as usize,
        );
        let j = file
            .tensor("joints", Dtype::F32)?
            .shape
            .get(2)
            .copied()
            .ok_or_else(|| format_error(file.path(), "`joints` must be [N, F, J]"))?;
        let mut read = |name: &str, dtype: Dtype, shape: &[usize]| -> Result<Vec<u8>> {
            let span = file.tensor_shaped(name, dtype, shape)?;
            file.read_all(&span)
        };
        Ok(Self {
            episodes: n,
            frames: f,
            height: h,
            width: w,
            joints_dim: j,
            rgb: read("rgb", Dtype::U8, &[n, f, h, w, 3])?,
            action_video: read("action_video", Dtype::U8, &[n, f, h, w, 3])?,
            unified: f32s(&read("unified", Dtype::F32, &[n, f, UNIFIED_DIM])?),
            joints: f32s(&read("joints", Dtype::F32, &[n, f, j])?),
            success: read("success", Dtype::U8, &[n])?,
            progress: read("progress", Dtype::U8, &[n])?,
            valid: read("valid", Dtype::U8, &[n])?,
            policy: read("policy", Dtype::U32, &[n])?
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            seed: read("seed", Dtype::I64, &[n])?
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            manifest,
        })
    }

    /// Bytes of one frame (H * W * 3).
    pub fn frame_len(&self) -> usize {
        self.height * self.width * 3
    }

    /// RGB frame `frame` of episode `episode` (H x W x 3), if in range.
    pub fn rgb_frame(&self, episode: usize, frame: usize) -> Option<&[u8]> {
        self.frame_slice(&self.rgb, episode, frame)
    }

    /// Action-video frame `frame` of episode `episode`, if in range.
    pub fn action_frame(&self, episode: usize, frame: usize) -> Option<&[u8]> {
        self.frame_slice(&self.action_video, episode, frame)
    }

    fn frame_slice<'a>(&self, data: &'a [u8], episode: usize, frame: usize) -> Option<&'a [u8]> {
        if episode >= self.episodes || frame >= self.frames {
            return None;
        }
        let len = self.frame_len();
        let start = (episode * self.frames + frame) * len;
        data.get(start..start + len)
    }
}

/// What an evaluation run needs of one episode.
#[derive(Debug, Clone)]
pub struct SelectedEpisode {
    /// Row of the packed file.
    pub index: usize,
    /// Initial-condition seed.
    pub seed: i64,
    /// Index into [`Manifest::policies`].
    pub policy: u32,
    /// The simulator's task checker at the last frame.
    pub success: bool,
    /// Frame 0 (the conditioning frame).
    pub initial_frame: RgbImage,
    /// Commanded joint rows in URDF actuated-joint order, frame 0 = the initial state.
    pub joints: Vec<Vec<f64>>,
}

/// One dataset folder with the episodes a selection took from it.
#[derive(Debug, Clone)]
pub struct SelectedEpisodes {
    /// The folder.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// The chosen episodes, in file order.
    pub episodes: Vec<SelectedEpisode>,
}

/// Which episodes to take.
#[derive(Debug, Clone, Copy)]
pub struct Selection<'a> {
    /// Only episodes of this manifest policy name; `None`: every episode.
    pub policy: Option<&'a str>,
    /// At most this many, in file order.
    pub limit: usize,
}

/// Reads the manifest and the selected episodes of `dir` by byte ranges.
pub fn load_selected(dir: &Path, selection: Selection<'_>) -> Result<SelectedEpisodes> {
    let manifest = read_manifest(dir)?;
    let path = dir.join(TENSORS_FILE);
    let mut file = PackedFile::open(&path)?;
    let n = manifest.episodes;
    let rgb = file.tensor("rgb", Dtype::U8)?;
    let joints = file.tensor("joints", Dtype::F32)?;
    let (f, h, w) = match rgb.shape.as_slice() {
        &[rn, f, h, w, 3] if rn == n => (f, h, w),
        other => {
            return Err(format_error(
                &path,
                format!("`rgb` must be [{n}, F, H, W, 3] (manifest: {n} episodes), got {other:?}"),
            ));
        }
    };
    if (w, h, f)
        != (
            manifest.width as usize,
            manifest.height as usize,
            manifest.frames,
        )
    {
        return Err(format_error(
            &path,
            format!(
                "`rgb` frames are {w}x{h} x {f}, the manifest says {}x{} x {}",
                manifest.width, manifest.height, manifest.frames
            ),
        ));
    }
    let joint_count = match joints.shape.as_slice() {
        &[jn, jf, j] if jn == n && jf == f && j > 0 => j,
        other => {
            return Err(format_error(
                &path,
                format!("`joints` must be [{n}, {f}, J] with J >= 1, got {other:?}"),
            ));
        }
    };
    let success = file.tensor_shaped("success", Dtype::U8, &[n])?;
    let policy = file.tensor_shaped("policy", Dtype::U32, &[n])?;
    let seed = file.tensor_shaped("seed", Dtype::I64, &[n])?;
    let policies: Vec<u32> = file
        .read_elements::<4>(&policy)?
        .into_iter()
        .map(u32::from_le_bytes)
        .collect();
    let wanted = match selection.policy {
        None => None,
        Some(name) => Some(
            manifest
                .policies
                .iter()
                .position(|p| p == name)
                .ok_or_else(|| {
                    format_error(
                        &dir.join(MANIFEST_FILE),
                        format!(
                            "policy `{name}` is not one of this dataset's policies {:?}",
                            manifest.policies
                        ),
                    )
                })? as u32,
        ),
    };
    let chosen: Vec<usize> = policies
        .iter()
        .enumerate()
        .filter(|&(_, &p)| wanted.is_none_or(|w| w == p))
        .map(|(i, _)| i)
        .take(selection.limit)
        .collect();
    let successes = file.read_all(&success)?;
    let seeds: Vec<i64> = file
        .read_elements::<8>(&seed)?
        .into_iter()
        .map(i64::from_le_bytes)
        .collect();
    let frame_bytes = h * w * 3;
    let mut episodes = Vec::with_capacity(chosen.len());
    for i in chosen {
        let frame = file.read_range(&rgb, i * f * frame_bytes, frame_bytes)?;
        let initial_frame = RgbImage::from_raw(w as u32, h as u32, frame)
            .ok_or_else(|| format_error(&path, "frame buffer size"))?;
        let row_bytes = joint_count * 4;
        let raw = file.read_range(&joints, i * f * row_bytes, f * row_bytes)?;
        let values: Vec<f64> = f32s(&raw).into_iter().map(f64::from).collect();
        let joints: Vec<Vec<f64>> = values.chunks(joint_count).map(<[f64]>::to_vec).collect();
        let success = match successes[i] {
            0 => false,
            1 => true,
            other => {
                return Err(format_error(
                    &path,
                    format!("`success[{i}]` must be 0 or 1, got {other}"),
                ));
            }
        };
        episodes.push(SelectedEpisode {
            index: i,
            seed: seeds[i],
            policy: policies[i],
            success,
            initial_frame,
            joints,
        });
    }
    Ok(SelectedEpisodes {
        dir: dir.to_path_buf(),
        manifest,
        episodes,
    })
}
