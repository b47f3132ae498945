//! [`DatasetWriter`]: an episode dataset written episode by episode.
//!
//! The safetensors file is written in place: its header (built and validated with the
//! `safetensors` crate's own [`Metadata`]) is known once the episode count and frame size are,
//! so every episode is written straight to its offsets and generation needs memory for one
//! episode only, however many episodes there are. `manifest.json` is written last, so a
//! folder with a manifest is complete.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use image::RgbImage;
use safetensors::tensor::{Dtype, Metadata, TensorInfo};

use super::manifest::{Manifest, write_manifest};
use super::{EPISODES_DIR, FORMAT, MANIFEST_FILE, TENSORS_FILE, UNIFIED_DIM};
use crate::error::{Result, format_error, invalid, io_error};

/// Shapes and dtypes of the packed tensors for `n` episodes of `f` frames.
fn layout(
    n: usize,
    f: usize,
    h: usize,
    w: usize,
    j: usize,
) -> Vec<(&'static str, Dtype, Vec<usize>)> {
    // descending alignment first (as safetensors itself orders), then by name
    vec![
        ("seed", Dtype::I64, vec![n]),
        ("joints", Dtype::F32, vec![n, f, j]),
        ("policy", Dtype::U32, vec![n]),
        ("unified", Dtype::F32, vec![n, f, UNIFIED_DIM]),
        ("action_video", Dtype::U8, vec![n, f, h, w, 3]),
        ("progress", Dtype::U8, vec![n]),
        ("rgb", Dtype::U8, vec![n, f, h, w, 3]),
        ("success", Dtype::U8, vec![n]),
        ("valid", Dtype::U8, vec![n]),
    ]
}

/// One episode as the format stores it.
#[derive(Debug, Clone, Copy)]
pub struct EpisodeRecord<'a> {
    /// Initial-condition seed.
    pub seed: u64,
    /// Index of the policy in the manifest's `policies`.
    pub policy: u32,
    /// That policy's name (for the per-episode folder).
    pub policy_name: &'a str,
    /// Simulator frames, frame 0 = the initial state.
    pub rgb: &'a [RgbImage],
    /// Skeleton action video, same camera and size.
    pub action_video: &'a [RgbImage],
    /// Commanded rows in URDF joint order.
    pub joints: &'a [Vec<f64>],
    /// The same rows in the unified 28-d layout.
    pub unified: &'a [[f64; UNIFIED_DIM]],
    /// Task success at the last frame.
    pub success: bool,
    /// Five-level progress 0..=4.
    pub progress: u8,
    /// 1: physically valid.
    pub valid: u8,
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
    /// (frames, height, width, joints)
    shape: (usize, usize, usize, usize),
    written: Vec<bool>,
    successes: usize,
    per_episode_folders: bool,
}

impl DatasetWriter {
    /// Creates `dir` (which must not hold a dataset already) for `n` episodes of `frames`
    /// frames of `height` x `width` of a robot with `joints` actuated joints.
    pub fn create(
        dir: &Path,
        n: usize,
        frames: usize,
        height: u32,
        width: u32,
        joints: usize,
    ) -> Result<Self> {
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
        std::fs::create_dir_all(dir.join(EPISODES_DIR)).map_err(io_error(dir))?;
        let (h, w) = (height as usize, width as usize);
        let mut infos = Vec::new();
        let mut slots = HashMap::new();
        let mut offset = 0usize;
        for (name, dtype, shape) in layout(n, frames, h, w, joints) {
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
            .map_err(|e| format_error(dir, format!("header: {e}")))?;
        let mut header =
            serde_json::to_vec(&metadata).map_err(|e| format_error(dir, format!("header: {e}")))?;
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
            shape: (frames, h, w, joints),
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
            return Err(format_error(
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

    /// Writes episode `i`.
    pub fn write(&mut self, i: usize, ep: &EpisodeRecord<'_>) -> Result<()> {
        if i >= self.n {
            return Err(invalid("episode", format!("index {i} >= {}", self.n)));
        }
        let (f, h, w, j) = self.shape;
        let frame_ok = |im: &RgbImage| im.width() as usize == w && im.height() as usize == h;
        if ep.rgb.len() != f
            || ep.action_video.len() != f
            || ep.joints.len() != f
            || ep.unified.len() != f
            || !ep.rgb.iter().chain(ep.action_video).all(frame_ok)
            || ep.joints.iter().any(|r| r.len() != j)
        {
            return Err(invalid(
                "episode",
                format!("episode {i} does not have {f} frames of {w}x{h} and {j} joints"),
            ));
        }
        let seed = i64::try_from(ep.seed).map_err(|_| invalid("seed", "exceeds i64"))?;
        self.put("seed", i, &seed.to_le_bytes())?;
        self.put("joints", i, &f32_bytes(ep.joints.iter().flatten().copied()))?;
        self.put("policy", i, &ep.policy.to_le_bytes())?;
        self.put(
            "unified",
            i,
            &f32_bytes(ep.unified.iter().flatten().copied()),
        )?;
        self.put("action_video", i, &raw_frames(ep.action_video))?;
        self.put("progress", i, &[ep.progress])?;
        self.put("rgb", i, &raw_frames(ep.rgb))?;
        self.put("success", i, &[u8::from(ep.success)])?;
        self.put("valid", i, &[ep.valid])?;
        if !self.written[i] {
            self.written[i] = true;
            self.successes += usize::from(ep.success);
        }
        if self.per_episode_folders {
            self.write_folder(i, ep)?;
        }
        Ok(())
    }

    fn write_folder(&self, i: usize, ep: &EpisodeRecord<'_>) -> Result<()> {
        let folder = self.dir.join(EPISODES_DIR).join(format!("{i:06}"));
        std::fs::create_dir_all(&folder).map_err(io_error(&folder))?;
        save_png(&folder.join("rgb.png"), &strip(ep.rgb))?;
        save_png(&folder.join("action_video.png"), &strip(ep.action_video))?;
        let json = serde_json::json!({
            "seed": ep.seed,
            "policy": ep.policy_name,
            "success": ep.success,
            "progress": ep.progress,
            "valid": ep.valid,
            "joints": ep.joints,
            "unified": ep.unified.iter().map(|r| r.to_vec()).collect::<Vec<_>>(),
        });
        let path = folder.join("episode.json");
        let text = serde_json::to_string(&json).map_err(|e| format_error(&path, e.to_string()))?;
        std::fs::write(&path, text).map_err(io_error(&path))
    }

    /// Number of successful episodes written so far.
    pub fn successes(&self) -> usize {
        self.successes
    }

    /// Checks that every episode was written, flushes, and writes `manifest.json` with the
    /// format tag, the episode count and the success count filled in.
    pub fn finish(mut self, mut manifest: Manifest) -> Result<Manifest> {
        if let Some(missing) = self.written.iter().position(|w| !w) {
            return Err(format_error(
                &self.dir,
                format!("episode {missing} was never written"),
            ));
        }
        let path = self.dir.join(TENSORS_FILE);
        self.file
            .flush()
            .and_then(|()| self.file.sync_all())
            .map_err(io_error(&path))?;
        manifest.format = FORMAT.into();
        manifest.episodes = self.n;
        manifest.successes = self.successes;
        write_manifest(&self.dir, &manifest)?;
        Ok(manifest)
    }
}

fn f32_bytes(values: impl Iterator<Item = f64>) -> Vec<u8> {
    values.flat_map(|v| (v as f32).to_le_bytes()).collect()
}

fn raw_frames(frames: &[RgbImage]) -> Vec<u8> {
    frames
        .iter()
        .flat_map(|f| f.as_raw().iter().copied())
        .collect()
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
        .map_err(|e| format_error(path, e.to_string()))
}
