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
}
