//! Identity of a loaded checkpoint: a SHA-256 over its files, so cache keys and run manifests
//! change whenever any weight, config or tokenizer file changes.

use std::path::Path;

use sha2::{Digest, Sha256};

use crate::error::EngineError;

/// Which checkpoint served a result.
#[derive(Debug, Clone, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct ModelVersion {
    /// "evaluator", "world_model" or "tokenizer".
    pub component: String,
    /// Folder name of the checkpoint.
    pub name: String,
    /// Lowercase hex SHA-256 over (relative path, length, bytes) of every file, in path order.
    pub sha256: String,
}

impl ModelVersion {
    /// Hashes every regular file under each of `dirs` (recursively, sorted by relative path).
    pub fn of_dirs(component: &str, dirs: &[&Path]) -> Result<Self, EngineError> {
        let mut hasher = Sha256::new();
        for dir in dirs {
            let mut files = Vec::new();
            collect_files(dir, dir, &mut files)?;
            files.sort();
            for relative in files {
                let bytes = std::fs::read(dir.join(&relative)).map_err(|e| {
                    EngineError::Internal(format!(
                        "cannot read {}: {e}",
                        dir.join(&relative).display()
                    ))
                })?;
                hasher.update(relative.as_bytes());
                hasher.update((bytes.len() as u64).to_le_bytes());
                hasher.update(&bytes);
            }
        }
        let name = dirs
            .first()
            .and_then(|d| d.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        Ok(Self {
            component: component.to_string(),
            name,
            sha256: hex::encode(hasher.finalize()),
        })
    }
}

/// One file of a checkpoint folder with its own SHA-256 (a report's provenance names each).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ModelFile {
    /// Relative to the `base` given to [`file_hashes`], `/`-separated.
    pub path: String,
    pub bytes: u64,
    /// Lowercase hex SHA-256 of the file's bytes.
    pub sha256: String,
}

/// The SHA-256 of every regular file under each of `dirs` (recursively), named relative to
/// `base` and sorted by that name: the files whose (path, length, bytes) make up
/// [`ModelVersion::of_dirs`].
pub fn file_hashes(base: &Path, dirs: &[&Path]) -> Result<Vec<ModelFile>, EngineError> {
    let mut out = Vec::new();
    for dir in dirs {
        let mut files = Vec::new();
        collect_files(dir, dir, &mut files)?;
        for relative in files {
            let path = dir.join(&relative);
            let bytes = std::fs::read(&path).map_err(|e| {
                EngineError::Internal(format!("cannot read {}: {e}", path.display()))
            })?;
            let name = path
                .strip_prefix(base)
                .unwrap_or(&path)
                .to_string_lossy()
                .replace('\\', "/");
            out.push(ModelFile {
                path: name,
                bytes: bytes.len() as u64,
                sha256: hex::encode(Sha256::digest(&bytes)),
            });
        }
    }
    out.sort_by(|a, b| a.path.cmp(&b.path));
    Ok(out)
}

fn collect_files(root: &Path, dir: &Path, out: &mut Vec<String>) -> Result<(), EngineError> {
    let entries = std::fs::read_dir(dir)
        .map_err(|e| EngineError::Internal(format!("cannot list {}: {e}", dir.display())))?;
    for entry in entries {
        let entry = entry
            .map_err(|e| EngineError::Internal(format!("cannot list {}: {e}", dir.display())))?;
        let path = entry.path();
        let kind = entry
            .file_type()
            .map_err(|e| EngineError::Internal(format!("cannot stat {}: {e}", path.display())))?;
        if kind.is_dir() {
            collect_files(root, &path, out)?;
        } else if kind.is_file() {
            let relative = path.strip_prefix(root).unwrap_or(&path);
            out.push(relative.to_string_lossy().replace('\\', "/"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hash_changes_with_any_file() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("config.json"), "{}").unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        std::fs::write(dir.path().join("sub/w.bin"), [1u8, 2, 3]).unwrap();
        let a = ModelVersion::of_dirs("evaluator", &[dir.path()]).unwrap();
        let b = ModelVersion::of_dirs("evaluator", &[dir.path()]).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.sha256.len(), 64);
        std::fs::write(dir.path().join("sub/w.bin"), [1u8, 2, 4]).unwrap();
        let c = ModelVersion::of_dirs("evaluator", &[dir.path()]).unwrap();
        assert_ne!(a.sha256, c.sha256);
    }

    #[test]
    fn file_hashes_name_each_file_relative_to_the_base() {
        let base = tempfile::tempdir().unwrap();
        let dir = base.path().join("evaluator");
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        std::fs::write(dir.join("config.json"), "{}").unwrap();
        std::fs::write(dir.join("sub/w.bin"), [1u8, 2, 3]).unwrap();
        let files = file_hashes(base.path(), &[&dir]).unwrap();
        let names: Vec<&str> = files.iter().map(|f| f.path.as_str()).collect();
        assert_eq!(names, ["evaluator/config.json", "evaluator/sub/w.bin"]);
        assert_eq!(files[1].bytes, 3);
        // sha256 of the bytes 01 02 03.
        assert_eq!(
            files[1].sha256,
            "039058c6f2c0cb492c533b0a4d14ef77cc0f78abccced5287d84a1a2011cfb81"
        );
    }
}
