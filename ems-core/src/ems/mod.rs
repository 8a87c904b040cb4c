//! The charge-sustaining EMS of the shared bike (CS paper, Section IV).
//!
//! One file per control layer:
//! - [`assist`]: manoeuvre classifier, nominal curves, u1..u4 scaling, EPAC rules (IV-A);
//! - [`power_loop`]: control-oriented model (Eqs. 12–14), Algorithm 1, daisy-chain
//!   regulators (Eq. 16) (IV-B);
//! - [`soc_loop`]: SoC reference tracking, integral + feed-forward (IV-C);
//! - [`profile`]: the rider energy profile ψ (Eq. 15), ψ_j from a ride, EMA update (Eq. 17);
//! - [`setpoint`]: the ride set-point computed by fleetd and sent at unlock;
//! - [`system`]: [`Ems`], the three layers wired together, a [`crate::controller::MotorController`].
//!
//! The bike agent calls [`Ems::from_setpoint`] at unlock, [`Ems::step`](crate::controller::MotorController::step)
//! every control period and [`Ems::finish`] at lock; fleetd calls
//! [`setpoint::compute_setpoint`] at reservation and [`profile::Profile::ema_update`] at lock.

pub mod assist;
pub mod power_loop;
pub mod profile;
pub mod setpoint;
pub mod soc_loop;
pub mod system;

pub use setpoint::{PlannedRoute, RideSetpoint, SetpointInput, compute_setpoint};
pub use system::{Ems, EmsStatus, EmsSummary};
