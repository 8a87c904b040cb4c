//! bike-agent: the software on the bike around the EMS.
//!
//! - [`hal`]: the traits the controller runtime talks to (sensors, motor
//!   driver) and a simulated bike backed by the ems-core plant and rider;
//! - [`series_bike`]: a simulated series-hybrid (chainless) bike backed by
//!   ems-core's series ride;
//! - [`runtime`]: runs a motor controller (or the series bike's EMS) at its
//!   control rate over a bike;
//! - [`outbox`]: the durable, fsynced outbox that keeps lock reports until
//!   the server acknowledges them, across crashes and outages;
//! - [`backoff`]: exponential backoff with full jitter for retries;
//! - [`client`]: the bike's side of fleetd's REST API;
//! - [`session`]: the protocol steps (flush, ride, queue the lock report),
//!   composed by the standalone agent ([`agent`]) and by fleet-sim;
//! - [`unconfirmed`]: unlocks whose acknowledgement never got an answer,
//!   kept beside the outbox until the server has been asked about them.

pub mod agent;
pub mod backoff;
pub mod client;
pub mod hal;
pub mod outbox;
pub mod runtime;
pub mod series_bike;
pub mod session;
pub mod unconfirmed;
