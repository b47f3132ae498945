//! Number formatting shared by every producer, so the same quantity reads the same in every
//! table. Undefined values print as an em dash, never as 0.

use crate::document::Interval;

/// What an undefined value prints as.
pub const UNDEFINED: &str = "—";

/// A success rate in [0, 1] with three decimals: `0.700`.
pub fn rate(value: f64) -> String {
    format!("{value:.3}")
}

/// An optional value with three decimals.
pub fn opt3(value: Option<f64>) -> String {
    value.map_or_else(|| UNDEFINED.to_string(), rate)
}

/// An interval as `[0.481, 0.855]`.
pub fn interval(value: Option<Interval>) -> String {
    value.map_or_else(
        || UNDEFINED.to_string(),
        |i| format!("[{:.3}, {:.3}]", i.lower, i.upper),
    )
}

/// A p-value: four decimals, or `< 0.0001` for smaller ones.
pub fn p_value(value: f64) -> String {
    if value < 1e-4 {
        "< 0.0001".to_string()
    } else {
        format!("{value:.4}")
    }
}

/// Percentage points with one decimal: `2.9`.
pub fn pp(value: f64) -> String {
    format!("{value:.1}")
}

/// A count out of a total: `14/20`.
pub fn count(done: u64, total: u64) -> String {
    format!("{done}/{total}")
}

/// Unix seconds as an ISO 8601 UTC timestamp, `2026-12-15T02:58:59Z` (civil-from-days of
/// Howard Hinnant's date algorithms, so no calendar crate is needed).
pub fn utc_timestamp(unix_seconds: i64) -> String {
    let days = unix_seconds.div_euclid(86_400);
    let secs = unix_seconds.rem_euclid(86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        secs / 3600,
        (secs / 60) % 60,
        secs % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_numbers_and_undefined_values() {
        assert_eq!(rate(0.7), "0.700");
        assert_eq!(opt3(None), UNDEFINED);
        assert_eq!(
            interval(Some(Interval::new(0.4812, 0.8551))),
            "[0.481, 0.855]"
        );
        assert_eq!(p_value(0.01834), "0.0183");
        assert_eq!(p_value(1e-7), "< 0.0001");
        assert_eq!(pp(2.94), "2.9");
    }

    #[test]
    fn utc_timestamps_match_known_dates() {
        assert_eq!(utc_timestamp(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_timestamp(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(utc_timestamp(1_781_492_339), "2026-06-15T02:58:59Z");
    }
}
