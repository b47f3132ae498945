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
    /// A pairwise judgement compares an item with itself.
    #[error("`{argument}[{index}]` compares item {item} with itself")]
    SelfComparison {
        /// The list of judgements.
        argument: &'static str,
        /// Which judgement.
        index: usize,
        /// The item named on both sides.
        item: usize,
    },
    /// A tie was passed to a model without ties (plain Bradley-Terry).
    #[error(
        "`{argument}[{index}]` is a tie, which plain Bradley-Terry cannot use; fit Davidson's tie model instead"
    )]
    UnexpectedTie {
        /// The list of judgements.
        argument: &'static str,
        /// Which judgement.
        index: usize,
    },
    /// The maximum-likelihood estimate of a pairwise-comparison model does not exist (the
    /// likelihood keeps growing as some parameter runs to infinity) or is not unique.
    #[error("`{argument}`: no maximum-likelihood estimate exists: {reason}")]
    NoMaximumLikelihood {
        /// The list of judgements.
        argument: &'static str,
        /// Which structure of the data rules the estimate out.
        reason: PairwiseDegeneracy,
    },
    /// An iterative fit stopped at its iteration limit before converging.
    #[error("`{argument}`: the fit did not converge in {iterations} iterations")]
    NotConverged {
        /// The data argument.
        argument: &'static str,
        /// The iteration limit reached.
        iterations: usize,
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

/// Why a pairwise-comparison model (Bradley-Terry, Davidson) has no maximum-likelihood
/// estimate (docs/ARCHITECTURE.md, "Reward, GRPO and Bradley-Terry").
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PairwiseDegeneracy {
    /// Some items are never compared, directly or through others, with item 0: their strengths
    /// relative to item 0 are not determined. `items` lists them.
    Disconnected {
        /// The items outside item 0's comparison component.
        items: Vec<usize>,
    },
    /// `items` never lose to an item outside the set, so the likelihood grows without bound as
    /// their strengths rise above the others' (Zermelo / Ford's condition; in Davidson's model
    /// their ties with the others can also be absorbed by a growing tie parameter).
    Unbeaten {
        /// The unbeaten set.
        items: Vec<usize>,
    },
    /// Davidson's model without a single tie: the tie parameter's estimate is 0 (a boundary).
    NoTies,
    /// Davidson's model with ties only: the tie parameter's estimate is infinite.
    NoDecisiveOutcome,
}

impl fmt::Display for PairwiseDegeneracy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PairwiseDegeneracy::Disconnected { items } => write!(
                f,
                "items {items:?} are never compared, directly or through other items, with item 0"
            ),
            PairwiseDegeneracy::Unbeaten { items } => write!(
                f,
                "items {items:?} never lose to an item outside that set, so their strengths would be infinite"
            ),
            PairwiseDegeneracy::NoTies => write!(
                f,
                "there is no tie, so Davidson's tie parameter would be 0; fit plain Bradley-Terry"
            ),
            PairwiseDegeneracy::NoDecisiveOutcome => {
                write!(
                    f,
                    "every judgement is a tie, so Davidson's tie parameter would be infinite"
                )
            }
        }
    }
}
