//! The server-wide memory budget (docs/ARCHITECTURE.md, "Admission"). Every rollout request's
//! working memory is computed from its shapes before any work starts (candidates x frames x
//! camera pixels at the pipeline's dtypes, see [`crate::world_model::ModelLimits::memory_cost`])
//! and admitted against one budget shared by every caller: a request that can never fit is
//! refused as invalid, naming the fields and the budget; one that does not fit now is refused
//! as overloaded with a retry hint. The permit is held until the request's last frame is gone,
//! so the budget bounds what concurrent calls hold together, not one call at a time.

use std::sync::Arc;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use crate::error::EngineError;
use crate::validation::FieldPath;

/// Accounting unit: a semaphore permit is one KiB.
const UNIT: u64 = 1024;
/// Share of the machine's memory a server budgets for requests by default (the models, the
/// runtime and the page cache keep the rest).
const DEFAULT_SHARE: f64 = 0.25;
/// Floor of the default budget, and its value where the machine's memory cannot be read.
const DEFAULT_FLOOR: u64 = 512 << 20;
/// Retry hint when the budget is full for now.
const RETRY_AFTER_MS: u64 = 500;

/// What one request will hold, computed from its shapes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MemoryCost {
    pub bytes: u64,
    /// The request's fields the cost comes from, as a user names them.
    pub fields: &'static str,
    /// The shapes behind the figure, for the error message.
    pub shapes: String,
}

/// A shared memory budget. Cheap to clone; clones share the budget.
#[derive(Debug, Clone)]
pub struct MemoryBudget {
    units: Arc<Semaphore>,
    bytes: u64,
}

/// Memory admitted for one request; released when dropped.
#[derive(Debug)]
pub struct MemoryPermit {
    _permit: OwnedSemaphorePermit,
    budget: MemoryBudget,
}

impl Drop for MemoryPermit {
    fn drop(&mut self) {
        self.budget.publish_in_use();
    }
}

impl MemoryBudget {
    /// A budget of `bytes` (rounded down to whole KiB, at least one KiB, at most 4 TiB).
    pub fn new(bytes: u64) -> Self {
        // A request acquires at most u32::MAX units at once, so the budget is capped there
        // (4 TiB), and no cost is ever truncated on the way in.
        let units = (bytes / UNIT).clamp(1, u64::from(u32::MAX));
        metrics::gauge!("pelican_memory_budget_bytes").set((units * UNIT) as f64);
        Self {
            units: Arc::new(Semaphore::new(units as usize)),
            bytes: units * UNIT,
        }
    }

    /// The default budget: a quarter of this machine's memory (`/proc/meminfo`), at least
    /// 512 MiB.
    pub fn for_this_machine() -> Self {
        Self::new(default_budget_bytes())
    }

    /// The budget in bytes.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Bytes admitted now.
    pub fn in_use(&self) -> u64 {
        let total = self.bytes / UNIT;
        (total - self.units.available_permits() as u64) * UNIT
    }

    fn publish_in_use(&self) {
        metrics::gauge!("pelican_memory_in_use_bytes").set(self.in_use() as f64);
    }

    /// Admits `cost` now, or refuses it: invalid when it exceeds the whole budget (it could
    /// never run), overloaded when the budget is taken by calls in flight.
    pub fn admit(&self, cost: &MemoryCost) -> Result<MemoryPermit, EngineError> {
        let units = cost.bytes.div_ceil(UNIT).max(1);
        if units * UNIT > self.bytes {
            return Err(FieldPath::root(cost.fields)
                .error(format!(
                    "{} need about {} of working memory, more than this server's memory \
                     budget of {} (`pelican serve --memory-budget`); send fewer candidates or \
                     rows, or a smaller camera",
                    cost.shapes,
                    human(cost.bytes),
                    human(self.bytes)
                ))
                .into());
        }
        let permit = self
            .units
            .clone()
            .try_acquire_many_owned(u32::try_from(units).unwrap_or(u32::MAX))
            .map_err(|_| EngineError::MemoryExhausted {
                needed: human(cost.bytes),
                in_use: human(self.in_use()),
                budget: human(self.bytes),
                retry_after_ms: RETRY_AFTER_MS,
            })?;
        let permit = MemoryPermit {
            _permit: permit,
            budget: self.clone(),
        };
        self.publish_in_use();
        Ok(permit)
    }
}

/// A quarter of `MemTotal` from `/proc/meminfo`, at least [`DEFAULT_FLOOR`].
pub fn default_budget_bytes() -> u64 {
    let total = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find_map(|l| l.strip_prefix("MemTotal:"))
                .and_then(|rest| {
                    rest.trim()
                        .trim_end_matches("kB")
                        .trim()
                        .parse::<u64>()
                        .ok()
                })
        })
        .map(|kib| kib * 1024);
    total
        .map(|t| (t as f64 * DEFAULT_SHARE) as u64)
        .unwrap_or(DEFAULT_FLOOR)
        .max(DEFAULT_FLOOR)
}

/// Parses a size such as `6GiB`, `512 MiB`, `2G` or `1048576` (bytes); `k`/`M`/`G`/`T` with or
/// without `i`/`B` are powers of 1024.
pub fn parse_size(text: &str) -> Result<u64, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let value: f64 = number
        .parse()
        .map_err(|_| format!("`{text}` is not a size (e.g. 6GiB, 512MiB, 1048576)"))?;
    let scale: u64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1,
        "k" | "kb" | "kib" => 1 << 10,
        "m" | "mb" | "mib" => 1 << 20,
        "g" | "gb" | "gib" => 1 << 30,
        "t" | "tb" | "tib" => 1 << 40,
        other => return Err(format!("unknown size unit `{other}` in `{text}`")),
    };
    let bytes = value * scale as f64;
    if !(bytes.is_finite() && bytes >= UNIT as f64) {
        return Err(format!("`{text}` must be at least 1 KiB"));
    }
    Ok(bytes as u64)
}

/// `1536 MiB` style, two significant decimals above 1 GiB.
pub fn human(bytes: u64) -> String {
    const GIB: f64 = (1u64 << 30) as f64;
    const MIB: f64 = (1u64 << 20) as f64;
    let b = bytes as f64;
    if b >= GIB {
        format!("{:.2} GiB", b / GIB)
    } else if b >= MIB {
        format!("{:.1} MiB", b / MIB)
    } else {
        format!("{:.1} KiB", b / 1024.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cost(bytes: u64) -> MemoryCost {
        MemoryCost {
            bytes,
            fields: "candidates",
            shapes: "2 candidates x 17 frames of 64x64".into(),
        }
    }

    #[test]
    fn what_never_fits_is_invalid_and_what_does_not_fit_now_is_overloaded() {
        let budget = MemoryBudget::new(10 << 20);
        let err = budget.admit(&cost(11 << 20)).unwrap_err();
        let EngineError::Invalid(e) = &err else {
            panic!("expected Invalid, got {err:?}")
        };
        let text = e.to_string();
        assert!(text.starts_with("`candidates`"), "{text}");
        assert!(
            text.contains("11.0 MiB") && text.contains("10.0 MiB"),
            "{text}"
        );
        assert!(text.contains("--memory-budget"), "{text}");

        let held = budget.admit(&cost(6 << 20)).unwrap();
        assert_eq!(budget.in_use(), 6 << 20);
        let err = budget.admit(&cost(5 << 20)).unwrap_err();
        assert!(
            matches!(err, EngineError::MemoryExhausted { .. }),
            "{err:?}"
        );
        assert!(err.to_string().contains("6.0 MiB in use"), "{err}");
        // Exactly the rest fits; releasing gives it back.
        let rest = budget.admit(&cost(4 << 20)).unwrap();
        drop((held, rest));
        assert_eq!(budget.in_use(), 0);
        budget.admit(&cost(10 << 20)).unwrap();
    }

    #[test]
    fn sizes_parse_with_binary_units_and_bad_ones_are_named() {
        assert_eq!(parse_size("6GiB").unwrap(), 6 << 30);
        assert_eq!(parse_size("512 MiB").unwrap(), 512 << 20);
        assert_eq!(parse_size("2g").unwrap(), 2 << 30);
        assert_eq!(parse_size("1.5G").unwrap(), 3 << 29);
        assert_eq!(parse_size("1048576").unwrap(), 1 << 20);
        assert!(parse_size("12 parsecs").unwrap_err().contains("parsecs"));
        assert!(parse_size("lots").unwrap_err().contains("not a size"));
        assert!(parse_size("100").unwrap_err().contains("at least 1 KiB"));
    }

    #[test]
    fn the_default_fits_the_machine() {
        let d = default_budget_bytes();
        assert!(d >= DEFAULT_FLOOR);
        if let Ok(text) = std::fs::read_to_string("/proc/meminfo") {
            assert!(text.contains("MemTotal"));
            assert!(d < 1 << 50, "{d}");
        }
    }
}
