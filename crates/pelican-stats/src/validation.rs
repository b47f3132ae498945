//! Input checks shared by every statistic: lengths, finiteness, unit-interval rates.
//!
//! They run before any arithmetic so that a bad value is reported by argument and position
//! instead of silently turning into NaN further down.

use crate::error::{Position, StatsError};

/// Fails unless `actual` has the same length as `expected`.
pub(crate) fn same_length(
    argument: &'static str,
    actual: usize,
    other: &'static str,
    expected: usize,
) -> Result<(), StatsError> {
    if actual == expected {
        Ok(())
    } else {
        Err(StatsError::LengthMismatch {
            argument,
            actual,
            other,
            expected,
        })
    }
}

/// Fails unless `len >= minimum`.
pub(crate) fn at_least(
    argument: &'static str,
    len: usize,
    minimum: usize,
) -> Result<(), StatsError> {
    if len >= minimum {
        Ok(())
    } else {
        Err(StatsError::TooFewValues {
            argument,
            actual: len,
            minimum,
        })
    }
}

/// Fails on the first NaN or infinite value.
pub(crate) fn finite(argument: &'static str, values: &[f64]) -> Result<(), StatsError> {
    for (index, &value) in values.iter().enumerate() {
        finite_at(argument, Position::Element(index), value)?;
    }
    Ok(())
}

/// Fails unless `value` is finite.
pub(crate) fn finite_at(
    argument: &'static str,
    position: Position,
    value: f64,
) -> Result<(), StatsError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(StatsError::NonFinite {
            argument,
            position,
            value,
        })
    }
}

/// Fails on the first value that is not a finite number in [0, 1].
pub(crate) fn unit_interval(argument: &'static str, values: &[f64]) -> Result<(), StatsError> {
    for (index, &value) in values.iter().enumerate() {
        unit_interval_at(argument, Position::Element(index), value)?;
    }
    Ok(())
}

/// Fails unless `value` is a finite number in [0, 1].
pub(crate) fn unit_interval_at(
    argument: &'static str,
    position: Position,
    value: f64,
) -> Result<(), StatsError> {
    finite_at(argument, position, value)?;
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(StatsError::OutOfRange {
            argument,
            position,
            value,
            min: 0.0,
            max: 1.0,
        })
    }
}

/// Fails unless `0 < value < 1` (confidence levels).
pub(crate) fn open_unit(argument: &'static str, value: f64) -> Result<(), StatsError> {
    if value > 0.0 && value < 1.0 {
        Ok(())
    } else {
        Err(StatsError::OutsideOpenInterval {
            argument,
            value,
            lower: 0.0,
            upper: 1.0,
        })
    }
}

/// Checks a pair of paired samples for a correlation: same length, at least 2, all finite.
pub(crate) fn paired_sample(
    x_name: &'static str,
    x: &[f64],
    y_name: &'static str,
    y: &[f64],
) -> Result<(), StatsError> {
    same_length(y_name, y.len(), x_name, x.len())?;
    at_least(x_name, x.len(), 2)?;
    finite(x_name, x)?;
    finite(y_name, y)
}

/// Checks a pair of rate vectors (estimate, reference): same length, at least 2 policies, each
/// value a finite number in [0, 1].
pub(crate) fn paired_rates(estimate: &[f64], reference: &[f64]) -> Result<(), StatsError> {
    same_length("reference", reference.len(), "estimate", estimate.len())?;
    at_least("estimate", estimate.len(), 2)?;
    unit_interval("estimate", estimate)?;
    unit_interval("reference", reference)
}
