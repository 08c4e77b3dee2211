//! The core's error type: small, `Copy`, and mapped once into Python exceptions by the bindings.

use std::fmt;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoreError {
    /// Two arrays that must agree in a dimension do not.
    ShapeMismatch { what: &'static str, expected: usize, got: usize },
    /// A parameter is outside its domain (negative variance, NaN, ...).
    InvalidParameter { what: &'static str },
}

impl fmt::Display for CoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ShapeMismatch { what, expected, got } => {
                write!(f, "{what}: expected {expected}, got {got}")
            }
            Self::InvalidParameter { what } => write!(f, "invalid parameter: {what}"),
        }
    }
}

impl std::error::Error for CoreError {}
