//! bike-agent: the software on the bike around the EMS.
//!
//! - [`hal`]: the traits the controller runtime talks to (sensors, motor
//!   driver) and a simulated bike backed by the ems-core plant and rider;
//! - [`runtime`]: runs a motor controller at its control rate over a bike;
//! - [`outbox`]: the durable, fsynced outbox that keeps lock reports until
//!   the server acknowledges them, across crashes and outages;
//! - [`backoff`]: exponential backoff with full jitter for retries.

pub mod backoff;
pub mod hal;
pub mod outbox;
pub mod runtime;
