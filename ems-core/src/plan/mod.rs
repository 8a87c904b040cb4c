//! The minimum-energy ride planner (A* paper: Grossoleil & Meizel 2012,
//! "Practical design of minimal energy controls for an electric bicycle").
//!
//! Given a route's elevation profile and a time budget with a minimum average
//! speed, find the motor voltage that spends the least battery energy, and that
//! energy. What lives here:
//! - [`model`]: the paper's Section 2 bike model (Tables 1–2) and the fleet bike in the
//!   same form; the fine RK4 re-simulation every reported energy comes from;
//! - [`profile`]: elevation profiles, CSV `s_m,z_m` and GPX parsing (haversine);
//! - [`heuristic`]: Eq. (28) and the tighter Lagrangian chunk bound (also priced, for A*);
//! - [`astar`]: the A* search over a distance-indexed graph with the time budget priced
//!   by a Lagrange multiplier (piecewise-affine voltage of Section 4, Eq. 20);
//! - [`exact`]: the best constant voltage (Eq. 16), the exact distance correction and
//!   the direct-method exact optimum;
//! - this file: the service-facing API ([`PlanRequest`] → [`plan`] → [`PlanReport`],
//!   [`PlanError`]) and the range estimates of the fleet bike ([`range_estimate`]).
//!
//! Problem (paper Section 3.1): start at rest at s = 0 (Eq. 9); ride for exactly
//! `T = duration_s`; cover at least `D = v̄_min·T` (the average-speed constraint,
//! Eq. 10); minimise the net battery energy (Eq. 8; regeneration counts negative).
//! The final position is free in `[D, L]` (L = route length), the final speed free.

pub mod astar;
pub mod exact;
pub mod heuristic;
pub mod model;
pub mod profile;

use alloc::string::String;
use alloc::vec::Vec;
use core::sync::atomic::{AtomicBool, Ordering};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::params::BikeParams;
pub use astar::{AstarResult, AstarSettings, HeuristicKind, Search, SearchFailure};
pub use model::{BikeModel, Control, SimResult, SimState, simulate};
pub use profile::{ElevationPoint, Profile, ProfileError};

/// J per Wh.
pub const J_PER_WH: f64 = 3600.0;
/// Longest time budget accepted, s (three hours: a ride, not a tour).
pub const MAX_DURATION_S: f64 = 3.0 * 3600.0;

/// Why a plan was refused. Every message is a complete sentence for the user (fleetd
/// returns it as the `detail` of a 422 problem+json; the CLI prints it).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlanError {
    /// The elevation profile is unusable.
    #[error("invalid profile: {0}")]
    Profile(#[from] ProfileError),
    /// Neither or both of `points` and `gpx` were given.
    #[error("give the route either as `points` or as `gpx`, not {0}")]
    RouteInput(&'static str),
    /// The time budget is not a positive finite number of seconds (or too long).
    #[error("duration_s must be a finite number in (0, {MAX_DURATION_S}] s, got {0}")]
    Duration(f64),
    /// The minimum average speed is not a positive finite number.
    #[error("min_avg_speed_kmh must be a finite number > 0, got {0}")]
    Speed(f64),
    /// The route is shorter than the distance the time budget implies.
    #[error(
        "the profile is {profile_m:.1} m long but {duration_s} s at {min_avg_speed_kmh} km/h \
         needs {needed_m:.1} m"
    )]
    ProfileTooShort {
        /// Route length, m.
        profile_m: f64,
        /// Distance needed, m.
        needed_m: f64,
        /// Time budget, s.
        duration_s: f64,
        /// Requested average speed, km/h.
        min_avg_speed_kmh: f64,
    },
    /// The bike cannot ride that fast on this route.
    #[error(
        "the bike cannot average {min_avg_speed_kmh} km/h on this route: at full voltage it \
         covers only {reachable_m:.1} m of the {needed_m:.1} m in {duration_s} s"
    )]
    Infeasible {
        /// Requested average speed, km/h.
        min_avg_speed_kmh: f64,
        /// Distance needed, m.
        needed_m: f64,
        /// Distance at full voltage, m.
        reachable_m: f64,
        /// Time budget, s.
        duration_s: f64,
    },
    /// The search exhausted its node budget.
    #[error("the planner gave up after {0} nodes; try a coarser time step or a shorter route")]
    Budget(usize),
    /// Bike parameters rejected.
    #[error("invalid bike parameters: {0}")]
    Bike(&'static str),
    /// Search settings rejected ([`AstarSettings::validate`]).
    #[error("invalid planner settings: {0}")]
    Settings(&'static str),
    /// A state of charge outside 0..=1.
    #[error("soc must be a number in 0..=1, got {0}")]
    Soc(f64),
    /// Whoever asked stopped the plan ([`Cancel`]) before it finished.
    #[error("the plan was cancelled before it finished")]
    Cancelled,
}

/// A request to stop a plan, raised from another thread.
///
/// Why: a plan is up to seconds of CPU on a thread nothing can preempt (fleetd runs
/// it on tokio's blocking pool, where a request timeout cannot reach it). fleetd
/// raises the flag when the request that asked for the plan is gone (its timeout
/// fired, or the client hung up), so the core and the planner permit come back
/// within milliseconds instead of after the whole search. The planner looks at the
/// flag between units of work: every [`CANCEL_CHECK_NODES`] node expansions of A*
/// (and once per layer of its DP form), every bisection step of the best constant
/// voltage and every iteration of the direct method. A cancelled plan ends with
/// [`PlanError::Cancelled`] (or `SearchFailure::Cancelled`, `None` from the exact
/// solvers), never with a partial result passed off as a plan.
#[derive(Debug, Clone, Copy, Default)]
pub struct Cancel<'a>(Option<&'a AtomicBool>);

impl<'a> Cancel<'a> {
    /// A plan nobody stops (the CLI, the benchmarks, the tests).
    pub const NEVER: Cancel<'static> = Cancel(None);

    /// Stop when `flag` is set (relaxed loads: the flag orders nothing else).
    pub fn on(flag: &'a AtomicBool) -> Self {
        Self(Some(flag))
    }

    /// Has the stop been asked for?
    pub fn is_set(self) -> bool {
        self.0.is_some_and(|f| f.load(Ordering::Relaxed))
    }
}

/// A* looks at the [`Cancel`] flag once per this many node expansions (about a
/// millisecond of search; one relaxed load each time).
pub const CANCEL_CHECK_NODES: usize = 1024;

/// Which bike the plan is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BikeKind {
    /// The A* paper's 115 kg motor-only bike (Tables 1–2).
    #[default]
    Paper,
    /// The fleet bike, [`BikeParams::default`] mapped by [`BikeModel::from_bike_params`].
    Fleet,
}

/// A planning request, as fleetd's `POST /v1/plans` body and as the CLI builds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanRequest {
    /// The elevation profile as points `{s_m, z_m}` (give this or `gpx`).
    #[serde(default)]
    pub points: Option<Vec<ElevationPoint>>,
    /// The route as GPX text with `<ele>` elevations (give this or `points`).
    #[serde(default)]
    pub gpx: Option<String>,
    /// Time budget T, s.
    pub duration_s: f64,
    /// Minimum average speed v̄, km/h: the ride covers at least `v̄·T`.
    pub min_avg_speed_kmh: f64,
    /// Which bike.
    #[serde(default)]
    pub bike: BikeKind,
    /// Also compute the exact optimum and the best constant voltage.
    #[serde(default)]
    pub exact: bool,
}

impl PlanRequest {
    /// Build the profile from whichever route input was given.
    pub fn profile(&self) -> Result<Profile, PlanError> {
        match (&self.points, &self.gpx) {
            (Some(p), None) => Ok(Profile::from_points(p)?),
            (None, Some(g)) => Ok(profile::parse_gpx(g)?),
            (None, None) => Err(PlanError::RouteInput("neither")),
            (Some(_), Some(_)) => Err(PlanError::RouteInput("both")),
        }
    }
}

/// A voltage schedule with its knots (JSON `control`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlReport {
    /// Knot times, s.
    pub t_s: Vec<f64>,
    /// Planned voltage at each knot, V (linear in between).
    pub voltage_v: Vec<f64>,
}

/// A plan (the CLI's `--json` object and fleetd's response body).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanReport {
    /// Net battery energy of the returned control re-simulated at 100 Hz, Wh
    /// (regeneration negative).
    pub energy_wh: f64,
    /// Distance the re-simulated control covers, m (≥ v̄·T; equal up to 0.1 mm whenever
    /// the plan fell short before the distance correction).
    pub distance_m: f64,
    /// Time budget, s.
    pub duration_s: f64,
    /// Average speed of the re-simulated ride, km/h.
    pub avg_speed_kmh: f64,
    /// Nodes A* expanded, summed over the priced searches of the λ bisection
    /// ([`astar`]).
    pub nodes_expanded: usize,
    /// Nodes A* generated, summed over the priced searches.
    pub nodes_generated: usize,
    /// The energy of the chosen path on A*'s graph, Wh (up to the arrival at D, before
    /// the distance correction).
    pub graph_energy_wh: f64,
    /// Lower bound of the optimum from the heuristic, Wh: `max_λ h_λ(start) − λ·T`.
    pub heuristic_start_wh: f64,
    /// The planned control.
    pub control: ControlReport,
    /// Speed of the re-simulated ride at the control's knots, m/s.
    pub speed_mps: Vec<f64>,
    /// Which bike.
    pub bike: BikeKind,
    /// Energy of the exact optimum (direct method), Wh, when asked for.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub exact_energy_wh: Option<f64>,
    /// Energy of the best constant voltage, Wh, when the exact solution was asked for.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub constant_energy_wh: Option<f64>,
    /// The best constant voltage, V.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub constant_voltage_v: Option<f64>,
    /// The exact optimum's control, when asked for.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub exact_control: Option<ControlReport>,
}

/// The bike model for a [`BikeKind`].
pub fn bike_model(kind: BikeKind) -> BikeModel {
    match kind {
        BikeKind::Paper => BikeModel::paper(),
        BikeKind::Fleet => BikeModel::from_bike_params(&BikeParams::default()),
    }
}

/// Default search settings for a bike and ride ([`AstarSettings::default`]): position
/// layers every Δs = 10 m, the paper's voltage quantum Δu = 4 V, speed cells of
/// 0.25 rad/s and voltage cells of 16 V, the price found on a 3× coarser graph first and
/// the fine search in a ±2 rad/s band around the coarse plans, and a budget of 2 million
/// nodes per priced
/// search so that a service call stays bounded ([`PlanError::Budget`]).
/// docs/VALIDATION.md measures these against the exact optimum. For the fleet bike
/// Δu = 3 V (12 levels over its 36 V) and a top speed of 25 km/h + 10 %.
pub fn default_settings(model: &BikeModel) -> AstarSettings {
    let mut s = AstarSettings::default();
    if model.max_voltage_v < 40.0 {
        s.du_v = model.max_voltage_v / 12.0;
    }
    if model.assist_cutoff_rad_s.is_finite() {
        s.max_speed_rad_s = 1.1 * model.assist_cutoff_rad_s;
    }
    s
}

/// Plan on an already built profile with explicit settings.
pub fn plan_profile(
    model: &BikeModel,
    profile: &Profile,
    duration_s: f64,
    min_avg_speed_kmh: f64,
    settings: &AstarSettings,
    exact: bool,
    cancel: Cancel<'_>,
) -> Result<PlanReport, PlanError> {
    model.validate().map_err(PlanError::Bike)?;
    settings.validate().map_err(PlanError::Settings)?;
    if !(duration_s.is_finite() && duration_s > 0.0 && duration_s <= MAX_DURATION_S) {
        return Err(PlanError::Duration(duration_s));
    }
    if !(min_avg_speed_kmh.is_finite() && min_avg_speed_kmh > 0.0) {
        return Err(PlanError::Speed(min_avg_speed_kmh));
    }
    let target_m = min_avg_speed_kmh / 3.6 * duration_s;
    if target_m > profile.length_m() + 1e-9 {
        return Err(PlanError::ProfileTooShort {
            profile_m: profile.length_m(),
            needed_m: target_m,
            duration_s,
            min_avg_speed_kmh,
        });
    }
    let infeasible = |reachable_m: f64| PlanError::Infeasible {
        min_avg_speed_kmh,
        needed_m: target_m,
        reachable_m,
        duration_s,
    };
    let full = simulate(
        model,
        profile,
        &Control::constant(model.max_voltage_v, duration_s),
        model::FINE_DT_S,
    );
    let full_m = full.end.x1_rad * model.wheel_radius_m;
    if full_m < target_m || target_m / duration_s > settings.max_speed_rad_s * model.wheel_radius_m
    {
        return Err(infeasible(full_m));
    }
    let search = Search::new(model, profile, duration_s, target_m, *settings).with_cancel(cancel);
    let found = search.run().map_err(|f| match f {
        SearchFailure::Budget => PlanError::Budget(settings.max_nodes),
        SearchFailure::NoPath => infeasible(full_m),
        SearchFailure::Cancelled => PlanError::Cancelled,
    })?;
    let (control, sim) = (found.control, found.sim);
    let distance_m = sim.end.x1_rad * model.wheel_radius_m;
    let mut report = PlanReport {
        energy_wh: sim.end.energy_j / J_PER_WH,
        distance_m,
        duration_s,
        avg_speed_kmh: distance_m / duration_s * 3.6,
        nodes_expanded: found.nodes_expanded,
        nodes_generated: found.nodes_generated,
        graph_energy_wh: found.graph_energy_j / J_PER_WH,
        heuristic_start_wh: found.heuristic_start_j / J_PER_WH,
        control: ControlReport {
            t_s: control.t_s,
            voltage_v: control.voltage_v,
        },
        speed_mps: sim.knot_speed_mps,
        bike: BikeKind::Paper,
        exact_energy_wh: None,
        constant_energy_wh: None,
        constant_voltage_v: None,
        exact_control: None,
    };
    // The exact solvers say "no solution" when cancelled: tell the two apart.
    let failed = || {
        if cancel.is_set() {
            PlanError::Cancelled
        } else {
            infeasible(full_m)
        }
    };
    if exact {
        let (u_c, c_sim) = exact::best_constant(model, profile, duration_s, target_m, cancel)
            .ok_or_else(failed)?;
        report.constant_energy_wh = Some(c_sim.end.energy_j / J_PER_WH);
        report.constant_voltage_v = Some(u_c);
        // The direct method is a local method: start it from the best constant voltage
        // and from the A* plan, and keep the better converged optimum (on long hilly
        // rides the start from the constant voltage stalls above the optimum).
        let settings = exact::ExactSettings::default();
        let from_constant = exact::solve_exact(
            model,
            profile,
            duration_s,
            target_m,
            &Control::constant(u_c, duration_s),
            &settings,
            cancel,
        );
        let a_star = Control {
            t_s: report.control.t_s.clone(),
            voltage_v: report.control.voltage_v.clone(),
        };
        let from_astar = exact::solve_exact(
            model, profile, duration_s, target_m, &a_star, &settings, cancel,
        );
        if cancel.is_set() {
            return Err(PlanError::Cancelled);
        }
        let sol = [from_constant, from_astar]
            .into_iter()
            .flatten()
            .min_by(|a, b| a.sim.end.energy_j.total_cmp(&b.sim.end.energy_j))
            .ok_or_else(failed)?;
        report.exact_energy_wh = Some(sol.sim.end.energy_j / J_PER_WH);
        report.exact_control = Some(ControlReport {
            t_s: sol.control.t_s,
            voltage_v: sol.control.voltage_v,
        });
    }
    Ok(report)
}

/// Plan a request: the entry point of fleetd's `POST /v1/plans` and of the CLI.
pub fn plan(req: &PlanRequest, cancel: Cancel<'_>) -> Result<PlanReport, PlanError> {
    plan_on(req, &req.profile()?, cancel)
}

/// [`plan`] on the request's route, already parsed by the caller (fleetd parses it
/// first to bound its length, and need not parse it twice).
pub fn plan_on(
    req: &PlanRequest,
    profile: &Profile,
    cancel: Cancel<'_>,
) -> Result<PlanReport, PlanError> {
    let model = bike_model(req.bike);
    let mut r = plan_profile(
        &model,
        profile,
        req.duration_s,
        req.min_avg_speed_kmh,
        &default_settings(&model),
        req.exact,
        cancel,
    )?;
    r.bike = req.bike;
    Ok(r)
}

/// Reference cruise speed of the range estimates, m/s (the paper's 15 km/h).
pub const RANGE_SPEED_MPS: f64 = 15.0 / 3.6;

/// Range of a fleet bike, for GBFS `current_range_meters` / `max_range_meters`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RangeEstimate {
    /// Range at the bike's current SoC, m.
    pub current_range_m: f64,
    /// Range on a full battery, m.
    pub max_range_m: f64,
    /// Battery energy per metre assumed, J/m.
    pub energy_per_m_j: f64,
}

/// Usable battery energy at `soc`, J: above the sharing box's reserve, which the
/// bike never spends on assistance (DESIGN.md "Battery").
fn usable_energy_j(params: &BikeParams, soc: f64) -> f64 {
    (soc - params.battery.reserve_soc).max(0.0) * params.battery.capacity_j()
}

/// Motor-only range on the flat at `speed_mps` (steady cruise, Eq. 7 at rest
/// acceleration, battery power from Eq. 5 plus the riding load), for the bike `params`
/// at `soc`. Motor-only is the conservative reading GBFS needs: a rider who pedals only
/// extends the range. Errors on a SoC outside 0..=1, bad parameters, or a speed the bike
/// cannot hold.
pub fn range_estimate(
    params: &BikeParams,
    soc: f64,
    speed_mps: f64,
) -> Result<RangeEstimate, PlanError> {
    if !(0.0..=1.0).contains(&soc) {
        return Err(PlanError::Soc(soc));
    }
    params
        .validate()
        .map_err(|_| PlanError::Bike("BikeParams failed validation"))?;
    let model = BikeModel::from_bike_params(params);
    if !(speed_mps.is_finite() && speed_mps > 0.0) {
        return Err(PlanError::Speed(speed_mps * 3.6));
    }
    let p_w = model
        .cruise_power_w(speed_mps / model.wheel_radius_m)
        .ok_or(PlanError::Speed(speed_mps * 3.6))?;
    let per_m = p_w / speed_mps;
    Ok(RangeEstimate {
        current_range_m: usable_energy_j(params, soc) / per_m,
        max_range_m: usable_energy_j(params, 1.0) / per_m,
        energy_per_m_j: per_m,
    })
}

/// Range along a planned route: the usable energy at `soc` divided by the plan's net
/// energy per metre; `None` when the plan gains energy (a downhill route: the range is
/// then limited by the route, not the battery).
pub fn range_along_plan_m(params: &BikeParams, soc: f64, plan: &PlanReport) -> Option<f64> {
    let per_m = plan.energy_wh * J_PER_WH / plan.distance_m;
    (per_m > 0.0).then(|| usable_energy_j(params, soc.clamp(0.0, 1.0)) / per_m)
}

#[cfg(test)]
mod tests;
