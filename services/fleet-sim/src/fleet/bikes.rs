//! The fleet's two kinds of bike side by side (`--series-share`): which
//! bikes are series-hybrid ones, and one bike's session of either type.
//!
//! The event loop keeps every bike in one list and treats them alike where
//! the protocol does (idle drain and reports, outboxes, positions). Where the
//! two types differ (the unlock command's set-point, the ride, the lock
//! report) it calls bike-agent's step for the bike's own type:
//! `ride_bike` or `ride_series_bike`, the parallel lock report with ψ or the
//! series one without. So no rule of either bike is written here, and a
//! parallel bike does exactly what it did before the fleet could be mixed.

use bike_agent::client::{BikeType, ClientError, FleetClient, LockReport, UnlockCommand};
use bike_agent::hal::SimulatedBike;
use bike_agent::series_bike::SimulatedSeriesBike;
use bike_agent::session::{FlushStats, RideOutcome, SeriesRideOutcome, Session};
use ems_core::ems::RideSetpoint;
use ems_core::series::setpoint::SeriesSetpoint;
use serde::Serialize;
use serde_json::Value;

/// How many of `bikes` bikes are series ones at `share` (rounded to the
/// nearest bike; `share` is a validated fraction).
pub fn series_count(bikes: usize, share: f64) -> usize {
    ((bikes as f64 * share).round() as usize).min(bikes)
}

/// The type of bike `b` of `bikes` when `series` of them are series bikes.
///
/// The series bikes are spread evenly over the bike numbers (every k-th bike
/// for a share of 1/k), not drawn: the seed's random stream is then drawn
/// exactly as in an all-parallel fleet, so `--series-share 0` is the run it
/// was, and the bikes' places (drawn from the seed, in bike order) put the
/// series bikes all over the city.
pub fn bike_type(b: usize, bikes: usize, series: usize) -> BikeType {
    // Bike b is series when the running count ⌊(b+1)·series/bikes⌋ steps up
    // at it: exactly `series` steps over the fleet, evenly spaced.
    if (b + 1) * series / bikes > b * series / bikes {
        BikeType::Series
    } else {
        BikeType::Parallel
    }
}

/// One value for each bike type (serialised as `{"parallel": .., "series": ..}`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ByType<T> {
    /// The parallel bikes'.
    pub parallel: T,
    /// The series bikes'.
    pub series: T,
}

impl<T> ByType<T> {
    /// The value of type `t`.
    pub fn get_mut(&mut self, t: BikeType) -> &mut T {
        match t {
            BikeType::Parallel => &mut self.parallel,
            BikeType::Series => &mut self.series,
        }
    }

    /// Both values, parallel first, with their type.
    pub fn each(&self) -> [(BikeType, &T); 2] {
        [
            (BikeType::Parallel, &self.parallel),
            (BikeType::Series, &self.series),
        ]
    }
}

/// A bike's simulated hardware, of either type: moved to a physics worker
/// for a ride and back.
#[derive(Debug, Clone)]
// Not boxed: one per bike, or per ride moved once to a worker and back; a
// box would add an allocation per ride to save the smaller variant's slack.
#[allow(clippy::large_enum_variant)]
pub enum Bike {
    /// A parallel (chain and hub motor) bike.
    Parallel(SimulatedBike),
    /// A series-hybrid (chainless) bike.
    Series(SimulatedSeriesBike),
}

/// The set-point of an unlock command, in the form of the bike's type.
#[derive(Debug, Clone, Copy)]
pub enum Setpoint {
    /// The parallel bike's EMS set-point.
    Parallel(RideSetpoint),
    /// The series bike's π_s set-point.
    Series(SeriesSetpoint),
}

/// What a ride produced, by the bike's type.
#[derive(Debug, Clone)]
// Not boxed: one per bike, or per ride moved once to a worker and back; a
// box would add an allocation per ride to save the smaller variant's slack.
#[allow(clippy::large_enum_variant)]
pub enum Outcome {
    /// A parallel ride (ψ_j included).
    Parallel(RideOutcome),
    /// A series ride.
    Series(SeriesRideOutcome),
}

impl Outcome {
    /// Simulated time ridden, final braking included, s.
    pub fn duration_s(&self) -> f64 {
        match self {
            Outcome::Parallel(o) => o.ride.duration_s,
            Outcome::Series(o) => o.ride.duration_s,
        }
    }

    /// The ride's lowest SoC at any step (a climb can dip below both ends).
    pub fn soc_min(&self) -> f64 {
        match self {
            Outcome::Parallel(o) => o.ride.soc_min,
            Outcome::Series(o) => o.ride.soc_min,
        }
    }
}

/// One bike's session (client, outbox, hardware, position), of either type.
#[derive(Debug)]
// Not boxed: one per bike, or per ride moved once to a worker and back; a
// box would add an allocation per ride to save the smaller variant's slack.
#[allow(clippy::large_enum_variant)]
pub enum FleetSession {
    /// A parallel bike's.
    Parallel(Session),
    /// A series bike's.
    Series(Session<SimulatedSeriesBike>),
}

/// `$body` with `$s` bound to the session of either type: for the steps
/// bike-agent's `Session<B>` has for every bike.
macro_rules! each_session {
    ($session:expr, $s:ident => $body:expr) => {
        match $session {
            FleetSession::Parallel($s) => $body,
            FleetSession::Series($s) => $body,
        }
    };
}

impl FleetSession {
    /// The bike's type.
    pub fn bike_type(&self) -> BikeType {
        match self {
            FleetSession::Parallel(_) => BikeType::Parallel,
            FleetSession::Series(_) => BikeType::Series,
        }
    }

    /// State of charge now (a bike out on a ride: its parked copy's, the
    /// charge at unlock).
    pub fn soc(&self) -> f64 {
        each_session!(self, s => s.bike.soc())
    }

    /// Stand parked for `dt_s` seconds, on the bike type's own idle model.
    pub fn idle(&mut self, dt_s: f64) {
        each_session!(self, s => s.bike.idle(dt_s))
    }

    /// The bike's API client.
    pub fn client(&self) -> &FleetClient {
        each_session!(self, s => &s.client)
    }

    /// Reports queued in the bike's outbox.
    pub fn queued(&self) -> usize {
        each_session!(self, s => s.outbox.len())
    }

    /// The bike's position, WGS84 degrees (latitude, longitude).
    pub fn position(&self) -> (f64, f64) {
        each_session!(self, s => (s.lat, s.lon))
    }

    /// The bike was locked at `lat`, `lon` (WGS84 degrees).
    pub fn move_to(&mut self, lat: f64, lon: f64) {
        each_session!(self, s => {
            s.lat = lat;
            s.lon = lon;
        })
    }

    /// Queue a rental's lock report durably (bike-agent's `queue_lock`).
    pub fn queue_lock(&mut self, rental_id: &str, report: &LockReport) -> anyhow::Result<bool> {
        Ok(each_session!(self, s => s.queue_lock(rental_id, report))?)
    }

    /// Deliver the outbox (bike-agent's `flush_outbox`).
    pub async fn flush_outbox(&mut self) -> Result<FlushStats, ClientError> {
        each_session!(self, s => s.flush_outbox().await)
    }

    /// The set-point of `cmd` in this bike's form, as bike-agent decodes it
    /// (a command for the other type, or one that does not decode, is refused).
    pub fn setpoint_of(&self, cmd: &UnlockCommand<Value>) -> anyhow::Result<Setpoint> {
        Ok(match self {
            FleetSession::Parallel(_) => {
                Setpoint::Parallel(cmd.decode_for::<RideSetpoint>(BikeType::Parallel)?.setpoint)
            }
            FleetSession::Series(_) => {
                Setpoint::Series(cmd.decode_for::<SeriesSetpoint>(BikeType::Series)?.setpoint)
            }
        })
    }

    /// The bike for a ride on a worker; a parked copy at its unlock charge
    /// stays here (what the hourly samples read while it rides).
    pub fn take_for_ride(&mut self) -> Bike {
        match self {
            FleetSession::Parallel(s) => Bike::Parallel(s.bike.clone()),
            FleetSession::Series(s) => Bike::Series(s.bike.clone()),
        }
    }

    /// The bike is back from its ride, in its state after it.
    pub fn ridden(&mut self, bike: Bike) -> anyhow::Result<()> {
        match (self, bike) {
            (FleetSession::Parallel(s), Bike::Parallel(b)) => s.bike = b,
            (FleetSession::Series(s), Bike::Series(b)) => s.bike = b,
            _ => anyhow::bail!("a bike came back from its ride as the other type"),
        }
        Ok(())
    }

    /// The lock report of a ride that ended at `ended_at` (RFC 3339) where
    /// the bike stands: bike-agent's report for the bike's type (ψ_j for a
    /// parallel bike, no ψ for a series one).
    pub fn lock_report(
        &self,
        setpoint: &Setpoint,
        outcome: &Outcome,
        ended_at: &str,
    ) -> anyhow::Result<LockReport> {
        Ok(match (self, setpoint, outcome) {
            (FleetSession::Parallel(s), Setpoint::Parallel(sp), Outcome::Parallel(o)) => {
                s.lock_report(sp, o, ended_at)
            }
            (FleetSession::Series(s), Setpoint::Series(_), Outcome::Series(o)) => {
                s.lock_report(o, ended_at)
            }
            _ => anyhow::bail!("a ride of one bike type to lock on the other"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn types(bikes: usize, share: f64) -> Vec<BikeType> {
        let series = series_count(bikes, share);
        (0..bikes).map(|b| bike_type(b, bikes, series)).collect()
    }

    fn count(t: &[BikeType], of: BikeType) -> usize {
        t.iter().filter(|x| **x == of).count()
    }

    #[test]
    fn the_series_share_is_rounded_to_whole_bikes_and_met_exactly() {
        for (bikes, share, want) in [
            (10, 0.0, 0),
            (10, 0.5, 5),
            (10, 1.0, 10),
            (7, 0.5, 4),
            (100, 0.3, 30),
            (3, 0.1, 0),
            (1, 0.6, 1),
        ] {
            let t = types(bikes, share);
            assert_eq!(count(&t, BikeType::Series), want, "{bikes} × {share}");
            assert_eq!(series_count(bikes, share), want);
        }
    }

    #[test]
    fn series_bikes_are_spread_evenly_over_the_fleet() {
        use BikeType::{Parallel as P, Series as S};
        assert_eq!(types(6, 0.5), [P, S, P, S, P, S]);
        assert_eq!(types(9, 1.0 / 3.0), [P, P, S, P, P, S, P, P, S]);
        // No run of one type longer than the share allows.
        let t = types(100, 0.3);
        let longest_parallel = t.split(|x| *x == S).map(<[BikeType]>::len).max().unwrap();
        assert!(longest_parallel <= 3, "{t:?}");
    }
}
