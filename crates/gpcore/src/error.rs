//! The core's error types: small, `Copy`, and mapped once into Python exceptions by the bindings.

use std::fmt;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CoreError {
    /// Two arrays that must agree in a dimension do not.
    ShapeMismatch { what: &'static str, expected: usize, got: usize },
    /// A parameter is outside its domain (negative variance, NaN, ...).
    InvalidParameter { what: &'static str },
    /// The skeleton description is not a tree rooted at `root`, or an index is out of range.
    InvalidSkeleton { what: &'static str },
    /// A model array of one joint is malformed (wrong size, NaN, non-positive variance).
    InvalidModel { joint: usize, what: &'static str },
    /// A tracking state other than 0 (not tracked), 1 (inferred) or 2 (tracked).
    InvalidState { joint: usize, value: u8 },
    /// A frame time that is NaN or infinite.
    NonFiniteTime { time: f64 },
    /// A frame time not after the previous frame's (a new recording needs `reset`).
    TimeNotIncreasing { previous: f64, time: f64 },
    /// A workspace could not be allocated.
    OutOfMemory { what: &'static str },
}

impl fmt::Display for CoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ShapeMismatch { what, expected, got } => {
                write!(f, "{what}: expected {expected}, got {got}")
            }
            Self::InvalidParameter { what } => write!(f, "invalid parameter: {what}"),
            Self::InvalidSkeleton { what } => write!(f, "invalid skeleton: {what}"),
            Self::InvalidModel { joint, what } => write!(f, "invalid model for joint {joint}: {what}"),
            Self::InvalidState { joint, value } => write!(
                f,
                "joint {joint} has tracking state {value}: states must be 0 (not tracked), \
                 1 (inferred) or 2 (tracked)"
            ),
            Self::NonFiniteTime { time } => write!(f, "time must be finite, got {time}"),
            Self::OutOfMemory { what } => write!(f, "out of memory allocating {what}"),
            Self::TimeNotIncreasing { previous, time } => write!(
                f,
                "time must increase from frame to frame: got {time} after {previous} \
                 (call reset() to start a new recording)"
            ),
        }
    }
}

impl std::error::Error for CoreError {}

/// A [`CoreError`] located in a batch: which sequence (for `run_many`) and which frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunError {
    pub sequence: Option<usize>,
    pub frame: Option<usize>,
    pub error: CoreError,
}

impl RunError {
    pub fn new(error: CoreError) -> Self {
        Self { sequence: None, frame: None, error }
    }

    #[must_use]
    pub fn at_frame(self, frame: usize) -> Self {
        Self { frame: Some(frame), ..self }
    }

    #[must_use]
    pub fn in_sequence(self, sequence: usize) -> Self {
        Self { sequence: Some(sequence), ..self }
    }
}

impl From<CoreError> for RunError {
    fn from(error: CoreError) -> Self {
        Self::new(error)
    }
}

impl fmt::Display for RunError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.sequence, self.frame) {
            (Some(s), Some(t)) => write!(f, "sequence {s}, frame {t}: {}", self.error),
            (Some(s), None) => write!(f, "sequence {s}: {}", self.error),
            (None, Some(t)) => write!(f, "frame {t}: {}", self.error),
            (None, None) => write!(f, "{}", self.error),
        }
    }
}

impl std::error::Error for RunError {}
