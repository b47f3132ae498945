//! [`LeRobotWriter`]: a LeRobot v3.0 dataset written episode by episode (docs/lerobot.md,
//! "Export"), for imagined rollouts and simulator episodes.
//!
//! Layout as LeRobot 0.4 writes it: one data file `data/chunk-000/file-000.parquet` (rows of
//! every episode, one record batch per episode, snappy), one MP4 per camera
//! `videos/<key>/chunk-000/file-000.mp4` (episodes one after another, `from_timestamp` = the
//! frames before / fps), `meta/episodes/chunk-000/file-000.parquet`, `meta/tasks.parquet` (the
//! task string as the pandas index, as `pd.read_parquet` restores it), `meta/stats.json` and
//! `meta/info.json`. Memory: one episode plus the encoders' state.
//!
//! Atomic: everything goes to a hidden sibling folder `.<name>.partial` that is renamed to the
//! target by [`LeRobotWriter::finish`]; a writer dropped before that (an error, a refused
//! episode, a panic) removes it, so the target never holds a partial dataset.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array,
    LargeStringArray, RecordBatch,
};
use arrow_schema::{DataType, Field, Schema};
use image::RgbImage;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use super::encode::{EncodeOptions, VideoEncoder};
use super::error::{LeRobotError, Result, io};

/// Codebase version the writer produces.
pub const WRITTEN_VERSION: &str = "v3.0";
const DATA_FILE: &str = "data/chunk-000/file-000.parquet";
const EPISODES_FILE: &str = "meta/episodes/chunk-000/file-000.parquet";

/// Element type of a numeric feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NumericDtype {
    /// `float32`.
    Float32,
    /// `bool` (values 0 or 1).
    Bool,
}

/// A per-frame numeric column.
#[derive(Debug, Clone)]
pub struct NumericFeature {
    /// Column name (`action`, `observation.state`, `pelican.q`).
    pub name: String,
    /// Values per frame.
    pub width: usize,
    /// Element names, if any.
    pub names: Option<Vec<String>>,
    /// Element type.
    pub dtype: NumericDtype,
}

/// A camera.
#[derive(Debug, Clone)]
pub struct CameraFeature {
    /// Video key (`observation.images.front`).
    pub key: String,
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
}

/// What the dataset holds.
#[derive(Debug, Clone)]
pub struct WriterSpec {
    /// Frames per second.
    pub fps: u32,
    /// `robot_type` of `meta/info.json`.
    pub robot_type: Option<String>,
    /// Numeric columns.
    pub features: Vec<NumericFeature>,
    /// Cameras.
    pub cameras: Vec<CameraFeature>,
    /// Per-episode number columns of the episodes metadata (`success`, `seed`, ...).
    pub episode_fields: Vec<String>,
    /// Video encoding.
    pub encode: EncodeOptions,
    /// Further top-level keys of `meta/info.json` (LeRobot ignores keys it does not know).
    pub info_extra: BTreeMap<String, serde_json::Value>,
}

/// One episode to write.
#[derive(Debug, Clone, Copy)]
pub struct EpisodeInput<'a> {
    /// Instruction.
    pub task: &'a str,
    /// Frames.
    pub length: usize,
    /// Per feature: `length * width` values, row-major.
    pub columns: &'a BTreeMap<String, Vec<f32>>,
    /// Per camera key: `length` frames.
    pub frames: &'a BTreeMap<String, Vec<RgbImage>>,
    /// Per episode field.
    pub fields: &'a BTreeMap<String, f64>,
}

struct EntryRow {
    length: usize,
    task: String,
    from: u64,
    from_ts: f64,
    fields: Vec<f64>,
}

/// Running min/max/sum/sum of squares of one feature, for `meta/stats.json`.
#[derive(Clone)]
struct Stats {
    min: Vec<f64>,
    max: Vec<f64>,
    sum: Vec<f64>,
    sq: Vec<f64>,
    count: u64,
}

/// A v3.0 dataset being written.
pub struct LeRobotWriter {
    target: PathBuf,
    tmp: Option<PathBuf>,
    spec: WriterSpec,
    schema: Arc<Schema>,
    data: Option<ArrowWriter<File>>,
    videos: Vec<VideoEncoder>,
    entries: Vec<EntryRow>,
    tasks: Vec<String>,
    stats: Vec<Stats>,
    frames: u64,
}

impl std::fmt::Debug for LeRobotWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LeRobotWriter")
            .field("target", &self.target)
            .field("episodes", &self.entries.len())
            .finish_non_exhaustive()
    }
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> LeRobotError {
    LeRobotError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

fn parquet_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> LeRobotError + '_ {
    move |e| LeRobotError::Parquet {
        path: path.to_path_buf(),
        episode: None,
        reason: e.to_string(),
    }
}

fn element() -> Arc<Field> {
    Arc::new(Field::new("element", DataType::Float32, true))
}

impl LeRobotWriter {
    /// Starts a dataset that [`Self::finish`] will place at `dir` (which must not exist).
    pub fn create(dir: &Path, spec: WriterSpec) -> Result<Self> {
        if dir.exists() {
            return Err(invalid("out", format!("{} already exists", dir.display())));
        }
        if spec.fps == 0 {
            return Err(invalid("fps", "must be > 0"));
        }
        let mut seen = std::collections::BTreeSet::new();
        for f in &spec.features {
            if f.width == 0 {
                return Err(invalid(&f.name, "width 0"));
            }
            if f.names.as_ref().is_some_and(|n| n.len() != f.width) {
                return Err(invalid(
                    &f.name,
                    format!(
                        "{} names for width {}",
                        f.names.as_ref().map_or(0, Vec::len),
                        f.width
                    ),
                ));
            }
            if !seen.insert(f.name.clone())
                || super::dataset::INDEX_COLUMNS.contains(&f.name.as_str())
            {
                return Err(invalid(&f.name, "column name used twice or reserved"));
            }
        }
        let name = dir
            .file_name()
            .ok_or_else(|| invalid("out", format!("{} has no folder name", dir.display())))?
            .to_string_lossy()
            .to_string();
        let parent = dir
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(io(parent))?;
        let tmp = parent.join(format!(".{name}.partial"));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).map_err(io(&tmp))?;
        }
        let mut fields: Vec<Field> = spec
            .features
            .iter()
            .map(|f| {
                let scalar = match f.dtype {
                    NumericDtype::Float32 => DataType::Float32,
                    NumericDtype::Bool => DataType::Boolean,
                };
                if f.width == 1 {
                    Field::new(&f.name, scalar, false)
                } else {
                    Field::new(
                        &f.name,
                        DataType::FixedSizeList(element(), f.width as i32),
                        false,
                    )
                }
            })
            .collect();
        fields.push(Field::new("timestamp", DataType::Float32, false));
        for n in ["frame_index", "episode_index", "index", "task_index"] {
            fields.push(Field::new(n, DataType::Int64, false));
        }
        let schema = Arc::new(Schema::new(fields));
        let mut writer = Self {
            target: dir.to_path_buf(),
            tmp: Some(tmp.clone()),
            stats: spec
                .features
                .iter()
                .map(|f| Stats {
                    min: vec![f64::INFINITY; f.width],
                    max: vec![f64::NEG_INFINITY; f.width],
                    sum: vec![0.0; f.width],
                    sq: vec![0.0; f.width],
                    count: 0,
                })
                .collect(),
            spec,
            schema,
            data: None,
            videos: Vec::new(),
            entries: Vec::new(),
            tasks: Vec::new(),
            frames: 0,
        };
        // from here on, Drop removes `tmp` on any failure
        let data_path = tmp.join(DATA_FILE);
        let data_dir = data_path.parent().expect("has a parent");
        std::fs::create_dir_all(data_dir).map_err(io(data_dir))?;
        let file = File::create(&data_path).map_err(io(&data_path))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .build();
        writer.data = Some(
            ArrowWriter::try_new(file, writer.schema.clone(), Some(props))
                .map_err(parquet_err(&data_path))?,
        );
        for cam in writer.spec.cameras.clone() {
            let path = tmp.join(format!("videos/{}/chunk-000/file-000.mp4", cam.key));
            let folder = path.parent().expect("has a parent");
            std::fs::create_dir_all(folder).map_err(io(folder))?;
            writer.videos.push(VideoEncoder::create(
                &path,
                &cam.key,
                cam.width,
                cam.height,
                writer.spec.fps,
                writer.spec.encode,
            )?);
        }
        Ok(writer)
    }

    /// Episodes written so far.
    pub fn episodes(&self) -> usize {
        self.entries.len()
    }

    /// Appends one episode after checking every shape and value; a refused episode leaves the
    /// writer unusable (drop it: nothing is left on disk).
    pub fn add_episode(&mut self, ep: &EpisodeInput<'_>) -> Result<()> {
        let index = self.entries.len() as u64;
        let at = |field: &str| format!("episode {index}, `{field}`");
        if ep.length == 0 {
            return Err(invalid(at("length"), "an episode needs at least one frame"));
        }
        if ep.task.is_empty() {
            return Err(invalid(at("task"), "empty instruction"));
        }
        for (f, stats) in self.spec.features.iter().zip(&mut self.stats) {
            let values = ep
                .columns
                .get(&f.name)
                .ok_or_else(|| invalid(at(&f.name), "missing column"))?;
            if values.len() != ep.length * f.width {
                return Err(invalid(
                    at(&f.name),
                    format!(
                        "{} values, expected shape [{}, {}]",
                        values.len(),
                        ep.length,
                        f.width
                    ),
                ));
            }
            for (k, &v) in values.iter().enumerate() {
                let ok = match f.dtype {
                    NumericDtype::Float32 => v.is_finite(),
                    NumericDtype::Bool => v == 0.0 || v == 1.0,
                };
                if !ok {
                    return Err(invalid(
                        at(&f.name),
                        format!(
                            "frame {}, element {}: value {v} is not {}",
                            k / f.width,
                            k % f.width,
                            match f.dtype {
                                NumericDtype::Float32 => "finite",
                                NumericDtype::Bool => "0 or 1",
                            }
                        ),
                    ));
                }
                let e = k % f.width;
                let v = f64::from(v);
                stats.min[e] = stats.min[e].min(v);
                stats.max[e] = stats.max[e].max(v);
                stats.sum[e] += v;
                stats.sq[e] += v * v;
            }
            stats.count += ep.length as u64;
        }
        if let Some(extra) = ep
            .columns
            .keys()
            .find(|k| !self.spec.features.iter().any(|f| &f.name == *k))
        {
            return Err(invalid(at(extra), "not a feature of the dataset"));
        }
        let mut fields = Vec::new();
        for name in &self.spec.episode_fields {
            let v = *ep
                .fields
                .get(name)
                .ok_or_else(|| invalid(at(name), "missing episode field"))?;
            if !v.is_finite() {
                return Err(invalid(at(name), format!("value {v} is not finite")));
            }
            fields.push(v);
        }
        for cam in &self.spec.cameras {
            let frames = ep
                .frames
                .get(&cam.key)
                .ok_or_else(|| invalid(at(&cam.key), "missing camera frames"))?;
            if frames.len() != ep.length {
                return Err(invalid(
                    at(&cam.key),
                    format!(
                        "{} frames for an episode of length {}",
                        frames.len(),
                        ep.length
                    ),
                ));
            }
        }
        let task_index = match self.tasks.iter().position(|t| t == ep.task) {
            Some(i) => i,
            None => {
                self.tasks.push(ep.task.to_string());
                self.tasks.len() - 1
            }
        } as i64;
        // rows
        let n = ep.length;
        let mut arrays: Vec<ArrayRef> = Vec::new();
        for f in &self.spec.features {
            let values = &ep.columns[&f.name];
            let array: ArrayRef = match f.dtype {
                NumericDtype::Float32 => Arc::new(Float32Array::from(values.clone())),
                NumericDtype::Bool => Arc::new(BooleanArray::from(
                    values.iter().map(|&v| v == 1.0).collect::<Vec<_>>(),
                )),
            };
            arrays.push(if f.width == 1 {
                array
            } else {
                Arc::new(
                    FixedSizeListArray::try_new(element(), f.width as i32, array, None)
                        .map_err(|e| invalid(at(&f.name), e.to_string()))?,
                )
            });
        }
        let fps = self.spec.fps as f32;
        arrays.push(Arc::new(Float32Array::from_iter_values(
            (0..n).map(|k| k as f32 / fps),
        )));
        arrays.push(Arc::new(Int64Array::from_iter_values(0..n as i64)));
        arrays.push(Arc::new(Int64Array::from_iter_values(std::iter::repeat_n(
            index as i64,
            n,
        ))));
        let from = self.frames;
        arrays.push(Arc::new(Int64Array::from_iter_values(
            from as i64..(from + n as u64) as i64,
        )));
        arrays.push(Arc::new(Int64Array::from_iter_values(std::iter::repeat_n(
            task_index, n,
        ))));
        let batch = RecordBatch::try_new(self.schema.clone(), arrays)
            .map_err(|e| invalid(at("rows"), e.to_string()))?;
        let data_path = self.tmp_path(DATA_FILE);
        self.data
            .as_mut()
            .expect("open until finish")
            .write(&batch)
            .map_err(parquet_err(&data_path))?;
        // videos: the episode starts where the file's frames so far end
        let from_ts = self
            .videos
            .first()
            .map_or(0.0, |v| v.frames() as f64 / f64::from(self.spec.fps));
        for (cam, video) in self.spec.cameras.iter().zip(&mut self.videos) {
            for frame in &ep.frames[&cam.key] {
                video.push(frame)?;
            }
        }
        self.entries.push(EntryRow {
            length: n,
            task: ep.task.to_string(),
            from,
            from_ts,
            fields,
        });
        self.frames += n as u64;
        Ok(())
    }

    fn tmp_path(&self, rel: &str) -> PathBuf {
        self.tmp.as_ref().expect("open until finish").join(rel)
    }

    /// Writes the metadata and moves the dataset to its target; returns the target.
    pub fn finish(mut self) -> Result<PathBuf> {
        if self.entries.is_empty() {
            return Err(invalid("episodes", "a dataset needs at least one episode"));
        }
        let data_path = self.tmp_path(DATA_FILE);
        self.data
            .take()
            .expect("open until finish")
            .close()
            .map_err(parquet_err(&data_path))?;
        for video in std::mem::take(&mut self.videos) {
            video.finish()?;
        }
        self.write_episodes()?;
        self.write_tasks()?;
        self.write_json("meta/stats.json", &self.stats_json())?;
        self.write_json("meta/info.json", &self.info_json())?;
        let tmp = self.tmp.take().expect("open until finish");
        if self.target.exists() {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(invalid(
                "out",
                format!("{} appeared while writing", self.target.display()),
            ));
        }
        std::fs::rename(&tmp, &self.target).map_err(|e| {
            let _ = std::fs::remove_dir_all(&tmp);
            LeRobotError::Io {
                path: self.target.clone(),
                source: e,
            }
        })?;
        Ok(self.target.clone())
    }

    fn write_json(&self, rel: &str, value: &serde_json::Value) -> Result<()> {
        let path = self.tmp_path(rel);
        let text = serde_json::to_string_pretty(value).expect("JSON values serialise");
        std::fs::write(&path, text + "\n").map_err(io(&path))
    }

    fn write_parquet(&self, rel: &str, batch: RecordBatch) -> Result<()> {
        let path = self.tmp_path(rel);
        let folder = path.parent().expect("has a parent");
        std::fs::create_dir_all(folder).map_err(io(folder))?;
        let file = File::create(&path).map_err(io(&path))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .build();
        let mut w =
            ArrowWriter::try_new(file, batch.schema(), Some(props)).map_err(parquet_err(&path))?;
        w.write(&batch).map_err(parquet_err(&path))?;
        w.close().map_err(parquet_err(&path))?;
        Ok(())
    }

    fn write_episodes(&self) -> Result<()> {
        let n = self.entries.len();
        let fps = f64::from(self.spec.fps);
        let mut fields: Vec<Field> = Vec::new();
        let mut arrays: Vec<ArrayRef> = Vec::new();
        let int = |v: Vec<i64>| -> ArrayRef { Arc::new(Int64Array::from(v)) };
        let zeros = || int(vec![0; n]);
        let mut push = |name: &str, array: ArrayRef| {
            fields.push(Field::new(name, array.data_type().clone(), false));
            arrays.push(array);
        };
        push("episode_index", int((0..n as i64).collect()));
        let mut tasks = ListBuilder::new(StringBuilder::new());
        for e in &self.entries {
            tasks.values().append_value(&e.task);
            tasks.append(true);
        }
        push("tasks", Arc::new(tasks.finish()));
        push(
            "length",
            int(self.entries.iter().map(|e| e.length as i64).collect()),
        );
        push("data/chunk_index", zeros());
        push("data/file_index", zeros());
        push(
            "dataset_from_index",
            int(self.entries.iter().map(|e| e.from as i64).collect()),
        );
        push(
            "dataset_to_index",
            int(self
                .entries
                .iter()
                .map(|e| (e.from + e.length as u64) as i64)
                .collect()),
        );
        for cam in &self.spec.cameras {
            push(&format!("videos/{}/chunk_index", cam.key), zeros());
            push(&format!("videos/{}/file_index", cam.key), zeros());
            push(
                &format!("videos/{}/from_timestamp", cam.key),
                Arc::new(Float64Array::from(
                    self.entries.iter().map(|e| e.from_ts).collect::<Vec<_>>(),
                )),
            );
            push(
                &format!("videos/{}/to_timestamp", cam.key),
                Arc::new(Float64Array::from(
                    self.entries
                        .iter()
                        .map(|e| e.from_ts + e.length as f64 / fps)
                        .collect::<Vec<_>>(),
                )),
            );
        }
        for (i, name) in self.spec.episode_fields.iter().enumerate() {
            push(
                name,
                Arc::new(Float64Array::from(
                    self.entries.iter().map(|e| e.fields[i]).collect::<Vec<_>>(),
                )),
            );
        }
        push("meta/episodes/chunk_index", zeros());
        push("meta/episodes/file_index", zeros());
        let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), arrays)
            .map_err(|e| invalid("episodes", e.to_string()))?;
        self.write_parquet(EPISODES_FILE, batch)
    }

    fn write_tasks(&self) -> Result<()> {
        // the pandas metadata makes `pd.read_parquet` restore the task string as the index,
        // which is where LeRobot looks it up (`tasks.iloc[i].name`)
        let pandas = serde_json::json!({
            "index_columns": ["__index_level_0__"],
            "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                 "numpy_type": "int64", "metadata": null},
                {"name": null, "field_name": "__index_level_0__", "pandas_type": "unicode",
                 "numpy_type": "object", "metadata": null}
            ],
            "attributes": {},
            "creator": {"library": "pelican", "version": env!("CARGO_PKG_VERSION")},
            "pandas_version": "2.0.0"
        });
        let schema = Schema::new(vec![
            Field::new("task_index", DataType::Int64, false),
            Field::new("__index_level_0__", DataType::LargeUtf8, false),
        ])
        .with_metadata(std::collections::HashMap::from([(
            "pandas".to_string(),
            pandas.to_string(),
        )]));
        let batch = RecordBatch::try_new(
            Arc::new(schema),
            vec![
                Arc::new(Int64Array::from_iter_values(0..self.tasks.len() as i64)),
                Arc::new(LargeStringArray::from_iter_values(self.tasks.iter())),
            ],
        )
        .map_err(|e| invalid("tasks", e.to_string()))?;
        self.write_parquet("meta/tasks.parquet", batch)
    }

    fn stats_json(&self) -> serde_json::Value {
        let mut out = serde_json::Map::new();
        for (f, s) in self.spec.features.iter().zip(&self.stats) {
            let c = s.count.max(1) as f64;
            let mean: Vec<f64> = s.sum.iter().map(|v| v / c).collect();
            let std: Vec<f64> =
                s.sq.iter()
                    .zip(&mean)
                    .map(|(q, m)| (q / c - m * m).max(0.0).sqrt())
                    .collect();
            out.insert(
                f.name.clone(),
                serde_json::json!({"min": s.min, "max": s.max, "mean": mean, "std": std, "count": [s.count]}),
            );
        }
        serde_json::Value::Object(out)
    }

    fn info_json(&self) -> serde_json::Value {
        let mut features = serde_json::Map::new();
        for f in &self.spec.features {
            features.insert(
                f.name.clone(),
                serde_json::json!({
                    "dtype": match f.dtype { NumericDtype::Float32 => "float32", NumericDtype::Bool => "bool" },
                    "shape": [f.width],
                    "names": f.names,
                }),
            );
        }
        for cam in &self.spec.cameras {
            features.insert(
                cam.key.clone(),
                serde_json::json!({
                    "dtype": "video",
                    "shape": [cam.height, cam.width, 3],
                    "names": ["height", "width", "channels"],
                    "info": {
                        "video.height": cam.height, "video.width": cam.width,
                        "video.codec": self.spec.encode.codec.info_name(),
                        "video.pix_fmt": "yuv420p", "video.is_depth_map": false,
                        "video.fps": self.spec.fps, "video.channels": 3, "has_audio": false
                    }
                }),
            );
        }
        features.insert(
            "timestamp".into(),
            serde_json::json!({"dtype": "float32", "shape": [1], "names": null}),
        );
        for n in ["frame_index", "episode_index", "index", "task_index"] {
            features.insert(
                n.into(),
                serde_json::json!({"dtype": "int64", "shape": [1], "names": null}),
            );
        }
        let mut info = serde_json::json!({
            "codebase_version": WRITTEN_VERSION,
            "robot_type": self.spec.robot_type,
            "total_episodes": self.entries.len(),
            "total_frames": self.frames,
            "total_tasks": self.tasks.len(),
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": self.spec.fps,
            "splits": {"train": format!("0:{}", self.entries.len())},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": if self.spec.cameras.is_empty() { serde_json::Value::Null } else {
                serde_json::Value::from("videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
            },
            "features": features,
        });
        for (k, v) in &self.spec.info_extra {
            info[k] = v.clone();
        }
        info
    }
}

impl Drop for LeRobotWriter {
    fn drop(&mut self) {
        if let Some(tmp) = self.tmp.take() {
            // not finished: leave nothing behind
            self.data.take();
            self.videos.clear();
            let _ = std::fs::remove_dir_all(tmp);
        }
    }
}
