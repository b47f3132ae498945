//! Rejected input. Every message names the field path as the API spells it
//! (`policies[2].estimated_success_rate`) and the limit, so a caller can fix the request
//! without reading server code.

use std::fmt;

/// A request field that broke a documented limit.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{field}`: {reason}")]
pub struct ValidationError {
    /// Field path, e.g. `policies[2].estimated_success_rate`.
    pub field: String,
    /// What is wrong, with the limit and the offending value.
    pub reason: String,
}

impl ValidationError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Builds field paths like `policies[3].estimated_outcomes[7]`.
#[derive(Debug, Clone)]
pub struct FieldPath(String);

impl FieldPath {
    pub fn root(name: &str) -> Self {
        Self(name.to_string())
    }

    pub fn index(&self, i: usize) -> Self {
        Self(format!("{}[{i}]", self.0))
    }

    pub fn field(&self, name: &str) -> Self {
        Self(format!("{}.{name}", self.0))
    }

    pub fn error(&self, reason: impl Into<String>) -> ValidationError {
        ValidationError::new(self.0.clone(), reason)
    }
}

impl fmt::Display for FieldPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Checks that `value` is finite and inside the closed interval [lo, hi].
pub fn check_in_range(
    path: &FieldPath,
    value: f64,
    lo: f64,
    hi: f64,
) -> Result<f64, ValidationError> {
    if !value.is_finite() {
        return Err(path.error(format!(
            "must be a finite number in [{lo}, {hi}], got {value}"
        )));
    }
    if value < lo || value > hi {
        return Err(path.error(format!("must be within [{lo}, {hi}], got {value}")));
    }
    Ok(value)
}

/// Checks a count against an inclusive range.
pub fn check_count(
    path: &FieldPath,
    count: usize,
    min: usize,
    max: usize,
) -> Result<(), ValidationError> {
    if count < min {
        return Err(path.error(format!("needs at least {min} entries, got {count}")));
    }
    if count > max {
        return Err(path.error(format!("allows at most {max} entries, got {count}")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_and_messages_name_field_and_limit() {
        let p = FieldPath::root("policies")
            .index(2)
            .field("estimated_success_rate");
        let err = check_in_range(&p, 1.5, 0.0, 1.0).unwrap_err();
        assert_eq!(
            err.to_string(),
            "`policies[2].estimated_success_rate`: must be within [0, 1], got 1.5"
        );
        let err = check_in_range(&p, f64::NAN, 0.0, 1.0).unwrap_err();
        assert!(err.to_string().contains("finite"), "{err}");
        let err = check_count(&FieldPath::root("policies"), 1, 2, 1024).unwrap_err();
        assert_eq!(
            err.to_string(),
            "`policies`: needs at least 2 entries, got 1"
        );
    }
}
