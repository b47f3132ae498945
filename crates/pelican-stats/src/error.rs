//! The crate's single error type.
//!
//! Every variant names the offending argument and the limit it broke, so a caller (the server's
//! request validation, the CLI) can surface the message unchanged. Undefined *results* (a
//! constant input, one class only) are never errors: they are `None` in the result types.

use std::fmt;

/// Where inside an argument a bad value sits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Position {
    /// The argument is a scalar parameter (nothing is appended to its name).
    Scalar,
    /// `argument[index]` of a flat slice.
    Element(usize),
    /// `argument[row][column]` of a policies x conditions matrix or an image.
    Cell {
        /// Row (policy) index.
        row: usize,
        /// Column (condition) index.
        column: usize,
    },
}

impl fmt::Display for Position {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Position::Scalar => Ok(()),
            Position::Element(index) => write!(f, "[{index}]"),
            Position::Cell { row, column } => write!(f, "[{row}][{column}]"),
        }
    }
}

/// Invalid input to a statistic. Messages name the argument, the position and the limit.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsError {
    /// Two arguments that must be paired element by element have different lengths.
    #[error(
        "`{argument}` has {actual} entries but `{other}` has {expected}; they must have the same length"
    )]
    LengthMismatch {
        /// The argument whose length is reported as wrong.
        argument: &'static str,
        /// Its length.
        actual: usize,
        /// The argument it must match.
        other: &'static str,
        /// The length it must have.
        expected: usize,
    },
    /// An argument has fewer entries than the statistic needs (e.g. fewer than 2 policies).
    #[error("`{argument}` has {actual} entries; at least {minimum} are required")]
    TooFewValues {
        /// The argument.
        argument: &'static str,
        /// Its length.
        actual: usize,
        /// The smallest length accepted.
        minimum: usize,
    },
    /// One row of a matrix argument differs in length from the first row.
    #[error(
        "`{argument}` row {row} has {actual} entries but row 0 has {expected}; every row must have the same length"
    )]
    RaggedRow {
        /// The matrix argument.
        argument: &'static str,
        /// The offending row.
        row: usize,
        /// Its length.
        actual: usize,
        /// The length of row 0.
        expected: usize,
    },
    /// A value is NaN or infinite.
    #[error("`{argument}{position}` = {value} is not a finite number")]
    NonFinite {
        /// The argument.
        argument: &'static str,
        /// Where the value sits.
        position: Position,
        /// The value.
        value: f64,
    },
    /// A finite value lies outside the range the statistic requires (e.g. a rate outside [0, 1]).
    #[error("`{argument}{position}` = {value} is outside the allowed range [{min}, {max}]")]
    OutOfRange {
        /// The argument.
        argument: &'static str,
        /// Where the value sits.
        position: Position,
        /// The value.
        value: f64,
        /// Smallest accepted value.
        min: f64,
        /// Largest accepted value.
        max: f64,
    },
    /// A scalar parameter is outside its open interval (e.g. a confidence level not in (0, 1)).
    #[error("`{argument}` = {value} must lie strictly between {lower} and {upper}")]
    OutsideOpenInterval {
        /// The parameter.
        argument: &'static str,
        /// Its value.
        value: f64,
        /// Exclusive lower limit.
        lower: f64,
        /// Exclusive upper limit.
        upper: f64,
    },
    /// A count exceeds the total it is part of (successes > trials).
    #[error("`{argument}` = {value} exceeds `{limit_name}` = {limit}")]
    CountExceedsTotal {
        /// The count.
        argument: &'static str,
        /// Its value.
        value: u64,
        /// The total it may not exceed.
        limit_name: &'static str,
        /// The total.
        limit: u64,
    },
    /// A count parameter is below its minimum (e.g. zero bootstrap resamples).
    #[error("`{argument}` = {value} is below the minimum {minimum}")]
    CountBelowMinimum {
        /// The parameter.
        argument: &'static str,
        /// Its value.
        value: usize,
        /// The smallest accepted value.
        minimum: usize,
    },
    /// An index stored in a record points past the end of the list it indexes.
    #[error("`{argument}[{index}].{field}` = {value} is out of range; it must be below {limit}")]
    IndexOutOfRange {
        /// The list of records.
        argument: &'static str,
        /// Which record holds the index.
        index: usize,
        /// The index field of the record.
        field: &'static str,
        /// The stored index.
        value: usize,
        /// The exclusive upper limit (length of the indexed list).
        limit: usize,
    },
    /// A list inside a record (or row 0 of a matrix) is empty where at least one entry is
    /// needed.
    #[error("`{argument}[{index}]{field}` is empty; at least 1 entry is required")]
    EmptyEntry {
        /// The list of records or rows.
        argument: &'static str,
        /// Which record or row.
        index: usize,
        /// `.name` of the empty field, or "" when the row itself is empty.
        field: &'static str,
    },
    /// Two images that are compared pixel by pixel have different shapes.
    #[error(
        "`{argument}` is {actual:?} (width, height, channels) but `{other}` is {expected:?}; they must match"
    )]
    ShapeMismatch {
        /// The image reported as wrong.
        argument: &'static str,
        /// Its (width, height, channels).
        actual: [usize; 3],
        /// The image it must match.
        other: &'static str,
        /// The shape it must have.
        expected: [usize; 3],
    },
}
