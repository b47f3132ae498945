//! The episodes metadata and the task table: where each episode's rows and video segments
//! are, how long it is, and its instructions (docs/lerobot.md, "Layout").
//!
//! - v3.0: `meta/episodes/chunk-*/file-*.parquet` (one row per episode: `length`, `tasks`,
//!   `data/chunk_index`, `data/file_index`, `dataset_from_index`, `dataset_to_index`, and per
//!   camera `videos/<key>/{chunk_index, file_index, from_timestamp, to_timestamp}`) and
//!   `meta/tasks.parquet` (the task string is the pandas index `__index_level_0__`, or a
//!   `task` column).
//! - v2.x: `meta/episodes.jsonl` (`episode_index`, `tasks`, `length`; the rows are the
//!   episode's own file, the video its own MP4 from time 0) and `meta/tasks.jsonl`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use arrow_array::Array;
use arrow_array::cast::AsArray;

use super::error::{LeRobotError, Result, io, meta};
use super::info::{Info, Layout, Value, template_path};
use super::table::{numeric_values, read_all, string_values};

/// Folder of the v3.0 episodes metadata.
pub const EPISODES_DIR: &str = "meta/episodes";
/// The v2.x episodes metadata.
pub const EPISODES_JSONL: &str = "meta/episodes.jsonl";
/// The v3.0 task table.
pub const TASKS_PARQUET: &str = "meta/tasks.parquet";
/// The v2.x task table.
pub const TASKS_JSONL: &str = "meta/tasks.jsonl";

/// Where one camera's frames of an episode are.
#[derive(Debug, Clone, PartialEq)]
pub struct VideoSegment {
    /// The MP4 file.
    pub path: PathBuf,
    /// Time of the episode's first frame in that file (0 in v2.x).
    pub from_timestamp: f64,
    /// Time just past its last frame (v3.0), if recorded.
    pub to_timestamp: Option<f64>,
}

/// One episode's entry.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    /// `episode_index`.
    pub index: u64,
    /// Frames.
    pub length: usize,
    /// Instructions.
    pub tasks: Vec<String>,
    /// The parquet file holding its rows.
    pub data_path: PathBuf,
    /// Global index of its first row (`dataset_from_index`; in v2.x the sum of the earlier
    /// lengths).
    pub from_index: u64,
    /// One past its last row.
    pub to_index: u64,
    /// Per video key.
    pub videos: BTreeMap<String, VideoSegment>,
    /// Other scalar fields of the entry (a recorder's `success`, ...): numbers, bools as 0/1.
    pub fields: BTreeMap<String, f64>,
}

/// Keys of an episode entry that are not extra fields.
fn is_known_field(name: &str) -> bool {
    matches!(
        name,
        "episode_index" | "tasks" | "length" | "dataset_from_index" | "dataset_to_index"
    ) || ["stats/", "videos/", "data/", "meta/"]
        .iter()
        .any(|p| name.starts_with(p))
}

/// Reads the task table: task index -> instruction.
pub(crate) fn read_tasks(dir: &Path, layout: Layout) -> Result<BTreeMap<u64, String>> {
    match layout {
        Layout::V2 => {
            let path = dir.join(TASKS_JSONL);
            let mut out = BTreeMap::new();
            for (n, line) in jsonl(&path)? {
                let index = line["task_index"]
                    .as_u64()
                    .ok_or_else(|| meta(&path, format!("line {n}: no integer `task_index`")))?;
                let task = line["task"]
                    .as_str()
                    .ok_or_else(|| meta(&path, format!("line {n}: no string `task`")))?;
                out.insert(index, task.to_string());
            }
            Ok(out)
        }
        Layout::V3 => {
            let path = dir.join(TASKS_PARQUET);
            let mut out = BTreeMap::new();
            for batch in read_all(&path)? {
                let col = |name: &str| batch.column_by_name(name).cloned();
                let index =
                    col("task_index").ok_or_else(|| meta(&path, "no column `task_index`"))?;
                let task = col("task")
                    .or_else(|| col("__index_level_0__"))
                    .ok_or_else(|| meta(&path, "no column `task` (nor the pandas index)"))?;
                let index = numeric_values(index.as_ref(), 1)
                    .map_err(|r| meta(&path, format!("`task_index`: {r}")))?;
                let task =
                    string_values(task.as_ref()).map_err(|r| meta(&path, format!("task: {r}")))?;
                for (i, t) in index.into_iter().zip(task) {
                    out.insert(i as u64, t);
                }
            }
            Ok(out)
        }
    }
}

/// Reads every episode's entry, in episode order.
pub(crate) fn read_episodes(dir: &Path, info: &Info, layout: Layout) -> Result<Vec<EpisodeMeta>> {
    let episodes = match layout {
        Layout::V2 => read_v2(dir, info)?,
        Layout::V3 => read_v3(dir, info)?,
    };
    let listed = if layout == Layout::V2 {
        dir.join(EPISODES_JSONL)
    } else {
        dir.join(EPISODES_DIR)
    };
    if episodes.len() as u64 != info.total_episodes {
        return Err(meta(
            &listed,
            format!(
                "{} episodes listed, meta/info.json says total_episodes = {}",
                episodes.len(),
                info.total_episodes
            ),
        ));
    }
    for (i, e) in episodes.iter().enumerate() {
        if e.index != i as u64 {
            return Err(meta(
                &listed,
                format!("episode {} listed where episode {i} belongs", e.index),
            ));
        }
        if e.to_index - e.from_index != e.length as u64 {
            return Err(LeRobotError::Episode {
                path: listed.clone(),
                episode: e.index,
                reason: format!(
                    "rows [{}, {}) but length {}",
                    e.from_index, e.to_index, e.length
                ),
            });
        }
    }
    Ok(episodes)
}

fn jsonl(path: &Path) -> Result<Vec<(usize, serde_json::Value)>> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, l)| {
            serde_json::from_str(l)
                .map(|v| (n + 1, v))
                .map_err(|e| meta(path, format!("line {}: {e}", n + 1)))
        })
        .collect()
}

fn read_v2(dir: &Path, info: &Info) -> Result<Vec<EpisodeMeta>> {
    let path = dir.join(EPISODES_JSONL);
    let mut out: Vec<EpisodeMeta> = Vec::new();
    let mut from = 0u64;
    let mut lines = jsonl(&path)?;
    lines.sort_by_key(|(_, v)| v["episode_index"].as_u64().unwrap_or(u64::MAX));
    for (n, line) in lines {
        let index = line["episode_index"]
            .as_u64()
            .ok_or_else(|| meta(&path, format!("line {n}: no integer `episode_index`")))?;
        let length = line["length"]
            .as_u64()
            .ok_or_else(|| meta(&path, format!("line {n}: no integer `length`")))?;
        let tasks = line["tasks"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|t| t.as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default();
        let chunk = index / info.chunks_size.max(1);
        let data_path = template_path(
            dir,
            &info.data_path,
            &[
                ("episode_chunk", Value::Int(chunk)),
                ("episode_index", Value::Int(index)),
            ],
        )?;
        let mut videos = BTreeMap::new();
        if let Some(template) = &info.video_path {
            for key in info.video_keys() {
                let p = template_path(
                    dir,
                    template,
                    &[
                        ("episode_chunk", Value::Int(chunk)),
                        ("video_key", Value::Str(&key)),
                        ("episode_index", Value::Int(index)),
                    ],
                )?;
                videos.insert(
                    key,
                    VideoSegment {
                        path: p,
                        from_timestamp: 0.0,
                        to_timestamp: None,
                    },
                );
            }
        }
        let fields = line
            .as_object()
            .map(|o| {
                o.iter()
                    .filter(|(k, _)| !is_known_field(k))
                    .filter_map(|(k, v)| {
                        v.as_f64()
                            .or_else(|| v.as_bool().map(|b| f64::from(u8::from(b))))
                            .map(|x| (k.clone(), x))
                    })
                    .collect()
            })
            .unwrap_or_default();
        out.push(EpisodeMeta {
            index,
            length: length as usize,
            tasks,
            data_path,
            from_index: from,
            to_index: from + length,
            videos,
            fields,
        });
        from += length;
    }
    Ok(out)
}

fn v3_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let root = dir.join(EPISODES_DIR);
    let mut files = Vec::new();
    let chunks = std::fs::read_dir(&root).map_err(io(&root))?;
    for chunk in chunks {
        let chunk = chunk.map_err(io(&root))?.path();
        if !chunk.is_dir() {
            continue;
        }
        for f in std::fs::read_dir(&chunk).map_err(io(&chunk))? {
            let f = f.map_err(io(&chunk))?.path();
            if f.extension().is_some_and(|e| e == "parquet") {
                files.push(f);
            }
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(meta(&root, "no episodes parquet file"));
    }
    Ok(files)
}

fn read_v3(dir: &Path, info: &Info) -> Result<Vec<EpisodeMeta>> {
    let video_keys = info.video_keys();
    let mut out = Vec::new();
    for path in v3_files(dir)? {
        for batch in read_all(&path)? {
            let rows = batch.num_rows();
            let ints = |name: &str| -> Result<Vec<f64>> {
                let col = batch
                    .column_by_name(name)
                    .ok_or_else(|| meta(&path, format!("no column `{name}`")))?;
                numeric_values(col.as_ref(), 1).map_err(|r| meta(&path, format!("`{name}`: {r}")))
            };
            let index = ints("episode_index")?;
            let length = ints("length")?;
            let data_chunk = ints("data/chunk_index")?;
            let data_file = ints("data/file_index")?;
            let from = ints("dataset_from_index")?;
            let to = ints("dataset_to_index")?;
            let tasks = batch
                .column_by_name("tasks")
                .ok_or_else(|| meta(&path, "no column `tasks`"))?;
            let tasks =
                task_lists(tasks.as_ref()).map_err(|r| meta(&path, format!("`tasks`: {r}")))?;
            let mut videos: Vec<BTreeMap<String, VideoSegment>> = vec![BTreeMap::new(); rows];
            if let Some(template) = &info.video_path {
                for key in &video_keys {
                    let chunk = ints(&format!("videos/{key}/chunk_index"))?;
                    let file = ints(&format!("videos/{key}/file_index"))?;
                    let from_ts = ints(&format!("videos/{key}/from_timestamp"))?;
                    let to_ts = ints(&format!("videos/{key}/to_timestamp")).ok();
                    for r in 0..rows {
                        let p = template_path(
                            dir,
                            template,
                            &[
                                ("video_key", Value::Str(key)),
                                ("chunk_index", Value::Int(chunk[r] as u64)),
                                ("file_index", Value::Int(file[r] as u64)),
                            ],
                        )?;
                        videos[r].insert(
                            key.clone(),
                            VideoSegment {
                                path: p,
                                from_timestamp: from_ts[r],
                                to_timestamp: to_ts.as_ref().map(|t| t[r]),
                            },
                        );
                    }
                }
            }
            let mut fields: Vec<BTreeMap<String, f64>> = vec![BTreeMap::new(); rows];
            for (name, col) in batch.schema().fields().iter().zip(batch.columns()) {
                if is_known_field(name.name()) {
                    continue;
                }
                if let Ok(values) = numeric_values(col.as_ref(), 1) {
                    for (r, v) in values.into_iter().enumerate() {
                        fields[r].insert(name.name().clone(), v);
                    }
                }
            }
            for (r, ((videos, tasks), fields)) in
                videos.into_iter().zip(tasks).zip(fields).enumerate()
            {
                let data_path = template_path(
                    dir,
                    &info.data_path,
                    &[
                        ("chunk_index", Value::Int(data_chunk[r] as u64)),
                        ("file_index", Value::Int(data_file[r] as u64)),
                    ],
                )?;
                out.push(EpisodeMeta {
                    index: index[r] as u64,
                    length: length[r] as usize,
                    tasks,
                    data_path,
                    from_index: from[r] as u64,
                    to_index: to[r] as u64,
                    videos,
                    fields,
                });
            }
        }
    }
    out.sort_by_key(|e| e.index);
    Ok(out)
}

fn task_lists(array: &dyn Array) -> std::result::Result<Vec<Vec<String>>, String> {
    if let Some(l) = array.as_list_opt::<i32>() {
        return (0..l.len())
            .map(|i| string_values(l.value(i).as_ref()))
            .collect();
    }
    if let Some(l) = array.as_list_opt::<i64>() {
        return (0..l.len())
            .map(|i| string_values(l.value(i).as_ref()))
            .collect();
    }
    Err(format!(
        "values of type {} are not lists of strings",
        array.data_type()
    ))
}
