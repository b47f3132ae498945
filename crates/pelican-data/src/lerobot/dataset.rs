//! [`LeRobotDataset`]: a LeRobot dataset folder opened for reading, episode by episode
//! (docs/lerobot.md, "Readers"). Opening reads only the metadata (info, episodes, tasks);
//! [`LeRobotDataset::read_episode`] reads one episode's rows and, if asked, its camera frames,
//! so a dataset of any size is read with memory for one episode.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use image::RgbImage;

use super::episodes::{EpisodeMeta, read_episodes, read_tasks};
use super::error::{LeRobotError, Result};
use super::info::{Info, Layout};
use super::table::{Column, RowQuery, read_episode_rows};
use super::video::{DEFAULT_TOLERANCE_S, FrameQuery, decode_frames};

/// Columns every LeRobot data file has besides the features a recorder adds.
pub const INDEX_COLUMNS: [&str; 5] = [
    "timestamp",
    "frame_index",
    "episode_index",
    "index",
    "task_index",
];

/// What [`LeRobotDataset::read_episode`] reads.
#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// Numeric features to read; `None`: every numeric feature of `meta/info.json`.
    pub columns: Option<Vec<String>>,
    /// Float features whose values must all be finite (actions and states a model is fed).
    pub finite: Vec<String>,
    /// Video keys whose frames to decode (none by default).
    pub cameras: Vec<String>,
    /// Decoded frames resized to (width, height); `None` keeps each video's own size.
    pub size: Option<(u32, u32)>,
    /// Frame-choice tolerance (LeRobot's `tolerance_s`).
    pub tolerance_s: f64,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            columns: None,
            finite: Vec::new(),
            cameras: Vec::new(),
            size: None,
            tolerance_s: DEFAULT_TOLERANCE_S,
        }
    }
}

/// One episode as read.
#[derive(Debug, Clone)]
pub struct Episode {
    /// Its metadata entry.
    pub meta: EpisodeMeta,
    /// Global row index of each frame.
    pub index: Vec<u64>,
    /// Seconds since the episode's start, as stored (f32 in LeRobot's files).
    pub timestamp: Vec<f64>,
    /// Task index of each frame.
    pub task_index: Vec<u64>,
    /// The numeric features read.
    pub columns: BTreeMap<String, Column>,
    /// Decoded frames per video key, one per row.
    pub frames: BTreeMap<String, Vec<RgbImage>>,
}

/// A LeRobot dataset folder (v2.0, v2.1 or v3.0).
#[derive(Debug, Clone)]
pub struct LeRobotDataset {
    dir: PathBuf,
    info: Info,
    layout: Layout,
    episodes: Vec<EpisodeMeta>,
    tasks: BTreeMap<u64, String>,
}

fn is_numeric(dtype: &str) -> bool {
    matches!(
        dtype,
        "float16"
            | "float32"
            | "float64"
            | "int8"
            | "int16"
            | "int32"
            | "int64"
            | "uint8"
            | "uint16"
            | "uint32"
            | "uint64"
            | "bool"
    )
}

impl LeRobotDataset {
    /// Reads the metadata of the dataset at `dir`.
    pub fn open(dir: &Path) -> Result<Self> {
        let (info, layout) = Info::read(dir)?;
        let tasks = read_tasks(dir, layout)?;
        let episodes = read_episodes(dir, &info, layout)?;
        Ok(Self {
            dir: dir.to_path_buf(),
            info,
            layout,
            episodes,
            tasks,
        })
    }

    /// The dataset folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `meta/info.json`.
    pub fn info(&self) -> &Info {
        &self.info
    }

    /// The file layout of its codebase version.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// Every episode's entry, in episode order.
    pub fn episodes(&self) -> &[EpisodeMeta] {
        &self.episodes
    }

    /// Task index -> instruction.
    pub fn tasks(&self) -> &BTreeMap<u64, String> {
        &self.tasks
    }

    /// Numeric features (not index columns, not cameras), sorted.
    pub fn numeric_features(&self) -> Vec<String> {
        self.info
            .features
            .iter()
            .filter(|(k, f)| is_numeric(&f.dtype) && !INDEX_COLUMNS.contains(&k.as_str()))
            .map(|(k, _)| k.clone())
            .collect()
    }

    /// Reads episode `i` (its position in [`Self::episodes`], which is its index).
    pub fn read_episode(&self, i: usize, options: &ReadOptions) -> Result<Episode> {
        let meta = self
            .episodes
            .get(i)
            .ok_or_else(|| LeRobotError::Invalid {
                field: "episode".to_string(),
                reason: format!(
                    "episode {i} asked for, the dataset has {}",
                    self.episodes.len()
                ),
            })?
            .clone();
        let wanted = options
            .columns
            .clone()
            .unwrap_or_else(|| self.numeric_features());
        let mut columns: Vec<(String, usize)> = Vec::new();
        for name in &wanted {
            let feature = self.info.feature(&self.dir, name)?;
            if !is_numeric(&feature.dtype) {
                return Err(LeRobotError::Column {
                    path: self.dir.join(super::info::INFO_PATH),
                    episode: meta.index,
                    column: name.clone(),
                    reason: format!("dtype {} is not numeric", feature.dtype),
                });
            }
            columns.push((name.clone(), feature.width()));
        }
        for name in ["timestamp", "index", "frame_index", "task_index"] {
            columns.push((name.to_string(), 1));
        }
        let path = &meta.data_path;
        let mut rows = read_episode_rows(
            path,
            &RowQuery {
                episode: meta.index,
                columns: &columns,
            },
        )?;
        let episode_err = |reason: String| LeRobotError::Episode {
            path: path.clone(),
            episode: meta.index,
            reason,
        };
        let take = |rows: &mut BTreeMap<String, Column>, name: &str| {
            rows.remove(name).expect("queried").values
        };
        let timestamp = take(&mut rows, "timestamp");
        if timestamp.len() != meta.length {
            return Err(episode_err(format!(
                "{} rows in the data file, the episodes metadata says length {}",
                timestamp.len(),
                meta.length
            )));
        }
        let index: Vec<u64> = take(&mut rows, "index")
            .into_iter()
            .map(|v| v as u64)
            .collect();
        let frame_index = take(&mut rows, "frame_index");
        let task_index: Vec<u64> = take(&mut rows, "task_index")
            .into_iter()
            .map(|v| v as u64)
            .collect();
        for (k, (&f, &g)) in frame_index.iter().zip(&index).enumerate() {
            if f != k as f64 || g != meta.from_index + k as u64 {
                return Err(episode_err(format!(
                    "row {k} has frame_index {f} and index {g}, expected {k} and {}",
                    meta.from_index + k as u64
                )));
            }
        }
        for name in &options.finite {
            let column = rows.get(name).ok_or_else(|| LeRobotError::Invalid {
                field: "finite".to_string(),
                reason: format!("`{name}` is not among the columns read"),
            })?;
            if let Some((at, value)) = column
                .values
                .iter()
                .enumerate()
                .find(|(_, v)| !v.is_finite())
            {
                return Err(LeRobotError::NotFinite {
                    path: path.clone(),
                    episode: meta.index,
                    column: name.clone(),
                    frame: at / column.width,
                    element: at % column.width,
                    value: *value,
                });
            }
        }
        let mut frames = BTreeMap::new();
        for key in &options.cameras {
            let segment = meta.videos.get(key).ok_or_else(|| LeRobotError::Column {
                path: self.dir.join(super::info::INFO_PATH),
                episode: meta.index,
                column: key.clone(),
                reason: format!(
                    "not a video feature (videos: {})",
                    self.info.video_keys().join(", ")
                ),
            })?;
            let times: Vec<f64> = timestamp
                .iter()
                .map(|t| segment.from_timestamp + t)
                .collect();
            let images = decode_frames(
                &segment.path,
                &FrameQuery {
                    key,
                    episode: meta.index,
                    timestamps: &times,
                    tolerance_s: options.tolerance_s,
                    size: options.size,
                },
            )?;
            frames.insert(key.clone(), images);
        }
        Ok(Episode {
            meta,
            index,
            timestamp,
            task_index,
            columns: rows,
            frames,
        })
    }

    /// Every episode in order, read one at a time.
    pub fn iter_episodes<'a>(
        &'a self,
        options: &'a ReadOptions,
    ) -> impl Iterator<Item = Result<Episode>> + 'a {
        (0..self.episodes.len()).map(move |i| self.read_episode(i, options))
    }
}
