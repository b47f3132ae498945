//! Parquet rows of one episode, read batch by batch through arrow (docs/lerobot.md, "Readers").
//!
//! Only the columns asked for are decoded (a projection on the file's root columns), and only
//! the rows whose `episode_index` is the episode's are kept, so a v3.0 data file holding many
//! episodes costs memory for one record batch plus the episode's own rows. Every numeric
//! feature becomes `f64` values, row-major: `f32` and `i64` up to 2^53 convert exactly, so the
//! values compare exactly against what LeRobot returns.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;

use arrow_array::cast::AsArray;
use arrow_array::types::{
    Float16Type, Float32Type, Float64Type, Int8Type, Int16Type, Int32Type, Int64Type, UInt8Type,
    UInt16Type, UInt32Type, UInt64Type,
};
use arrow_array::{Array, ArrayRef, RecordBatch};
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use super::error::{LeRobotError, Result, io};

/// Rows read per record batch.
const BATCH_ROWS: usize = 1024;

/// One numeric column of an episode: `width` values per frame, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    /// Values per frame (the product of the feature's shape).
    pub width: usize,
    /// `frames * width` values.
    pub values: Vec<f64>,
}

impl Column {
    /// Frames in the column.
    pub fn frames(&self) -> usize {
        self.values.len().checked_div(self.width).unwrap_or(0)
    }

    /// The values of frame `i`.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.values[i * self.width..(i + 1) * self.width]
    }
}

/// What to read from a data file: the episode and the columns with their expected widths.
#[derive(Debug, Clone)]
pub(crate) struct RowQuery<'a> {
    pub episode: u64,
    /// (column name, values per frame)
    pub columns: &'a [(String, usize)],
}

/// Reads `query.columns` (plus `episode_index`) of the rows of `query.episode` in `path`.
/// The rows of the episode must be contiguous, as LeRobot writes them.
pub(crate) fn read_episode_rows(
    path: &Path,
    query: &RowQuery<'_>,
) -> Result<BTreeMap<String, Column>> {
    let parquet_err = |e: parquet::errors::ParquetError| LeRobotError::Parquet {
        path: path.to_path_buf(),
        episode: Some(query.episode),
        reason: e.to_string(),
    };
    let column_err = |column: &str, reason: String| LeRobotError::Column {
        path: path.to_path_buf(),
        episode: query.episode,
        column: column.to_string(),
        reason,
    };
    let file = File::open(path).map_err(|e| LeRobotError::Episode {
        path: path.to_path_buf(),
        episode: query.episode,
        reason: format!("cannot open the episode's data file: {e}"),
    })?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet_err)?;
    let schema = builder.schema().clone();
    let root_of = |name: &str| schema.index_of(name).ok();
    let episode_root = root_of("episode_index").ok_or_else(|| {
        column_err(
            "episode_index",
            "no such column in the data file".to_string(),
        )
    })?;
    let mut roots = vec![episode_root];
    for (name, _) in query.columns {
        let root = root_of(name).ok_or_else(|| {
            column_err(
                name,
                format!(
                    "no such column in the data file (columns: {})",
                    schema
                        .fields()
                        .iter()
                        .map(|f| f.name().as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })?;
        if !roots.contains(&root) {
            roots.push(root);
        }
    }
    let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
    let reader = builder
        .with_projection(mask)
        .with_batch_size(BATCH_ROWS)
        .build()
        .map_err(parquet_err)?;
    let mut out: BTreeMap<String, Column> = query
        .columns
        .iter()
        .map(|(name, width)| {
            (
                name.clone(),
                Column {
                    width: *width,
                    values: Vec::new(),
                },
            )
        })
        .collect();
    let mut seen = false;
    for batch in reader {
        let batch = batch.map_err(|e| LeRobotError::Parquet {
            path: path.to_path_buf(),
            episode: Some(query.episode),
            reason: e.to_string(),
        })?;
        let episodes = numeric_values(batch_column(&batch, "episode_index"), 1)
            .map_err(|r| column_err("episode_index", r))?;
        let first = episodes.iter().position(|&e| e == query.episode as f64);
        let Some(first) = first else {
            if seen {
                break;
            }
            continue;
        };
        let count = episodes[first..]
            .iter()
            .take_while(|&&e| e == query.episode as f64)
            .count();
        if seen && first != 0 {
            return Err(column_err(
                "episode_index",
                "the episode's rows are not contiguous".to_string(),
            ));
        }
        seen = true;
        for (name, width) in query.columns {
            let array = batch_column(&batch, name).slice(first, count);
            let values = numeric_values(&array, *width).map_err(|r| column_err(name, r))?;
            out.get_mut(name)
                .expect("every queried column")
                .values
                .extend(values);
        }
        if first + count < batch.num_rows() {
            break;
        }
    }
    Ok(out)
}

fn batch_column<'a>(batch: &'a RecordBatch, name: &str) -> &'a dyn Array {
    batch
        .column_by_name(name)
        .map(|a| a.as_ref())
        .expect("projected columns are in the batch")
}

/// The values of a scalar or list column as `f64`, `width` per row, or why not.
pub(crate) fn numeric_values(
    array: &dyn Array,
    width: usize,
) -> std::result::Result<Vec<f64>, String> {
    let rows = array.len();
    if array.null_count() > 0 {
        return Err(format!("{} null rows", array.null_count()));
    }
    if let Some(list) = array.as_fixed_size_list_opt() {
        let n = list.value_length() as usize;
        if n != width {
            return Err(format!(
                "{n} values per frame, expected shape [{width}] (meta/info.json)"
            ));
        }
        let inner = list.values().slice(list.offset() * width, rows * width);
        return numeric_values(&inner, 1);
    }
    let lists: Option<(Vec<usize>, ArrayRef)> = if let Some(l) = array.as_list_opt::<i32>() {
        Some((
            l.value_offsets().iter().map(|&o| o as usize).collect(),
            l.values().clone(),
        ))
    } else {
        array.as_list_opt::<i64>().map(|l| {
            (
                l.value_offsets().iter().map(|&o| o as usize).collect(),
                l.values().clone(),
            )
        })
    };
    if let Some((offsets, values)) = lists {
        let mut out = Vec::with_capacity(rows * width);
        for (i, w) in offsets.windows(2).enumerate() {
            let len = w[1] - w[0];
            if len != width {
                return Err(format!(
                    "row {i} has {len} values, expected shape [{width}] (meta/info.json)"
                ));
            }
            out.extend(numeric_values(&values.slice(w[0], len), 1)?);
        }
        return Ok(out);
    }
    if width != 1 {
        return Err(format!(
            "one {} value per frame, expected shape [{width}] (meta/info.json)",
            array.data_type()
        ));
    }
    scalar_values(array)
}

fn scalar_values(array: &dyn Array) -> std::result::Result<Vec<f64>, String> {
    macro_rules! primitive {
        ($($t:ty),*) => {
            $(if let Some(a) = array.as_primitive_opt::<$t>() {
                return Ok(a.values().iter().map(|&v| v as f64).collect());
            })*
        };
    }
    primitive!(
        Float32Type,
        Float64Type,
        Int8Type,
        Int16Type,
        Int32Type,
        Int64Type,
        UInt8Type,
        UInt16Type,
        UInt32Type,
        UInt64Type
    );
    if let Some(a) = array.as_primitive_opt::<Float16Type>() {
        return Ok(a.values().iter().map(|v| v.to_f64()).collect());
    }
    if let Some(a) = array.as_boolean_opt() {
        return Ok(a
            .iter()
            .map(|v| if v == Some(true) { 1.0 } else { 0.0 })
            .collect());
    }
    Err(format!(
        "values of type {} are not numbers",
        array.data_type()
    ))
}

/// Strings of a string column (tasks), or why not.
pub(crate) fn string_values(array: &dyn Array) -> std::result::Result<Vec<String>, String> {
    let own = |s: Option<&str>| s.unwrap_or_default().to_string();
    if let Some(a) = array.as_string_opt::<i32>() {
        return Ok(a.iter().map(own).collect());
    }
    if let Some(a) = array.as_string_opt::<i64>() {
        return Ok(a.iter().map(own).collect());
    }
    if let Some(a) = array.as_string_view_opt() {
        return Ok(a.iter().map(own).collect());
    }
    Err(format!(
        "values of type {} are not strings",
        array.data_type()
    ))
}

/// Every record batch of a (small, metadata) parquet file.
pub(crate) fn read_all(path: &Path) -> Result<Vec<RecordBatch>> {
    let parquet_err = |e: parquet::errors::ParquetError| LeRobotError::Parquet {
        path: path.to_path_buf(),
        episode: None,
        reason: e.to_string(),
    };
    let file = File::open(path).map_err(io(path))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(parquet_err)?
        .with_batch_size(BATCH_ROWS)
        .build()
        .map_err(parquet_err)?;
    reader
        .map(|b| {
            b.map_err(|e| LeRobotError::Parquet {
                path: path.to_path_buf(),
                episode: None,
                reason: e.to_string(),
            })
        })
        .collect()
}
