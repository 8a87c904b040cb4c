//! The ride's set-point: the only module of fleetd that calls ems-core for
//! set-points, ranges and profiles, so the physics stays in ems-core.
//!
//! What ems-core provides today and is used here: the fleet goal P̄_goal
//! ([`FleetStats::power_goal_w`]) with the per-bike correction
//! ([`BikeCorrection::apply`]), the SoC₀(t) reference ([`SocReference`]), the
//! profile EMA ([`Profile::ema_update`]) and the fleet bike's parameters.
//!
//! Pending in ems-core (the fields are in the wire form, `null` until then):
//! the initial u from Algorithm 1 and the controller gains
//! (`ems_core::ems::setpoint`), default profiles per rider type, the planned
//! route energy and the assisted range estimate (`ems_core::plan`). When they
//! land, only this module changes.

use ems_core::ems::profile::{PROFILE_GAMMA, Profile};
use ems_core::fleet::{BikeCorrection, CorrectedGoal, FleetStats, SocReference};
use ems_core::params::BikeParams;
use serde::{Deserialize, Serialize};

use super::Invalid;
use super::rental::Route;

/// Version of [`RideSetpoint`]'s wire form.
pub const SETPOINT_VERSION: u32 = 1;

/// Where the fleet statistics of a set-point came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StatsSource {
    /// Too few rentals yet: ems-core's defaults.
    Default,
    /// Measured from bike-reported ride times.
    Measured,
}

/// The set-point a bike receives with its unlock command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RideSetpoint {
    /// Wire version ([`SETPOINT_VERSION`]).
    pub version: u32,
    /// Fleet statistics the goal was computed from.
    pub fleet_stats: FleetStats,
    /// Whether they were measured or defaults.
    pub stats_source: StatsSource,
    /// P̄_goal for this bike with its terms (W; negative charges the battery).
    pub goal: CorrectedGoal,
    /// The SoC₀(t) reference of the ride.
    pub soc_reference: SocReference,
    /// The rider's ψ, or `null` for a rider without rides yet.
    pub profile: Option<Profile>,
    /// The reservation's route, if one was given.
    pub route: Option<Route>,
    /// Initial assistance scales u from Algorithm 1 (pending in ems-core: `null`).
    pub initial_u: Option<serde_json::Value>,
    /// Controller gains (pending in ems-core: `null`).
    pub gains: Option<serde_json::Value>,
}

/// Compute the set-point of a ride on a bike at `soc`.
pub fn ride_setpoint(
    profile: Option<&Profile>,
    soc: f64,
    stats: FleetStats,
    stats_source: StatsSource,
    correction: &BikeCorrection,
    bike: &BikeParams,
    route: Option<&Route>,
) -> Result<RideSetpoint, Invalid> {
    let goal = correction.apply(&stats, soc, bike.battery.capacity_wh)?;
    let soc_reference = SocReference {
        soc_init: soc,
        power_goal_w: goal.power_goal_w,
        capacity_wh: bike.battery.capacity_wh,
        // The reference stops where regeneration starts to taper: above it the
        // battery cannot follow (ems-core's SocReference caps there).
        cap_soc: bike.battery.regen_taper_start_soc,
    };
    Ok(RideSetpoint {
        version: SETPOINT_VERSION,
        fleet_stats: stats,
        stats_source,
        goal,
        soc_reference,
        profile: profile.copied(),
        route: route.cloned(),
        initial_u: None,
        gains: None,
    })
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

/// The rider's new ψ after a ride: Eq. (17) with γ from ems-core; a first ride
/// starts the profile at ψ_j.
pub fn updated_profile(old: Option<&Profile>, ride: &Profile) -> Profile {
    match old {
        Some(p) => p.ema_update(ride, PROFILE_GAMMA),
        None => *ride,
    }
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

/// Assisted range of a bike at `soc`, m: pending in ems-core (`ems_core::plan`),
/// so `None` and the GBFS feed omits `current_range_meters` until it lands.
pub fn assisted_range_m(_soc: f64, _bike: &BikeParams) -> Option<f64> {
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn setpoint_carries_ems_core_goal_and_reference() {
        let bike = BikeParams::default();
        let s = ride_setpoint(
            None,
            0.6,
            default_stats(&bike),
            StatsSource::Default,
            &BikeCorrection::default(),
            &bike,
            None,
        )
        .unwrap();
        // At the correction's target SoC the goal is the fleet goal, −6.9 W with the defaults.
        assert!((s.goal.power_goal_w + 6.9).abs() < 1e-9, "{:?}", s.goal);
        assert_eq!(s.soc_reference.soc_init, 0.6);
        assert!(s.soc_reference.at(1200.0) > 0.6);
    }

    #[test]
    fn impossible_stats_are_rejected_not_used() {
        let bike = BikeParams::default();
        let bad = fleet_stats(1000.0, 3600.0, &bike);
        assert!(
            ride_setpoint(
                None,
                0.5,
                bad,
                StatsSource::Measured,
                &BikeCorrection::default(),
                &bike,
                None
            )
            .is_err()
        );
    }

    #[test]
    fn first_ride_starts_the_profile() {
        let psi = crate::domain::rental::tests_support::psi();
        assert_eq!(updated_profile(None, &psi), psi);
        let twice = updated_profile(Some(&psi), &psi);
        assert!((twice.alpha_start_w - psi.alpha_start_w).abs() < 1e-12);
    }
}
