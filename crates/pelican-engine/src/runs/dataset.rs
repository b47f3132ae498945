//! Reader of simulator episode datasets, format `pelican-sim/episodes-v1` (the contract in
//! `notes/dataset_contract.md`, shared with `pelican-sim`'s writer): `manifest.json` plus a
//! packed `episodes.safetensors`.
//!
//! A run needs, per episode, only the initial frame (`rgb[i, 0]`), the commanded joint rows
//! (`joints[i]`, URDF actuated-joint order), the simulator's ground truth (`success[i]`), the
//! policy index and the initial-condition seed. The packed file can be hundreds of MB (every
//! frame of every episode, twice), so the header is parsed here and only those byte ranges are
//! read: a suite over the first 20 episodes of a 1000-episode dataset reads a few hundred KB.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use image::RgbImage;
use serde::Deserialize;

/// The `format` value this reader understands.
pub const FORMAT: &str = "pelican-sim/episodes-v1";
/// Manifest file name inside a dataset folder.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Packed tensors file name inside a dataset folder.
pub const TENSORS_FILE: &str = "episodes.safetensors";
/// Largest safetensors header read (the format's own limit is 100 MB; an episode file's header
/// lists nine tensors and is a few hundred bytes).
const MAX_HEADER_BYTES: u64 = 1 << 20;

/// Why a dataset could not be read. The suite layer names the suite key that pointed here.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {reason}")]
    Format { path: PathBuf, reason: String },
}

fn format_error(path: &Path, reason: impl Into<String>) -> DatasetError {
    DatasetError::Format {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// The task block of a manifest.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ManifestTask {
    pub name: String,
    pub instruction: String,
    #[serde(default)]
    pub checklist: ManifestChecklist,
}

#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
pub struct ManifestChecklist {
    #[serde(default)]
    pub success: Vec<String>,
    #[serde(default)]
    pub failure: Vec<String>,
}

/// `manifest.json`. Unknown keys are ignored so that a newer writer's additions do not break
/// this reader; the keys a run depends on are required.
#[derive(Debug, Clone, Deserialize)]
pub struct DatasetManifest {
    pub format: String,
    pub task: ManifestTask,
    pub robot: String,
    pub camera: String,
    /// The camera specification the frames were rendered with (a `CameraSpec` object).
    #[serde(default)]
    pub camera_spec: Option<serde_json::Value>,
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    #[serde(default)]
    pub fps: Option<f64>,
    #[serde(default)]
    pub split: Option<String>,
    /// Names indexed by the `policy` tensor.
    #[serde(default)]
    pub policies: Vec<String>,
    pub episodes: usize,
}

/// What a run needs of one episode.
#[derive(Debug, Clone)]
pub struct Episode {
    /// Row of the packed file.
    pub index: usize,
    /// Initial-condition seed.
    pub seed: i64,
    /// Index into [`DatasetManifest::policies`].
    pub policy: u32,
    /// The simulator's task checker at the last frame.
    pub success: bool,
    /// Frame 0 (the conditioning frame).
    pub initial_frame: RgbImage,
    /// Commanded joint rows in URDF actuated-joint order, frame 0 = the initial state.
    pub joints: Vec<Vec<f64>>,
}

/// One dataset folder with the episodes a suite selected from it.
#[derive(Debug, Clone)]
pub struct EpisodeDataset {
    pub dir: PathBuf,
    pub manifest: DatasetManifest,
    pub episodes: Vec<Episode>,
}

/// Which episodes to take.
#[derive(Debug, Clone, Copy)]
pub struct Selection<'a> {
    /// Only episodes of this manifest policy name; `None`: every episode.
    pub policy: Option<&'a str>,
    /// At most this many, in file order.
    pub limit: usize,
}

/// Reads `dir/manifest.json`.
pub fn read_manifest(dir: &Path) -> Result<DatasetManifest, DatasetError> {
    let path = dir.join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::Io {
        path: path.clone(),
        source,
    })?;
    let manifest: DatasetManifest =
        serde_json::from_str(&text).map_err(|e| format_error(&path, e.to_string()))?;
    if manifest.format != FORMAT {
        return Err(format_error(
            &path,
            format!("format must be \"{FORMAT}\", got \"{}\"", manifest.format),
        ));
    }
    Ok(manifest)
}

/// Reads the manifest and the selected episodes of `dir`.
pub fn load(dir: &Path, selection: Selection<'_>) -> Result<EpisodeDataset, DatasetError> {
    let manifest = read_manifest(dir)?;
    let path = dir.join(TENSORS_FILE);
    let mut file = PackedFile::open(&path)?;
    let n = manifest.episodes;
    let rgb = file.tensor("rgb", Dtype::U8)?;
    let joints = file.tensor("joints", Dtype::F32)?;
    let success = file.tensor("success", Dtype::U8)?;
    let policy = file.tensor("policy", Dtype::U32)?;
    let seed = file.tensor("seed", Dtype::I64)?;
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
    for (name, info) in [("success", &success), ("policy", &policy), ("seed", &seed)] {
        if info.shape != [n] {
            return Err(format_error(
                &path,
                format!("`{name}` must be [{n}], got {:?}", info.shape),
            ));
        }
    }
    let policies: Vec<u32> = file
        .read_all::<4>(&policy)?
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
    let successes: Vec<u8> = file
        .read_all::<1>(&success)?
        .into_iter()
        .map(|[b]| b)
        .collect();
    let seeds: Vec<i64> = file
        .read_all::<8>(&seed)?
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
        let values: Vec<f64> = raw
            .chunks_exact(4)
            .map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])))
            .collect();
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
        episodes.push(Episode {
            index: i,
            seed: seeds[i],
            policy: policies[i],
            success,
            initial_frame,
            joints,
        });
    }
    Ok(EpisodeDataset {
        dir: dir.to_path_buf(),
        manifest,
        episodes,
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dtype {
    U8,
    U32,
    I64,
    F32,
}

impl Dtype {
    fn name(self) -> &'static str {
        match self {
            Dtype::U8 => "U8",
            Dtype::U32 => "U32",
            Dtype::I64 => "I64",
            Dtype::F32 => "F32",
        }
    }

    fn size(self) -> usize {
        match self {
            Dtype::U8 => 1,
            Dtype::U32 | Dtype::F32 => 4,
            Dtype::I64 => 8,
        }
    }
}

#[derive(Debug, Deserialize)]
struct HeaderEntry {
    dtype: String,
    shape: Vec<usize>,
    data_offsets: (u64, u64),
}

/// One tensor's place in the file.
#[derive(Debug, Clone)]
struct TensorSpan {
    name: &'static str,
    shape: Vec<usize>,
    /// Absolute file offset of the first byte.
    start: u64,
    len: u64,
}

/// A safetensors file read by ranges: `u64` LE header length, JSON header, then the data.
struct PackedFile {
    path: PathBuf,
    file: File,
    header: serde_json::Map<String, serde_json::Value>,
    data_start: u64,
    file_len: u64,
}

impl PackedFile {
    fn open(path: &Path) -> Result<Self, DatasetError> {
        let io = |source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = File::open(path).map_err(io)?;
        let file_len = file.metadata().map_err(io)?.len();
        let mut len = [0u8; 8];
        file.read_exact(&mut len).map_err(io)?;
        let header_len = u64::from_le_bytes(len);
        if header_len > MAX_HEADER_BYTES || 8 + header_len > file_len {
            return Err(format_error(
                path,
                format!("not a safetensors file (header length {header_len})"),
            ));
        }
        let mut header = vec![0u8; header_len as usize];
        file.read_exact(&mut header).map_err(io)?;
        let header: serde_json::Map<String, serde_json::Value> = serde_json::from_slice(&header)
            .map_err(|e| format_error(path, format!("safetensors header: {e}")))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            header,
            data_start: 8 + header_len,
            file_len,
        })
    }

    fn tensor(&self, name: &'static str, dtype: Dtype) -> Result<TensorSpan, DatasetError> {
        let value = self
            .header
            .get(name)
            .ok_or_else(|| format_error(&self.path, format!("tensor `{name}` is missing")))?;
        let entry: HeaderEntry = serde_json::from_value(value.clone())
            .map_err(|e| format_error(&self.path, format!("tensor `{name}`: {e}")))?;
        if entry.dtype != dtype.name() {
            return Err(format_error(
                &self.path,
                format!(
                    "tensor `{name}` must be {}, got {}",
                    dtype.name(),
                    entry.dtype
                ),
            ));
        }
        let (begin, end) = entry.data_offsets;
        let elements = entry
            .shape
            .iter()
            .try_fold(1u64, |acc, &d| acc.checked_mul(d as u64));
        let expected = elements.and_then(|e| e.checked_mul(dtype.size() as u64));
        let start = self.data_start.checked_add(begin);
        let valid = match (expected, start) {
            (Some(expected), Some(start)) => {
                end >= begin && end - begin == expected && start + expected <= self.file_len
            }
            _ => false,
        };
        if !valid {
            return Err(format_error(
                &self.path,
                format!(
                    "tensor `{name}`: offsets {begin}..{end} do not hold a {:?} {} tensor \
                     inside the file",
                    entry.shape,
                    dtype.name()
                ),
            ));
        }
        Ok(TensorSpan {
            name,
            shape: entry.shape,
            start: self.data_start + begin,
            len: end - begin,
        })
    }

    /// `len` bytes at `offset` inside `tensor`.
    fn read_range(
        &mut self,
        tensor: &TensorSpan,
        offset: usize,
        len: usize,
    ) -> Result<Vec<u8>, DatasetError> {
        if offset as u64 + len as u64 > tensor.len {
            return Err(format_error(
                &self.path,
                format!("read past the end of tensor `{}`", tensor.name),
            ));
        }
        let io = |source| DatasetError::Io {
            path: self.path.clone(),
            source,
        };
        self.file
            .seek(SeekFrom::Start(tensor.start + offset as u64))
            .map_err(io)?;
        let mut buffer = vec![0u8; len];
        self.file.read_exact(&mut buffer).map_err(io)?;
        Ok(buffer)
    }

    /// Every element of a small tensor as fixed-size little-endian byte arrays.
    fn read_all<const N: usize>(
        &mut self,
        tensor: &TensorSpan,
    ) -> Result<Vec<[u8; N]>, DatasetError> {
        let bytes = self.read_range(tensor, 0, tensor.len as usize)?;
        Ok(bytes
            .chunks_exact(N)
            .map(|c| {
                let mut a = [0u8; N];
                a.copy_from_slice(c);
                a
            })
            .collect())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use safetensors::Dtype as StDtype;
    use safetensors::tensor::TensorView;

    /// One episode of a test dataset.
    pub(crate) struct TestEpisode {
        pub seed: i64,
        pub policy: u32,
        pub success: bool,
        pub joints: Vec<Vec<f32>>,
        pub shade: u8,
    }

    /// Writes a `pelican-sim/episodes-v1` dataset with `frames` frames of `size` x `size`.
    pub(crate) fn write_dataset(
        dir: &Path,
        task: (&str, &str),
        policies: &[&str],
        size: u32,
        frames: usize,
        episodes: &[TestEpisode],
    ) {
        std::fs::create_dir_all(dir).unwrap();
        let n = episodes.len();
        let (s, j) = (size as usize, episodes[0].joints[0].len());
        let mut rgb = Vec::with_capacity(n * frames * s * s * 3);
        let mut joints = Vec::new();
        for e in episodes {
            for t in 0..frames {
                for p in 0..s * s {
                    rgb.extend([e.shade, (p % 251) as u8, t as u8]);
                }
            }
            for row in &e.joints {
                joints.extend(row.iter().flat_map(|v| v.to_le_bytes()));
            }
        }
        let success: Vec<u8> = episodes.iter().map(|e| u8::from(e.success)).collect();
        let policy: Vec<u8> = episodes
            .iter()
            .flat_map(|e| e.policy.to_le_bytes())
            .collect();
        let seed: Vec<u8> = episodes.iter().flat_map(|e| e.seed.to_le_bytes()).collect();
        let tensors = vec![
            (
                "rgb",
                TensorView::new(StDtype::U8, vec![n, frames, s, s, 3], &rgb).unwrap(),
            ),
            (
                "joints",
                TensorView::new(StDtype::F32, vec![n, frames, j], &joints).unwrap(),
            ),
            (
                "success",
                TensorView::new(StDtype::U8, vec![n], &success).unwrap(),
            ),
            (
                "policy",
                TensorView::new(StDtype::U32, vec![n], &policy).unwrap(),
            ),
            (
                "seed",
                TensorView::new(StDtype::I64, vec![n], &seed).unwrap(),
            ),
        ];
        safetensors::serialize_to_file(tensors, None, &dir.join(TENSORS_FILE)).unwrap();
        let manifest = serde_json::json!({
            "format": FORMAT,
            "task": {"name": task.0, "instruction": task.1,
                     "checklist": {"success": ["the cube is lifted"], "failure": ["the cube falls"]}},
            "robot": "franka_panda", "camera": "tabletop",
            "camera_spec": {"fx": 60.0, "fy": 60.0, "cx": size as f64 / 2.0, "cy": size as f64 / 2.0,
                            "width": size, "height": size,
                            "T_cam": [0,-1,0,0, 0,0,-1,0.5, 1,0,0,1.8, 0,0,0,1]},
            "width": size, "height": size, "frames": frames, "fps": 4.0,
            "split": "test", "seeds": [0, n],
            "policies": policies, "episodes": n,
            "successes": success.iter().map(|&b| u64::from(b)).sum::<u64>(),
            "generator": "pelican-engine tests"
        });
        std::fs::write(
            dir.join(MANIFEST_FILE),
            serde_json::to_string_pretty(&manifest).unwrap(),
        )
        .unwrap();
    }

    pub(crate) fn panda_rows(speed: f32, frames: usize) -> Vec<Vec<f32>> {
        (0..frames)
            .map(|t| {
                let s = t as f32 * 0.02 * speed;
                vec![s, -0.3, 0.0, -2.0 + s, 0.0, 1.8, 0.8, 0.03]
            })
            .collect()
    }

    #[test]
    fn reads_selected_episodes_by_range() {
        let dir = tempfile::tempdir().unwrap();
        let episodes: Vec<TestEpisode> = (0..6)
            .map(|i| TestEpisode {
                seed: 2_000_000 + (i / 2) as i64,
                policy: (i % 2) as u32,
                success: i % 3 == 0,
                joints: panda_rows(1.0 + i as f32, 5),
                shade: 10 * i as u8,
            })
            .collect();
        write_dataset(
            dir.path(),
            ("pick", "pick up the cube"),
            &["a", "b"],
            16,
            5,
            &episodes,
        );
        let all = load(
            dir.path(),
            Selection {
                policy: None,
                limit: 100,
            },
        )
        .unwrap();
        assert_eq!(all.episodes.len(), 6);
        assert_eq!(all.manifest.task.instruction, "pick up the cube");
        let b = load(
            dir.path(),
            Selection {
                policy: Some("b"),
                limit: 2,
            },
        )
        .unwrap();
        let rows: Vec<usize> = b.episodes.iter().map(|e| e.index).collect();
        assert_eq!(rows, vec![1, 3]);
        assert_eq!(b.episodes[1].seed, 2_000_001);
        assert!(b.episodes[1].success);
        assert_eq!(b.episodes[0].initial_frame.get_pixel(0, 0).0, [10, 0, 0]);
        assert_eq!(b.episodes[0].joints.len(), 5);
        assert!((b.episodes[1].joints[4][0] - 4.0 * 0.02 * 4.0).abs() < 1e-6);

        let err = load(
            dir.path(),
            Selection {
                policy: Some("c"),
                limit: 1,
            },
        )
        .unwrap_err();
        assert!(err.to_string().contains("policy `c`"), "{err}");
        std::fs::write(dir.path().join(TENSORS_FILE), b"short").unwrap();
        let err = load(
            dir.path(),
            Selection {
                policy: None,
                limit: 1,
            },
        )
        .unwrap_err();
        assert!(err.to_string().contains("episodes.safetensors"), "{err}");
    }
}
