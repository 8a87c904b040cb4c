//! The ride's set-point: the only module of fleetd that calls ems-core for
//! set-points, ranges and profiles, so the physics stays in ems-core.
//!
//! Used from ems-core: [`compute_setpoint`] (P̄_goal with the per-bike
//! correction, SoC₀(t), the initial u from Algorithm 1, the regulator gains),
//! the default profile per rider type ([`Profile::default_for`]), the profile
//! EMA ([`Profile::ema_update`]), the fleet goal and the fleet bike's parameters.
//!
//! Not yet wired: the route planner (`ems_core::plan`) for reservations: a
//! reservation's route is stored and returned but does not
//! shape the set-point ([`PlannedRoute`] needs the planned battery energy).
//! Ranges come from ems-core's range estimate ([`assisted_range_m`]).

use ems_core::ems::profile::{PROFILE_GAMMA, Profile};
use ems_core::ems::setpoint::{RideSetpoint, SetpointInput, compute_setpoint};
use ems_core::fleet::{BikeCorrection, CorrectedGoal, FleetStats};
use ems_core::params::BikeParams;
use ems_core::rider::RiderType;
use serde::{Deserialize, Serialize};

use super::Invalid;
use super::rental::Route;

/// Where the fleet statistics of a set-point came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StatsSource {
    /// Too few rentals yet: ems-core's defaults.
    Default,
    /// Measured from bike-reported ride times.
    Measured,
}

/// The rider type a stored name means (`sedentary`, `fit`, `athletic`); riders
/// registered without one ride with the `fit` default.
pub fn rider_type(name: Option<&str>) -> Result<RiderType, Invalid> {
    match name {
        None => Ok(RiderType::Fit),
        Some(n) => serde_json::from_value(serde_json::Value::String(n.to_owned()))
            .map_err(|_| Invalid::new("rider_type", "must be sedentary, fit or athletic")),
    }
}

/// The profile a rider rides with: their own ψ, or ems-core's default for their type.
pub fn profile_or_default(stored: Option<&Profile>, rider: RiderType) -> Profile {
    stored
        .copied()
        .unwrap_or_else(|| Profile::default_for(rider))
}

/// Compute the set-point of a ride on a bike at `soc` (ems-core's [`compute_setpoint`]).
pub fn ride_setpoint(
    profile: Profile,
    soc: f64,
    stats: FleetStats,
    correction: &BikeCorrection,
    bike: &BikeParams,
    _route: Option<&Route>,
) -> Result<RideSetpoint, Invalid> {
    Ok(compute_setpoint(&SetpointInput {
        profile,
        soc,
        stats,
        correction: *correction,
        params: *bike,
        // Needs the planner's route energy (ems_core::plan, pending).
        route: None,
    })?)
}

/// The per-bike goal alone (for the nearby list's "assistance to expect").
pub fn bike_goal(
    soc: f64,
    stats: FleetStats,
    correction: &BikeCorrection,
    bike: &BikeParams,
) -> Result<CorrectedGoal, Invalid> {
    Ok(correction.apply(&stats, soc, bike.battery.capacity_wh)?)
}

/// Whether a bike at `soc` assists its rider: below the reserve it gives no
/// assistance (but regenerates and stays rentable).
pub fn assists(soc: f64, bike: &BikeParams) -> bool {
    soc > bike.battery.reserve_soc
}

/// The rider's new ψ after a ride: Eq. (17) with γ from ems-core, from their
/// stored ψ or, on a first ride, from the default of their type.
pub fn updated_profile(old: Option<&Profile>, rider: RiderType, ride: &Profile) -> Profile {
    profile_or_default(old, rider).ema_update(ride, PROFILE_GAMMA)
}

/// Fleet statistics with ems-core's idle load of the fleet bike.
pub fn fleet_stats(rides_per_bike_per_day: f64, mean_ride_s: f64, bike: &BikeParams) -> FleetStats {
    FleetStats {
        rides_per_bike_per_day,
        mean_ride_s,
        idle_load_w: bike.loads.idle_w,
    }
}

/// ems-core's default fleet statistics, with the fleet bike's idle load.
pub fn default_stats(bike: &BikeParams) -> FleetStats {
    let d = FleetStats::default();
    fleet_stats(d.rides_per_bike_per_day, d.mean_ride_s, bike)
}

/// Cruise speed at which fleet ranges are quoted, m/s (15 km/h, a calm city pace;
/// a parameter of [`ems_core::plan::range_estimate`], not a formula of ours).
pub const RANGE_SPEED_MPS: f64 = 15.0 / 3.6;

/// Assisted range of a bike at `soc`, m: ems-core's motor-only flat-road estimate
/// ([`ems_core::plan::range_estimate`]), conservative as GBFS needs.
pub fn assisted_range_m(soc: f64, bike: &BikeParams) -> Option<f64> {
    ems_core::plan::range_estimate(bike, soc, RANGE_SPEED_MPS)
        .ok()
        .map(|r| r.current_range_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn setpoint_comes_from_ems_core() {
        let bike = BikeParams::default();
        let p = profile_or_default(None, RiderType::Fit);
        let s = ride_setpoint(
            p,
            0.6,
            default_stats(&bike),
            &BikeCorrection::default(),
            &bike,
            None,
        )
        .unwrap();
        // At the correction's target SoC the goal is the fleet goal, −6.9 W with the defaults.
        assert!((s.goal.power_goal_w + 6.9).abs() < 1e-9, "{:?}", s.goal);
        assert_eq!(s.soc_reference.soc_init, 0.6);
        assert_eq!(s.profile, Profile::default_for(RiderType::Fit));
        s.validate().unwrap();
    }

    #[test]
    fn impossible_stats_are_rejected_not_used() {
        let bike = BikeParams::default();
        let bad = fleet_stats(1000.0, 3600.0, &bike);
        let p = profile_or_default(None, RiderType::Fit);
        assert!(ride_setpoint(p, 0.5, bad, &BikeCorrection::default(), &bike, None).is_err());
    }

    #[test]
    fn first_ride_blends_into_the_type_default() {
        let psi = crate::domain::rental::tests_support::psi();
        let d = Profile::default_for(RiderType::Athletic);
        assert_eq!(
            updated_profile(None, RiderType::Athletic, &psi),
            d.ema_update(&psi, PROFILE_GAMMA)
        );
        assert_eq!(rider_type(Some("sedentary")).unwrap(), RiderType::Sedentary);
        assert!(rider_type(Some("couch")).is_err());
    }
}
