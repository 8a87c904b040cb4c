//! # ems-core: the physics and control of the sustain e-bike fleet
//!
//! This crate is the only place where physics and control live. Everything
//! else (the fleet service, the bike agent, the simulator) calls into it and
//! never re-implements a formula.
//!
//! It is embedded code: with `--no-default-features` it builds as `no_std`
//! and all maths goes through [`libm`] (we use `libm` under `std` too, so a
//! simulation gives the same numbers, bit for bit, on every target). The
//! per-step paths (`Plant::step`, `Cyclist::step`, `TripSampler::advance`,
//! controllers' `step`) never allocate and never panic on bad sensor input.
//!
//! Units are SI throughout (m, s, kg, N, W, A, V, rad, J) and state of charge
//! is a fraction in 0..=1. Names carry the unit where a reader could doubt it.
//!
//! Module map (one domain noun each):
//! - [`params`]: parameter sets with documented defaults, validated on construction;
//! - [`vehicle`], [`motor`], [`battery`], [`plant`]: longitudinal dynamics, hub motor
//!   and driver efficiency map, Coulomb-counting battery, the integrated plant;
//! - [`rider`], [`fatigue`]: the speed-tracking cyclist and the state-of-fatigue model;
//! - [`trip`]: the stochastic trip generator (9 primitive manoeuvres, Markov chain);
//! - [`controller`]: the sensor/command types every motor controller speaks;
//! - [`ride`]: one ride simulated end to end (trip + rider + plant + controller);
//! - [`ems`]: the charge-sustaining EMS of the shared bike;
//! - [`series`]: the series-hybrid bike EMS (policies π_b, π_2, π_s, π_1, SoC reference);
//! - [`fleet`]: the fleet-level reference (P̄_goal, SoC₀(t)) and the per-bike correction;
//! - `plan` (with `alloc`): the minimum-energy ride planner of the A* paper.
#![cfg_attr(not(feature = "std"), no_std)]
#![warn(missing_docs)]

#[cfg(feature = "alloc")]
extern crate alloc;

pub mod battery;
pub mod controller;
pub mod ems;
pub mod error;
pub mod fatigue;
pub mod fleet;
pub mod math;
pub mod minimise;
pub mod motor;
pub mod params;
#[cfg(feature = "alloc")]
pub mod plan;
pub mod plant;
pub mod ride;
pub mod rider;
pub mod series;
pub mod trip;
pub mod vehicle;

pub use error::ParamError;
