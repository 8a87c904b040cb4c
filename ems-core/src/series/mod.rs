//! The series-hybrid (chainless) e-bike energy management of the series paper
//! (Guanetti, Formentin, Corno, Savaresi, "Optimal energy management in series
//! hybrid electric bicycles").
//!
//! One file per piece:
//! - [`params`]: Table 1 ([`SeriesParams`]), battery circuit, Eq. (4), traction
//!   motor Eq. (3), wheel power Eqs. (1)–(2), the admissible split;
//! - [`heart`]: the heart-rate model Eqs. (7)–(8), exact ZOH;
//! - [`cost`]: the running costs Eqs. (5)–(6) and the κ fit;
//! - [`policy`]: sensors, flags and commands shared by the per-step policies;
//! - [`baseline`]: π_b (Section 4);
//! - [`hamiltonian`]: π_2 (Section 5.1) and the fit of Eq. (10);
//! - [`causal`]: π_s (Sections 5.2–5.3), π_2 with the adapted co-state p̂₁;
//! - `optimal` (alloc): π_1 (direct method, adjoint gradient) and π_2 with the best p̂₁;
//! - `reference` (alloc): the route-based SoC reference of Section 5.3, Eq. (16);
//! - `sim` (alloc): closed-loop simulation and the indices Eqs. (17)–(19),
//!   each ride charged with its heart-rate tail after T;
//! - `track` (alloc): synthetic tracks T1–T4 (Table 2) and P_m along them;
//! - [`setpoint`]: [`setpoint::SeriesSetpoint`], the wire type the server
//!   computes at reservation (`compute_series_setpoint`, alloc) and the bike
//!   receives at unlock;
//! - [`system`]: [`system::SeriesEms`], π_s on the bike, built from a set-point;
//! - [`ride`]: [`ride::SeriesRide`], a ride of the series bike step by step
//!   along a generated trip (speed regulator, Eqs. (1)–(4), cyclist, heart
//!   rate), the simulated bike the agent runs its EMS on.

pub mod baseline;
pub mod causal;
pub mod cost;
pub mod hamiltonian;
pub mod heart;
#[cfg(feature = "alloc")]
pub mod optimal;
pub mod params;
pub mod policy;
#[cfg(feature = "alloc")]
pub mod reference;
pub mod ride;
pub mod setpoint;
#[cfg(feature = "alloc")]
pub mod sim;
pub mod system;
#[cfg(feature = "alloc")]
pub mod track;

pub use params::SeriesParams;
