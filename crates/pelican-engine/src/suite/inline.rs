//! Suites sent inline by a client (`suite_toml` in StartEvaluation) may name dataset folders
//! only under the server's suite root (`pelican serve --suite-root`, default: the data dir), so
//! a client can neither make the server read anything else on its disk nor learn whether a
//! path outside the root exists (issue #19, item 3: before this, an existing and a missing
//! absolute path got different errors).
//!
//! The rule, in the order it is applied:
//! 1. Lexically, before any filesystem access: every `episodes` entry (and a `lerobot` table's
//!    `dir` and `mapping`) must be a relative path
//!    with no `..` component (absolute and, on Windows, prefixed paths are refused).
//! 2. Then on disk: the deepest existing part of `ROOT/entry`, with every symlink in it
//!    resolved, must still lie inside the canonical root. A symlink under the root that points
//!    out of it is refused, and so is one that cannot be resolved (where it points is unknown).
//!
//! Every refusal is the one message [`OUTSIDE_ROOT`] under the entry's key
//! (`policies[1].episodes[0]`), without the path and whatever exists on disk, so the answer
//! says nothing about paths outside the root. A path inside the root that does not exist
//! passes here and is reported missing by the dataset loader: the root is what the operator
//! chose to expose.
//!
//! Suites read from files (a suite name on the server, `pelican eval --suite FILE`) are the
//! operator's own and keep resolving relative to the file, absolute paths included.

use std::path::Component;

use super::*;

/// The one refusal of a dataset path in an inline suite (see the module documentation).
pub const OUTSIDE_ROOT: &str = "must be a path relative to the server's suite root \
     (`pelican serve --suite-root`) that stays inside it: absolute paths, `..` components and \
     symlinks out of the root are refused";

/// How a suite's dataset paths may be written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum PathRule {
    /// A suite the operator wrote: relative paths resolve against its folder, absolute ones
    /// are taken as written.
    AsWritten,
    /// A suite from a client: relative, `..`-free paths only, resolved under the root.
    UnderRoot,
}

/// Step 1 of the rule: `path` is relative and has no `..`; no filesystem access.
pub(super) fn check_relative(field: &FieldPath, path: &Path) -> Result<(), ValidationError> {
    let clean = path
        .components()
        .all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
    if clean {
        Ok(())
    } else {
        Err(field.error(OUTSIDE_ROOT))
    }
}

impl ValidSuite {
    /// Parses a suite a client sent: every check of [`ValidSuite::parse`], with dataset paths
    /// resolved under `root` and held to the rule of this module.
    pub fn parse_inline(text: &str, root: &Path) -> Result<Self, ValidationError> {
        let suite = Self::parse_with(text, root, PathRule::UnderRoot)?;
        // A root that does not exist (yet: the data dir is created by the first run) holds
        // nothing, so nothing under it can escape; the dataset loader reports the paths missing.
        let Ok(canonical_root) = std::fs::canonicalize(root) else {
            return Ok(suite);
        };
        for (i, policy) in suite.policies().iter().enumerate() {
            for (j, dataset) in policy.datasets.iter().enumerate() {
                let entry = FieldPath::root("policies")
                    .index(i)
                    .field(dataset.key())
                    .index(j);
                let paths = match dataset {
                    PolicyDataset::Episodes(dir) => vec![(entry, dir)],
                    PolicyDataset::LeRobot { dir, mapping, .. } => {
                        vec![(entry.field("dir"), dir), (entry.field("mapping"), mapping)]
                    }
                };
                for (field, path) in paths {
                    let inside = path
                        .strip_prefix(root)
                        .is_ok_and(|relative| stays_inside(root, &canonical_root, relative));
                    if !inside {
                        return Err(field.error(OUTSIDE_ROOT));
                    }
                }
            }
        }
        Ok(suite)
    }
}

/// Step 2 of the rule: whether `root/relative` (`relative` lexically clean) stays inside
/// `canonical_root` once its symlinks are resolved. Only the deepest existing part is
/// resolved: the parts after it do not exist, so they cannot be links.
fn stays_inside(root: &Path, canonical_root: &Path, relative: &Path) -> bool {
    let mut deepest = None;
    let mut prefix = root.to_path_buf();
    for part in relative.components() {
        prefix.push(part);
        // Does not follow the last component, so a dangling link still counts as existing.
        if std::fs::symlink_metadata(&prefix).is_err() {
            break;
        }
        deepest = Some(prefix.clone());
    }
    let Some(deepest) = deepest else {
        return true;
    };
    match std::fs::canonicalize(&deepest) {
        Ok(real) => real.starts_with(canonical_root),
        // It exists but cannot be resolved (a dangling or looping link): where it points is
        // unknown, so it is refused like a link out of the root.
        Err(_) => false,
    }
}

#[cfg(test)]
#[path = "inline_tests.rs"]
mod tests;
