//! Run ids: the check of an id a caller sends and the making of new ones.

use std::sync::atomic::{AtomicU64, Ordering};

use sha2::{Digest, Sha256};

use crate::error::EngineError;
use crate::validation::FieldPath;

/// Longest run id, in bytes.
pub const MAX_RUN_ID_BYTES: usize = 64;

/// Checks a run id from a caller: 1..=64 bytes of `[A-Za-z0-9_-]`.
pub fn check_run_id(field: &str, id: &str) -> Result<(), EngineError> {
    let path = FieldPath::root(field);
    if id.is_empty() {
        return Err(path.error("is required").into());
    }
    if id.len() > MAX_RUN_ID_BYTES
        || !id
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        return Err(path
            .error(format!(
                "must be 1..={MAX_RUN_ID_BYTES} bytes of letters, digits, `_` and `-`, got `{id}`"
            ))
            .into());
    }
    Ok(())
}

/// A new run id: `rYYYYMMDD-HHMMSS-xxxxxxxx` (UTC time, then 32 bits of a hash of the time in
/// nanoseconds, the process id and a counter), sortable by creation time.
pub fn new_run_id() -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let mut hasher = Sha256::new();
    hasher.update(now.as_nanos().to_le_bytes());
    hasher.update(std::process::id().to_le_bytes());
    hasher.update(COUNTER.fetch_add(1, Ordering::Relaxed).to_le_bytes());
    let tag = hex::encode(&hasher.finalize()[..4]);
    let stamp = pelican_report::format::utc_timestamp(now.as_secs() as i64);
    // 2026-12-15T02:58:59Z -> 20261215-025859
    let compact: String = stamp
        .chars()
        .filter(char::is_ascii_digit)
        .enumerate()
        .flat_map(|(i, c)| (i == 8).then_some('-').into_iter().chain([c]))
        .collect();
    format!("r{compact}-{tag}")
}
