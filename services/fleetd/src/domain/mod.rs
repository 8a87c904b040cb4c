//! Pure rules of the fleet: no I/O, no clock, no database. Everything here is
//! unit-tested without a server.
//!
//! - [`rental`]: the rental state machine and the validated inputs of the lifecycle;
//! - [`setpoint`]: the only place that calls ems-core to build a ride's set-point;
//! - [`fleet`]: fleet statistics from bike-reported ride times, summary figures;
//! - [`nearby`]: distance and the "fleet need" ranking of free bikes;
//! - [`check`]: small validation helpers shared by the inputs.

pub mod check;
pub mod fleet;
pub mod nearby;
pub mod rental;
pub mod setpoint;

/// An input was well-formed JSON but its values are not acceptable (→ 422).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct Invalid {
    /// Dotted path of the offending field.
    pub field: String,
    /// What is wrong, for a human.
    pub reason: String,
}

impl Invalid {
    /// Build one.
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl From<ems_core::ParamError> for Invalid {
    fn from(e: ems_core::ParamError) -> Self {
        let field = match &e {
            ems_core::ParamError::NotFinite { field, .. }
            | ems_core::ParamError::OutOfRange { field, .. }
            | ems_core::ParamError::Inconsistent { field, .. } => (*field).to_owned(),
            _ => "params".to_owned(),
        };
        Self {
            field,
            reason: e.to_string(),
        }
    }
}
