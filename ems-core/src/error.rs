//! Errors of ems-core: parameter validation names the offending field.

use thiserror::Error;

/// A parameter set was rejected. `field` is the dotted path of the field
/// (e.g. `vehicle.mass_kg`) so a user editing a TOML file knows what to fix.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ParamError {
    /// The value is NaN or infinite.
    #[error("{field}: must be a finite number, got {value}")]
    NotFinite {
        /// Dotted field path.
        field: &'static str,
        /// Offending value.
        value: f64,
    },
    /// The value is outside its physical range.
    #[error("{field}: {value} is outside {min}..={max}")]
    OutOfRange {
        /// Dotted field path.
        field: &'static str,
        /// Offending value.
        value: f64,
        /// Smallest accepted value.
        min: f64,
        /// Largest accepted value.
        max: f64,
    },
    /// Two fields contradict each other.
    #[error("{field}: {reason}")]
    Inconsistent {
        /// Dotted field path.
        field: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// A parameter file could not be parsed (missing field, wrong type).
    #[cfg(feature = "std")]
    #[error("parameter file: {0}")]
    Parse(std::string::String),
}

/// Check that `value` is finite and inside `[min, max]`.
pub fn check_range(field: &'static str, value: f64, min: f64, max: f64) -> Result<(), ParamError> {
    if !value.is_finite() {
        return Err(ParamError::NotFinite { field, value });
    }
    if value < min || value > max {
        return Err(ParamError::OutOfRange {
            field,
            value,
            min,
            max,
        });
    }
    Ok(())
}
