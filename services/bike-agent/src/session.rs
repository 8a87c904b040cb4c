//! One bike's dealings with the fleet: the protocol steps, each a method, so
//! the standalone agent (real time) and the fleet simulator (simulated time)
//! compose the same code.
//!
//! 1. [`Session::flush_outbox`]: deliver queued lock reports, oldest first;
//! 2. poll for an unlock ([`FleetClient::commands`]) and acknowledge it;
//! 3. [`Session::ride`]: run the EMS built from the set-point over the ride
//!    (no network needed);
//! 4. [`Session::queue_lock`]: build the lock report and queue it durably,
//!    then flush.
//!
//! A session is for one kind of bike: `Session` (= `Session<SimulatedBike>`)
//! for a parallel bike, `Session<SimulatedSeriesBike>` for a series-hybrid
//! one. Their ride and lock-report steps differ (a series bike runs π_s from
//! a [`SeriesSetpoint`] and reports no ψ); [`AgentBike`] is what the
//! standalone agent needs of either.
//!
//! A report the server refuses for good (404 unknown rental, 409 a different
//! report already closed it, 422 invalid) is dropped from the outbox with an
//! error log: resending cannot change the answer. Transient failures
//! (unreachable, 5xx, 429, a 2xx that is not fleetd's) and authentication
//! failures (401/403: an operator can fix the token or the rental) keep it
//! queued; a 403 concerns one report only, and the ones behind it are still
//! sent, as they are behind a report the server keeps failing on (5xx).

use crate::client::{BikeType, ClientError, FleetClient, LockReport, RideEnergy, lock_path};
use crate::hal::{ControlClock, GeneratorDriver, SimulatedBike};
use crate::outbox::{Outbox, OutboxError};
use crate::runtime::{RuntimeStats, run_ride, run_series_ride};
use crate::series_bike::SimulatedSeriesBike;
use ems_core::controller::MotorController;
use ems_core::ems::{Ems, EmsSummary, RideSetpoint};
use ems_core::error::ParamError;
use ems_core::ride::{RideConfig, RideSummary};
use ems_core::rider::RiderType;
use ems_core::series::ride::{SeriesRideConfig, SeriesRideSummary, trip_duration_s};
use ems_core::series::setpoint::SeriesSetpoint;
use ems_core::series::system::SeriesEms;
use serde::Serialize;
use serde::de::DeserializeOwned;
use thiserror::Error;

/// Errors of a session step.
#[derive(Debug, Error)]
pub enum SessionError {
    /// Talking to the server failed.
    #[error(transparent)]
    Client(#[from] ClientError),
    /// The outbox could not be written: the report is *not* queued.
    #[error(transparent)]
    Outbox(#[from] OutboxError),
    /// A set-point or ride configuration was invalid.
    #[error("invalid set-point or ride: {0}")]
    Param(#[from] ParamError),
}

/// Which controller rides the bike.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Assist {
    /// The charge-sustaining EMS built from the unlock set-point.
    Ems,
    /// A plain assist that does not sustain charge (for comparison).
    Conventional,
}

/// What one ride produced.
#[derive(Debug, Clone)]
pub struct RideOutcome {
    /// Physics totals.
    pub ride: RideSummary,
    /// What the EMS saw (ψ_j); `None` for the conventional assist.
    pub ems: Option<EmsSummary>,
    /// Runtime counters.
    pub runtime: RuntimeStats,
}

/// One bike: its client, its outbox and its (simulated) hardware, a
/// parallel [`SimulatedBike`] unless said otherwise.
#[derive(Debug)]
pub struct Session<B = SimulatedBike> {
    /// The API client.
    pub client: FleetClient,
    /// The durable outbox.
    pub outbox: Outbox,
    /// The bike.
    pub bike: B,
    /// Position, WGS84 degrees.
    pub lat: f64,
    /// Position, WGS84 degrees.
    pub lon: f64,
}

/// How one flush went.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FlushStats {
    /// Messages the server accepted (or had already applied).
    pub delivered: usize,
    /// Messages refused for good and dropped.
    pub dropped: usize,
}

/// Consecutive 5xx answers to one report after which a flush passes over it
/// to the reports behind it.
pub const SKIP_AFTER_FAILURES: u32 = 3;

/// The outbox key of a rental's lock report.
pub fn lock_key(rental_id: &str) -> String {
    format!("lock:{rental_id}")
}

impl<B> Session<B> {
    /// Deliver queued messages oldest first; stop at the first transient
    /// failure (returned) so the caller can back off and retry.
    ///
    /// A 403 is about one message, not the link: fleetd answers it for a
    /// rental of another bike, and an operator may put that right (so the
    /// message is kept), but the reports queued behind it are delivered
    /// first. Before, a 403 stopped the flush like a 401 does, and one such
    /// report at the head of the queue held every later lock report for
    /// good. The flush then ends with that 403, so the caller backs off
    /// before asking again.
    ///
    /// A report answered with a 5xx [`SKIP_AFTER_FAILURES`] times in a row
    /// is passed over the same way (and kept): a server that answers the
    /// others is failing on that one report (a bug its data trips), and it
    /// held every ride after it. Until then a 5xx stops the flush, as an
    /// overloaded server would have it.
    pub async fn flush_outbox(&mut self) -> Result<FlushStats, ClientError> {
        let mut stats = FlushStats::default();
        let mut held = None;
        for entry in self.outbox.pending() {
            match self.client.post(&entry.path, &entry.body).await {
                // fleetd answers a lock report with the rental, a JSON
                // object. An empty 2xx (a proxy's or portal's 200 or 204,
                // which `post` reads as `null`) or one that is not an object
                // did not come from it: the server may never have seen the
                // report. Taken as delivered, it retired the report for good.
                Ok(answer) if !answer.is_object() => {
                    return Err(ClientError::Decode(format!(
                        "a 2xx that is not fleetd's answer to a lock report: {answer}"
                    )));
                }
                Ok(_) => {
                    self.ack(&entry.key);
                    stats.delivered += 1;
                }
                Err(e) if e.status() == Some(403) => {
                    tracing::warn!(key = %entry.key, error = %e, "lock report refused to this bike; kept, and the next ones sent");
                    held.get_or_insert(e);
                }
                Err(e) if e.status().is_some_and(|s| s >= 500) => {
                    let failures = self.outbox.delivery_failed(&entry.key);
                    if failures < SKIP_AFTER_FAILURES {
                        return Err(e);
                    }
                    tracing::warn!(key = %entry.key, error = %e, failures, "lock report keeps failing; kept, and the next ones sent");
                    held.get_or_insert(e);
                }
                Err(e) if e.retryable() || e.status() == Some(401) => return Err(e),
                Err(e) => {
                    tracing::error!(key = %entry.key, error = %e, "lock report refused for good; dropping it");
                    self.ack(&entry.key);
                    stats.dropped += 1;
                }
            }
        }
        match held {
            Some(e) => {
                if stats.delivered > 0 {
                    tracing::info!(
                        delivered = stats.delivered,
                        "outbox delivered the reports behind a held one"
                    );
                }
                Err(e)
            }
            None => Ok(stats),
        }
    }

    fn ack(&mut self, key: &str) {
        if let Err(e) = self.outbox.ack(key) {
            // Not fatal: the message stays queued and is resent; the server
            // applies it once.
            tracing::warn!(key, error = %e, "could not retire an outbox entry");
        }
    }

    /// Queue the lock report durably (idempotent by rental id).
    pub fn queue_lock(
        &mut self,
        rental_id: &str,
        report: &LockReport,
    ) -> Result<bool, SessionError> {
        let body = serde_json::to_value(report).map_err(OutboxError::from)?;
        Ok(self.outbox.push(
            &lock_key(rental_id),
            "lock_report",
            &lock_path(rental_id),
            body,
        )?)
    }
}

impl Session {
    /// Ride `cfg` with the chosen assist; the EMS is built from `setpoint`.
    pub fn ride(
        &mut self,
        setpoint: &RideSetpoint,
        cfg: RideConfig,
        assist: Assist,
    ) -> Result<RideOutcome, SessionError> {
        ride_bike(&mut self.bike, setpoint, cfg, assist)
    }

    /// The lock report of a ride that ended at `ended_at` (RFC 3339) here.
    ///
    /// ψ_j comes from the EMS; a ride the EMS could not profile (no
    /// duration, or the conventional assist) reports the set-point's own
    /// profile, so the server's EMA leaves the rider's profile unchanged.
    pub fn lock_report(
        &self,
        setpoint: &RideSetpoint,
        outcome: &RideOutcome,
        ended_at: &str,
    ) -> LockReport {
        let capacity_wh = self.bike.params().battery.capacity_wh;
        let psi = outcome
            .ems
            .and_then(|e| e.psi_j)
            .unwrap_or(setpoint.profile);
        LockReport {
            psi: Some(psi),
            soc: outcome.ride.soc_end,
            duration_s: outcome.ride.duration_s,
            distance_m: outcome.ride.distance_m,
            lat: self.lat,
            lon: self.lon,
            ended_at: ended_at.to_string(),
            energy: RideEnergy {
                charged_wh: (outcome.ride.soc_end - outcome.ride.soc_start) * capacity_wh,
                assist_wh: outcome.ride.motor_assist_energy_j / 3600.0,
            },
        }
    }

    /// The lock report of a ride the server started but the bike never
    /// opened its lock for (the acknowledgement was applied, its answer lost):
    /// no time, no distance, no energy, the SoC as it is, and the set-point's
    /// own ψ (a ride that short leaves the rider's ψ as it was in any case).
    pub fn unopened_lock_report(&self, setpoint: &RideSetpoint, ended_at: &str) -> LockReport {
        LockReport {
            psi: Some(setpoint.profile),
            soc: self.bike.soc(),
            duration_s: 0.0,
            distance_m: 0.0,
            lat: self.lat,
            lon: self.lon,
            ended_at: ended_at.to_string(),
            energy: RideEnergy {
                charged_wh: 0.0,
                assist_wh: 0.0,
            },
        }
    }
}

/// Ride `cfg` on `bike` with the chosen assist; the EMS is built from
/// `setpoint`. Needs nothing but the bike, so a simulator can run many bikes'
/// rides on worker threads while its event loop talks to the server.
pub fn ride_bike(
    bike: &mut SimulatedBike,
    setpoint: &RideSetpoint,
    cfg: RideConfig,
    assist: Assist,
) -> Result<RideOutcome, SessionError> {
    bike.start_ride(cfg)?;
    let (runtime, ems) = match assist {
        Assist::Ems => {
            let mut ems = Ems::from_setpoint(setpoint, *bike.params())?;
            let stats = run_ride(&mut ems, bike);
            (stats, Some(ems.finish()))
        }
        Assist::Conventional => {
            let mut c = ems_core::controller::ConventionalAssist::new(*bike.params());
            let stats = run_ride(&mut c as &mut dyn MotorController, bike);
            (stats, None)
        }
    };
    let ride = bike.finish_ride().expect("a ride was started above");
    Ok(RideOutcome { ride, ems, runtime })
}

/// What one ride of a series bike produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesRideOutcome {
    /// Physics totals.
    pub ride: SeriesRideSummary,
    /// The SoC π_s aimed at (SoC at unlock + the set-point's ΔSoC, within
    /// the battery's bounds); `None` without the EMS.
    pub soc_target: Option<f64>,
    /// Runtime counters.
    pub runtime: RuntimeStats,
}

impl Session<SimulatedSeriesBike> {
    /// Ride `cfg` with the chosen assist; π_s is built from `setpoint`.
    pub fn ride(
        &mut self,
        setpoint: &SeriesSetpoint,
        cfg: SeriesRideConfig,
        assist: Assist,
    ) -> Result<SeriesRideOutcome, SessionError> {
        ride_series_bike(&mut self.bike, setpoint, cfg, assist)
    }

    /// The lock report of a series ride that ended at `ended_at` (RFC 3339)
    /// here: no ψ (the member is left out), the charge stored in the battery
    /// and the energy the battery gave the traction motor.
    pub fn lock_report(&self, outcome: &SeriesRideOutcome, ended_at: &str) -> LockReport {
        LockReport {
            psi: None,
            soc: outcome.ride.soc_end,
            duration_s: outcome.ride.duration_s,
            distance_m: outcome.ride.distance_m,
            lat: self.lat,
            lon: self.lon,
            ended_at: ended_at.to_string(),
            energy: RideEnergy {
                charged_wh: outcome.ride.charged_wh(),
                assist_wh: outcome.ride.assist_wh(),
            },
        }
    }

    /// The lock report of a ride the server started but the bike never
    /// opened its lock for (see [`Session::unopened_lock_report`]).
    pub fn unopened_lock_report(&self, ended_at: &str) -> LockReport {
        LockReport {
            psi: None,
            soc: self.bike.soc(),
            duration_s: 0.0,
            distance_m: 0.0,
            lat: self.lat,
            lon: self.lon,
            ended_at: ended_at.to_string(),
            energy: RideEnergy {
                charged_wh: 0.0,
                assist_wh: 0.0,
            },
        }
    }
}

/// Ride `cfg` on the series `bike`: π_s built from `setpoint` and the bike's
/// SoC at unlock ([`Assist::Ems`]), or the battery alone with nothing asked
/// of the cyclist ([`Assist::Conventional`], the series bike's "plain assist
/// that does not sustain charge").
pub fn ride_series_bike(
    bike: &mut SimulatedSeriesBike,
    setpoint: &SeriesSetpoint,
    cfg: SeriesRideConfig,
    assist: Assist,
) -> Result<SeriesRideOutcome, SessionError> {
    // Built before the ride starts: a set-point it refuses leaves the bike parked.
    let ems = match assist {
        Assist::Ems => Some(SeriesEms::from_setpoint(
            *bike.params(),
            setpoint,
            bike.soc(),
        )?),
        Assist::Conventional => None,
    };
    bike.start_ride(cfg)?;
    let (runtime, soc_target) = match ems {
        Some(mut ems) => (run_series_ride(&mut ems, bike), Some(ems.soc_target())),
        None => {
            let mut stats = RuntimeStats::default();
            loop {
                bike.apply_gen_power(0.0);
                stats.ticks += 1;
                if !bike.wait_tick() {
                    break;
                }
            }
            (stats, None)
        }
    };
    let ride = bike.finish_ride().expect("a ride was started above");
    Ok(SeriesRideOutcome {
        ride,
        soc_target,
        runtime,
    })
}

/// The simulated trip of one rental: who rides, for how long, drawn how.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    /// The rider's type.
    pub rider: RiderType,
    /// The trip's duration before the final braking, s.
    pub duration_s: f64,
    /// The trip generator's seed.
    pub seed: u64,
    /// Control (and simulation) rate, Hz.
    pub rate_hz: f64,
}

/// What the standalone agent ([`crate::agent`]) needs of a bike, parallel or
/// series: its type on the wire, its set-point's form, and the session
/// steps that differ.
pub trait AgentBike: Sized {
    /// The `bike_type` this bike takes unlock commands for.
    const BIKE_TYPE: BikeType;
    /// The set-point's form.
    type Setpoint: Clone + PartialEq + std::fmt::Debug + Serialize + DeserializeOwned;
    /// What a ride produced.
    type Outcome;

    /// State of charge now.
    fn soc(&self) -> f64;
    /// Stand idle for `dt_s` seconds.
    fn idle(&mut self, dt_s: f64);
    /// Whether the bike can ride on `setpoint` (checked before the
    /// acknowledgement: a refused set-point keeps the lock closed).
    fn check_setpoint(&self, setpoint: &Self::Setpoint) -> Result<(), ParamError>;
    /// How long the simulated trip of `setpoint` lasts, s.
    fn trip_duration_s(setpoint: &Self::Setpoint) -> f64;
    /// Ride `trip` with the chosen assist.
    fn ride_trip(
        session: &mut Session<Self>,
        setpoint: &Self::Setpoint,
        trip: Trip,
        assist: Assist,
    ) -> Result<Self::Outcome, SessionError>;
    /// The ride's (duration s, distance m).
    fn ridden(outcome: &Self::Outcome) -> (f64, f64);
    /// The ride's lock report.
    fn lock_report(
        session: &Session<Self>,
        setpoint: &Self::Setpoint,
        outcome: &Self::Outcome,
        ended_at: &str,
    ) -> LockReport;
    /// The lock report of a ride the lock never opened for.
    fn unopened_lock_report(
        session: &Session<Self>,
        setpoint: &Self::Setpoint,
        ended_at: &str,
    ) -> LockReport;
}

impl AgentBike for SimulatedBike {
    const BIKE_TYPE: BikeType = BikeType::Parallel;
    type Setpoint = RideSetpoint;
    type Outcome = RideOutcome;

    fn soc(&self) -> f64 {
        SimulatedBike::soc(self)
    }

    fn idle(&mut self, dt_s: f64) {
        SimulatedBike::idle(self, dt_s)
    }

    fn check_setpoint(&self, setpoint: &RideSetpoint) -> Result<(), ParamError> {
        setpoint.validate()
    }

    fn trip_duration_s(setpoint: &RideSetpoint) -> f64 {
        if setpoint.expected_duration_s.is_finite() && setpoint.expected_duration_s > 60.0 {
            setpoint.expected_duration_s
        } else {
            1200.0
        }
    }

    fn ride_trip(
        session: &mut Session,
        setpoint: &RideSetpoint,
        trip: Trip,
        assist: Assist,
    ) -> Result<RideOutcome, SessionError> {
        let mut cfg = RideConfig::new(trip.rider, trip.duration_s, trip.seed);
        cfg.rate_hz = trip.rate_hz;
        session.ride(setpoint, cfg, assist)
    }

    fn ridden(outcome: &RideOutcome) -> (f64, f64) {
        (outcome.ride.duration_s, outcome.ride.distance_m)
    }

    fn lock_report(
        session: &Session,
        setpoint: &RideSetpoint,
        outcome: &RideOutcome,
        ended_at: &str,
    ) -> LockReport {
        session.lock_report(setpoint, outcome, ended_at)
    }

    fn unopened_lock_report(
        session: &Session,
        setpoint: &RideSetpoint,
        ended_at: &str,
    ) -> LockReport {
        session.unopened_lock_report(setpoint, ended_at)
    }
}

impl AgentBike for SimulatedSeriesBike {
    const BIKE_TYPE: BikeType = BikeType::Series;
    type Setpoint = SeriesSetpoint;
    type Outcome = SeriesRideOutcome;

    fn soc(&self) -> f64 {
        SimulatedSeriesBike::soc(self)
    }

    fn idle(&mut self, dt_s: f64) {
        SimulatedSeriesBike::idle(self, dt_s)
    }

    /// The set-point, and π_s built from it at this bike's SoC.
    fn check_setpoint(&self, setpoint: &SeriesSetpoint) -> Result<(), ParamError> {
        SeriesEms::from_setpoint(*self.params(), setpoint, self.soc()).map(|_| ())
    }

    fn trip_duration_s(setpoint: &SeriesSetpoint) -> f64 {
        trip_duration_s(setpoint)
    }

    fn ride_trip(
        session: &mut Session<Self>,
        setpoint: &SeriesSetpoint,
        trip: Trip,
        assist: Assist,
    ) -> Result<SeriesRideOutcome, SessionError> {
        let mut cfg = SeriesRideConfig::new(trip.rider, trip.duration_s, trip.seed);
        cfg.rate_hz = trip.rate_hz;
        session.ride(setpoint, cfg, assist)
    }

    fn ridden(outcome: &SeriesRideOutcome) -> (f64, f64) {
        (outcome.ride.duration_s, outcome.ride.distance_m)
    }

    fn lock_report(
        session: &Session<Self>,
        _setpoint: &SeriesSetpoint,
        outcome: &SeriesRideOutcome,
        ended_at: &str,
    ) -> LockReport {
        session.lock_report(outcome, ended_at)
    }

    fn unopened_lock_report(
        session: &Session<Self>,
        _setpoint: &SeriesSetpoint,
        ended_at: &str,
    ) -> LockReport {
        session.unopened_lock_report(ended_at)
    }
}
