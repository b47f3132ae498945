//! The episode dataset, format `pelican-sim/episodes-v1` (FORMAT.md, the contract shared with
//! the world-model and evaluator training): `manifest.json`, the packed
//! `episodes.safetensors` and one human-readable folder per episode.
//!
//! The safetensors file is written in place: its header (built and validated with the
//! `safetensors` crate's own [`Metadata`]) is known once the episode count and frame size are,
//! so every episode is written straight to its offsets and generation needs memory for one
//! episode only, however many episodes there are. The reader does the same in reverse.
//! `manifest.json` is written last, so a folder with a manifest is complete.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use image::RgbImage;
use pelican_embodiment::{CameraSpec, UNIFIED_DIM};
use safetensors::tensor::{Dtype, Metadata, TensorInfo};

use crate::episode::{Episode, render_execution};
use crate::error::{Result, SimError, invalid, io_error};
use crate::policy::{NamedPolicy, all_policies, policy_by_name};
use crate::split::{SPLIT_SIZE, Split};
use crate::tasks::{CAMERA, Checklist, FPS, FRAMES, Task};

/// Format tag in the manifest and the safetensors metadata.
pub const FORMAT: &str = "pelican-sim/episodes-v1";
/// Name of the packed tensor file.
pub const TENSORS_FILE: &str = "episodes.safetensors";
/// Name of the manifest.
pub const MANIFEST_FILE: &str = "manifest.json";

/// The task block of the manifest.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ManifestTask {
    /// Task name.
    pub name: String,
    /// Instruction.
    pub instruction: String,
    /// Success criteria and failure modes.
    pub checklist: Checklist,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// The task.
    pub task: ManifestTask,
    /// Registry robot.
    pub robot: String,
    /// Registry camera name.
    pub camera: String,
    /// The camera actually rendered through (intrinsics scaled to width x height).
    pub camera_spec: CameraSpec,
    /// Frame width (px).
    pub width: u32,
    /// Frame height (px).
    pub height: u32,
    /// Frames per episode (17).
    pub frames: usize,
    /// Nominal frame rate.
    pub fps: f64,
    /// Seed split.
    pub split: Split,
    /// Seed range [start, end) of the episodes, in episode order.
    pub seeds: [u64; 2],
    /// Policy names, indexed by the `policy` tensor.
    pub policies: Vec<String>,
    /// Number of episodes.
    pub episodes: usize,
    /// Number of successful episodes.
    pub successes: usize,
    /// `pelican-sim <version>`.
    pub generator: String,
}

/// Shapes and dtypes of the packed tensors for `n` episodes.
fn layout(n: usize, h: usize, w: usize, j: usize) -> Vec<(&'static str, Dtype, Vec<usize>)> {
    // descending alignment first (as safetensors itself orders), then by name
    vec![
        ("seed", Dtype::I64, vec![n]),
        ("joints", Dtype::F32, vec![n, FRAMES, j]),
        ("policy", Dtype::U32, vec![n]),
        ("unified", Dtype::F32, vec![n, FRAMES, UNIFIED_DIM]),
        ("action_video", Dtype::U8, vec![n, FRAMES, h, w, 3]),
        ("progress", Dtype::U8, vec![n]),
        ("rgb", Dtype::U8, vec![n, FRAMES, h, w, 3]),
        ("success", Dtype::U8, vec![n]),
        ("valid", Dtype::U8, vec![n]),
    ]
}

fn dataset_err(path: &Path, message: impl Into<String>) -> SimError {
    SimError::Dataset {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Writes a dataset folder episode by episode.
#[derive(Debug)]
pub struct DatasetWriter {
    dir: PathBuf,
    file: File,
    data_start: u64,
    /// name -> (byte offset within the data section, bytes per episode)
    slots: HashMap<&'static str, (u64, u64)>,
    n: usize,
    frames_shape: (usize, usize, usize),
    written: Vec<bool>,
    successes: usize,
    per_episode_folders: bool,
}

impl DatasetWriter {
    /// Creates `dir` (which must not hold a dataset already) for `n` episodes of `height` x
    /// `width` frames of a robot with `joints` actuated joints.
    pub fn create(dir: &Path, n: usize, height: u32, width: u32, joints: usize) -> Result<Self> {
        if n == 0 {
            return Err(invalid("episodes", "must be >= 1"));
        }
        if dir.join(MANIFEST_FILE).exists() || dir.join(TENSORS_FILE).exists() {
            return Err(invalid(
                "out",
                format!(
                    "{} already holds a dataset; choose an empty folder",
                    dir.display()
                ),
            ));
        }
        std::fs::create_dir_all(dir.join("episodes")).map_err(io_error(dir))?;
        let (h, w) = (height as usize, width as usize);
        let mut infos = Vec::new();
        let mut slots = HashMap::new();
        let mut offset = 0usize;
        for (name, dtype, shape) in layout(n, h, w, joints) {
            let bytes = shape.iter().product::<usize>() * dtype.bitsize() / 8;
            infos.push((
                name.to_string(),
                TensorInfo {
                    dtype,
                    shape,
                    data_offsets: (offset, offset + bytes),
                },
            ));
            slots.insert(name, (offset as u64, (bytes / n) as u64));
            offset += bytes;
        }
        let meta = HashMap::from([("format".to_string(), FORMAT.to_string())]);
        let metadata = Metadata::new(Some(meta), infos)
            .map_err(|e| dataset_err(dir, format!("header: {e}")))?;
        let mut header =
            serde_json::to_vec(&metadata).map_err(|e| dataset_err(dir, format!("header: {e}")))?;
        header.resize(header.len().next_multiple_of(8), b' ');
        let path = dir.join(TENSORS_FILE);
        let mut file = File::create(&path).map_err(io_error(&path))?;
        file.write_all(&(header.len() as u64).to_le_bytes())
            .and_then(|()| file.write_all(&header))
            .map_err(io_error(&path))?;
        let data_start = 8 + header.len() as u64;
        file.set_len(data_start + offset as u64)
            .map_err(io_error(&path))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            file,
            data_start,
            slots,
            n,
            frames_shape: (h, w, joints),
            written: vec![false; n],
            successes: 0,
            per_episode_folders: true,
        })
    }

    /// Whether to write the per-episode folders for people (default on).
    pub fn set_episode_folders(&mut self, on: bool) {
        self.per_episode_folders = on;
    }

    fn put(&mut self, name: &'static str, i: usize, bytes: &[u8]) -> Result<()> {
        let (offset, per) = self.slots[name];
        if bytes.len() as u64 != per {
            return Err(dataset_err(
                &self.dir,
                format!(
                    "{name}: episode {i} has {} bytes, expected {per}",
                    bytes.len()
                ),
            ));
        }
        let path = self.dir.join(TENSORS_FILE);
        self.file
            .seek(SeekFrom::Start(self.data_start + offset + per * i as u64))
            .and_then(|_| self.file.write_all(bytes))
            .map_err(io_error(&path))
    }

    /// Writes episode `i` (rolled out by policy number `policy` of the manifest).
    pub fn write(&mut self, i: usize, policy: u32, policy_name: &str, ep: &Episode) -> Result<()> {
        if i >= self.n {
            return Err(invalid("episode", format!("index {i} >= {}", self.n)));
        }
        let (h, w, j) = self.frames_shape;
        let frame_ok = |f: &RgbImage| f.width() as usize == w && f.height() as usize == h;
        if ep.rgb.len() != FRAMES
            || ep.action_video.len() != FRAMES
            || ep.joints.len() != FRAMES
            || ep.unified.len() != FRAMES
            || !ep.rgb.iter().chain(&ep.action_video).all(frame_ok)
            || ep.joints.iter().any(|r| r.len() != j)
        {
            return Err(invalid(
                "episode",
                format!("episode {i} does not have {FRAMES} frames of {w}x{h} and {j} joints"),
            ));
        }
        let seed = i64::try_from(ep.seed).map_err(|_| invalid("seed", "exceeds i64"))?;
        self.put("seed", i, &seed.to_le_bytes())?;
        self.put("joints", i, &f32_bytes(ep.joints.iter().flatten().copied()))?;
        self.put("policy", i, &policy.to_le_bytes())?;
        self.put(
            "unified",
            i,
            &f32_bytes(ep.unified.iter().flatten().copied()),
        )?;
        let video: Vec<u8> = ep
            .action_video
            .iter()
            .flat_map(|f| f.as_raw().iter().copied())
            .collect();
        self.put("action_video", i, &video)?;
        self.put("progress", i, &[ep.progress])?;
        let rgb: Vec<u8> = ep
            .rgb
            .iter()
            .flat_map(|f| f.as_raw().iter().copied())
            .collect();
        self.put("rgb", i, &rgb)?;
        self.put("success", i, &[u8::from(ep.success)])?;
        self.put("valid", i, &[ep.valid])?;
        if !self.written[i] {
            self.written[i] = true;
            self.successes += usize::from(ep.success);
        }
        if self.per_episode_folders {
            self.write_folder(i, policy_name, ep)?;
        }
        Ok(())
    }

    fn write_folder(&self, i: usize, policy_name: &str, ep: &Episode) -> Result<()> {
        let folder = self.dir.join("episodes").join(format!("{i:06}"));
        std::fs::create_dir_all(&folder).map_err(io_error(&folder))?;
        save_png(&folder.join("rgb.png"), &strip(&ep.rgb))?;
        save_png(&folder.join("action_video.png"), &strip(&ep.action_video))?;
        let json = serde_json::json!({
            "seed": ep.seed,
            "policy": policy_name,
            "success": ep.success,
            "progress": ep.progress,
            "valid": ep.valid,
            "joints": ep.joints,
            "unified": ep.unified.iter().map(|r| r.to_vec()).collect::<Vec<_>>(),
        });
        let path = folder.join("episode.json");
        let text = serde_json::to_string(&json).map_err(|e| dataset_err(&path, e.to_string()))?;
        std::fs::write(&path, text).map_err(io_error(&path))
    }

    /// Number of successful episodes written so far.
    pub fn successes(&self) -> usize {
        self.successes
    }

    /// Checks that every episode was written, flushes, and writes `manifest.json`.
    pub fn finish(mut self, mut manifest: Manifest) -> Result<Manifest> {
        if let Some(missing) = self.written.iter().position(|w| !w) {
            return Err(dataset_err(
                &self.dir,
                format!("episode {missing} was never written"),
            ));
        }
        let path = self.dir.join(TENSORS_FILE);
        self.file
            .flush()
            .and_then(|()| self.file.sync_all())
            .map_err(io_error(&path))?;
        manifest.episodes = self.n;
        manifest.successes = self.successes;
        let path = self.dir.join(MANIFEST_FILE);
        let text = serde_json::to_string_pretty(&manifest)
            .map_err(|e| dataset_err(&path, e.to_string()))?;
        let mut f = BufWriter::new(File::create(&path).map_err(io_error(&path))?);
        f.write_all(text.as_bytes())
            .and_then(|()| f.write_all(b"\n"))
            .and_then(|()| f.flush())
            .map_err(io_error(&path))?;
        Ok(manifest)
    }
}

fn f32_bytes(values: impl Iterator<Item = f64>) -> Vec<u8> {
    values.flat_map(|v| (v as f32).to_le_bytes()).collect()
}

/// The frames side by side (W * F x H).
fn strip(frames: &[RgbImage]) -> RgbImage {
    let (w, h) = frames.first().map_or((1, 1), |f| (f.width(), f.height()));
    let mut out = RgbImage::new(w * frames.len().max(1) as u32, h);
    for (k, f) in frames.iter().enumerate() {
        image::imageops::replace(&mut out, f, i64::from(w) * k as i64, 0);
    }
    out
}

fn save_png(path: &Path, img: &RgbImage) -> Result<()> {
    let file = File::create(path).map_err(io_error(path))?;
    let encoder = image::codecs::png::PngEncoder::new_with_quality(
        BufWriter::new(file),
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    );
    img.write_with_encoder(encoder)
        .map_err(|e| dataset_err(path, e.to_string()))
}

/// What `pelican sim generate` asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateOptions {
    /// Number of episodes.
    pub episodes: usize,
    /// Seed split.
    pub split: Split,
    /// First episode's index within the split.
    pub seed_offset: u64,
    /// One policy by name, or None for the mix of every policy (round-robin over
    /// [`all_policies`]).
    pub policy: Option<String>,
    /// Output folder.
    pub out: PathBuf,
    /// Write the per-episode folders for people.
    pub episode_folders: bool,
}

/// The policies of a generation run, in manifest order.
pub fn run_policies(policy: Option<&str>) -> Result<Vec<NamedPolicy>> {
    match policy {
        None | Some("all") => Ok(all_policies()),
        Some(name) => Ok(vec![policy_by_name(name)?]),
    }
}

/// Generates a dataset: episode i has seed `split.seed(seed_offset + i)` and is rolled out by
/// policy `i % policies` (round-robin, so the mix is even and deterministic). `progress` is
/// called after each episode with (done, total, successes so far).
pub fn generate(
    task: &Task,
    opts: &GenerateOptions,
    progress: &mut dyn FnMut(usize, usize, usize),
) -> Result<Manifest> {
    let n = opts.episodes;
    if n == 0 {
        return Err(invalid("episodes", "must be >= 1"));
    }
    let end = opts
        .seed_offset
        .checked_add(n as u64)
        .filter(|&e| e <= SPLIT_SIZE);
    if end.is_none() {
        return Err(invalid(
            "seed_offset",
            format!(
                "seed offset {} + {n} episodes exceeds the {SPLIT_SIZE} seeds of a split",
                opts.seed_offset
            ),
        ));
    }
    let policies = run_policies(opts.policy.as_deref())?;
    let camera = task.camera();
    let mut writer = DatasetWriter::create(
        &opts.out,
        n,
        camera.height(),
        camera.width(),
        task.robot().model().dof(),
    )?;
    writer.set_episode_folders(opts.episode_folders);
    let first = opts.split.seed(opts.seed_offset)?;
    for i in 0..n {
        let seed = first + i as u64;
        let k = i % policies.len();
        let state = task.initial_state(seed)?;
        let chunk = policies[k].act(task, &state, seed)?;
        let exec = crate::episode::execute(task, &state, &chunk)?;
        let ep = render_execution(task, seed, &exec)?;
        writer.write(i, k as u32, &policies[k].name, &ep)?;
        progress(i + 1, n, writer.successes());
    }
    let manifest = Manifest {
        format: FORMAT.into(),
        task: ManifestTask {
            name: task.name().into(),
            instruction: task.instruction().into(),
            checklist: task.checklist(),
        },
        robot: task.robot().name().into(),
        camera: CAMERA.into(),
        camera_spec: camera.spec().clone(),
        width: camera.width(),
        height: camera.height(),
        frames: FRAMES,
        fps: FPS,
        split: opts.split,
        seeds: [first, first + n as u64],
        policies: policies.iter().map(|p| p.name.clone()).collect(),
        episodes: n,
        successes: 0,
        generator: format!("pelican-sim {}", env!("CARGO_PKG_VERSION")),
    };
    writer.finish(manifest)
}

/// A dataset read back: the manifest and every tensor as a flat little-endian-decoded array
/// (row-major, shapes as in FORMAT.md). No tensor library needed.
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
        let mpath = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&mpath).map_err(io_error(&mpath))?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| dataset_err(&mpath, e.to_string()))?;
        if manifest.format != FORMAT {
            return Err(dataset_err(
                &mpath,
                format!("format {:?}, expected {FORMAT:?}", manifest.format),
            ));
        }
        let path = dir.join(TENSORS_FILE);
        let mut file = File::open(&path).map_err(io_error(&path))?;
        let mut len = [0u8; 8];
        file.read_exact(&mut len).map_err(io_error(&path))?;
        let header_len = usize::try_from(u64::from_le_bytes(len))
            .ok()
            .filter(|&l| l <= 100_000_000)
            .ok_or_else(|| dataset_err(&path, "header length out of range"))?;
        let mut header = vec![0u8; header_len];
        file.read_exact(&mut header).map_err(io_error(&path))?;
        let metadata: Metadata = serde_json::from_slice(&header)
            .map_err(|e| dataset_err(&path, format!("header: {e}")))?;
        let file_len = file.metadata().map_err(io_error(&path))?.len();
        if file_len != 8 + header_len as u64 + metadata.data_len() as u64 {
            return Err(dataset_err(&path, "file length does not match the header"));
        }
        let n = manifest.episodes;
        let (h, w) = (manifest.height as usize, manifest.width as usize);
        let j = metadata
            .info("joints")
            .and_then(|i| i.shape.get(2).copied())
            .ok_or_else(|| dataset_err(&path, "no `joints` tensor"))?;
        let data_start = 8 + header_len as u64;
        let mut read = |name: &str, dtype: Dtype, shape: Vec<usize>| -> Result<Vec<u8>> {
            let info = metadata
                .info(name)
                .ok_or_else(|| dataset_err(&path, format!("no `{name}` tensor")))?;
            if info.dtype != dtype || info.shape != shape {
                return Err(dataset_err(
                    &path,
                    format!(
                        "`{name}` is {:?} {:?}, expected {dtype:?} {shape:?}",
                        info.dtype, info.shape
                    ),
                ));
            }
            let (s, e) = info.data_offsets;
            let mut buf = vec![0u8; e - s];
            file.seek(SeekFrom::Start(data_start + s as u64))
                .and_then(|_| file.read_exact(&mut buf))
                .map_err(io_error(&path))?;
            Ok(buf)
        };
        let f = manifest.frames;
        let mut out = Self {
            episodes: n,
            frames: f,
            height: h,
            width: w,
            joints_dim: j,
            rgb: read("rgb", Dtype::U8, vec![n, f, h, w, 3])?,
            action_video: read("action_video", Dtype::U8, vec![n, f, h, w, 3])?,
            unified: f32s(&read("unified", Dtype::F32, vec![n, f, UNIFIED_DIM])?),
            joints: f32s(&read("joints", Dtype::F32, vec![n, f, j])?),
            success: read("success", Dtype::U8, vec![n])?,
            progress: read("progress", Dtype::U8, vec![n])?,
            valid: read("valid", Dtype::U8, vec![n])?,
            policy: read("policy", Dtype::U32, vec![n])?
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            seed: read("seed", Dtype::I64, vec![n])?
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            manifest,
        };
        out.manifest.episodes = n;
        Ok(out)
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

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}
