//! The packed `episodes.safetensors` read by byte ranges: `u64` LE header length, JSON header,
//! then the data. A dataset can be hundreds of MB (every frame of every episode, twice), so
//! the header is parsed once and only the ranges a reader asks for are read: a suite over the
//! first 20 episodes of a 1000-episode dataset reads a few hundred KB.

use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use safetensors::Dtype;
use serde::Deserialize;

use crate::error::{DataError, Result, format_error, io_error};

/// Largest header read (the format's own limit is 100 MB; an episode file's header lists nine
/// tensors and is a few hundred bytes).
const MAX_HEADER_BYTES: u64 = 1 << 20;

#[derive(Debug, Deserialize)]
struct HeaderEntry {
    dtype: Dtype,
    shape: Vec<usize>,
    data_offsets: (u64, u64),
}

/// One tensor's place in the file.
#[derive(Debug, Clone)]
pub struct TensorSpan {
    /// Tensor name.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Absolute file offset of the first byte.
    start: u64,
    /// Bytes.
    len: u64,
}

/// A safetensors file opened for range reads.
#[derive(Debug)]
pub struct PackedFile {
    path: PathBuf,
    file: File,
    header: serde_json::Map<String, serde_json::Value>,
    data_start: u64,
    file_len: u64,
}

impl PackedFile {
    /// Opens `path` and parses its header.
    pub fn open(path: &Path) -> Result<Self> {
        let mut file = File::open(path).map_err(io_error(path))?;
        let file_len = file.metadata().map_err(io_error(path))?.len();
        let mut len = [0u8; 8];
        file.read_exact(&mut len).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                format_error(
                    path,
                    "not a safetensors file (shorter than its header length)",
                )
            } else {
                DataError::Io {
                    path: path.to_path_buf(),
                    source: e,
                }
            }
        })?;
        let header_len = u64::from_le_bytes(len);
        if header_len > MAX_HEADER_BYTES || 8 + header_len > file_len {
            return Err(format_error(
                path,
                format!("not a safetensors file (header length {header_len})"),
            ));
        }
        let mut header = vec![0u8; header_len as usize];
        file.read_exact(&mut header).map_err(io_error(path))?;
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

    /// The file's path (for error messages).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Finds tensor `name`, checks its dtype and that its offsets hold its shape inside the
    /// file.
    pub fn tensor(&self, name: &str, dtype: Dtype) -> Result<TensorSpan> {
        let value = self
            .header
            .get(name)
            .ok_or_else(|| format_error(&self.path, format!("tensor `{name}` is missing")))?;
        let entry: HeaderEntry = serde_json::from_value(value.clone())
            .map_err(|e| format_error(&self.path, format!("tensor `{name}`: {e}")))?;
        if entry.dtype != dtype {
            return Err(format_error(
                &self.path,
                format!("tensor `{name}` must be {dtype:?}, got {:?}", entry.dtype),
            ));
        }
        let (begin, end) = entry.data_offsets;
        let elements = entry
            .shape
            .iter()
            .try_fold(1u64, |acc, &d| acc.checked_mul(d as u64));
        let expected = elements.and_then(|e| e.checked_mul((dtype.bitsize() / 8) as u64));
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
                    "tensor `{name}`: offsets {begin}..{end} do not hold a {:?} {dtype:?} \
                     tensor inside the file",
                    entry.shape
                ),
            ));
        }
        Ok(TensorSpan {
            name: name.to_string(),
            shape: entry.shape,
            start: self.data_start + begin,
            len: end - begin,
        })
    }

    /// Finds tensor `name` and checks its dtype and exact shape.
    pub fn tensor_shaped(&self, name: &str, dtype: Dtype, shape: &[usize]) -> Result<TensorSpan> {
        let span = self.tensor(name, dtype)?;
        if span.shape != shape {
            return Err(format_error(
                &self.path,
                format!("`{name}` must be {dtype:?} {shape:?}, got {:?}", span.shape),
            ));
        }
        Ok(span)
    }

    /// `len` bytes at `offset` inside `tensor`.
    pub fn read_range(
        &mut self,
        tensor: &TensorSpan,
        offset: usize,
        len: usize,
    ) -> Result<Vec<u8>> {
        if offset as u64 + len as u64 > tensor.len {
            return Err(format_error(
                &self.path,
                format!("read past the end of tensor `{}`", tensor.name),
            ));
        }
        let mut buffer = vec![0u8; len];
        self.file
            .seek(SeekFrom::Start(tensor.start + offset as u64))
            .and_then(|_| self.file.read_exact(&mut buffer))
            .map_err(io_error(&self.path))?;
        Ok(buffer)
    }

    /// The whole tensor's bytes.
    pub fn read_all(&mut self, tensor: &TensorSpan) -> Result<Vec<u8>> {
        self.read_range(tensor, 0, tensor.len as usize)
    }

    /// Every element of a tensor as fixed-size little-endian byte arrays.
    pub fn read_elements<const N: usize>(&mut self, tensor: &TensorSpan) -> Result<Vec<[u8; N]>> {
        let bytes = self.read_all(tensor)?;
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

/// Little-endian f32 values of `bytes`.
pub fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}
