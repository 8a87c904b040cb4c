//! The charge-sustaining EMS of the shared bike (CS paper, Section IV).
//!
//! - [`profile`]: the rider energy profile ψ (Eq. 15) and its EMA update (Eq. 17).

pub mod profile;
