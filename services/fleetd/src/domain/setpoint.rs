//! The ride's set-point: the only module of fleetd that calls ems-core for
//! set-points, ranges and profiles, so the physics stays in ems-core.
//!
//! Used from ems-core: [`compute_setpoint`] (P̄_goal with the per-bike
//! correction, SoC₀(t), the initial u from Algorithm 1, the regulator gains),
//! the default profile per rider type ([`Profile::default_for`]), the profile
//! EMA ([`Profile::ema_update`]), the fleet goal and the fleet bike's parameters.
//!
//! A reservation's route shapes the set-point through [`route_terrain`] (ems-core's
//! planner module simulates the fleet bike over the route) and ems-core's
//! [`PlannedRoute`]. Ranges come from ems-core's range estimate ([`assisted_range_m`]).
//!
//! The series-hybrid (chainless) bike is the second vehicle type ([`BikeType`]):
//! its set-point is ems-core's [`SeriesSetpoint`] ([`series_ride_setpoint`]),
//! its battery ems-core's [`SeriesParams::default`] ([`Bikes`] holds both bikes'
//! parameters and answers the per-type capacity and range).

use ems_core::ems::assist::{ControlBounds, CurveParams, DEFAULT_U0};
use ems_core::ems::power_loop::PowerModel;
use ems_core::ems::profile::{PROFILE_GAMMA, Profile};
use ems_core::ems::setpoint::{PlannedRoute, RideSetpoint, SetpointInput, compute_setpoint};
use ems_core::fleet::{BikeCorrection, CorrectedGoal, FleetStats};
use ems_core::params::BikeParams;
use ems_core::plan::{BikeModel, Cancel, exact};
use ems_core::rider::RiderType;
use ems_core::series::SeriesParams;
use ems_core::series::setpoint::{SeriesSetpoint, SeriesSetpointInput, compute_series_setpoint};
use serde::{Deserialize, Serialize};

use super::Invalid;
use super::rental::Route;

/// The two vehicle types fleetd serves (the `bike_type` column and member).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BikeType {
    /// The shared e-bike of the CS paper (chain, hub motor): ems-core's `ems`.
    Parallel,
    /// The series-hybrid (chainless) bike of the series paper: ems-core's `series`.
    Series,
}

impl BikeType {
    /// Storage and wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Parallel => "parallel",
            Self::Series => "series",
        }
    }

    /// Parse a stored or requested name (`field` names it in the refusal).
    pub fn parse(field: &str, name: &str) -> Result<Self, Invalid> {
        match name {
            "parallel" => Ok(Self::Parallel),
            "series" => Ok(Self::Series),
            _ => Err(Invalid::new(field, "must be parallel or series")),
        }
    }

    /// The type of a stored bike row. The column is written only through
    /// [`BikeType::parse`], so anything else is a parallel bike of an older
    /// schema's default (the column's default is `parallel`).
    pub fn of_row(name: &str) -> Self {
        Self::parse("bike_type", name).unwrap_or(Self::Parallel)
    }
}

/// The parameters of both vehicle types, as fleetd uses them per bike.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bikes {
    /// The parallel (fleet) bike.
    pub parallel: BikeParams,
    /// The series-hybrid bike (`SeriesParams::default()`, the protocol's).
    pub series: SeriesParams,
}

impl Bikes {
    /// Both bikes from the parallel bike's parameters and ems-core's series default.
    pub fn new(parallel: BikeParams) -> Self {
        Self {
            parallel,
            series: SeriesParams::default(),
        }
    }

    /// The battery's energy from empty to full, Wh, of a bike of type `t`: every
    /// per-bike use of "capacity" (SoC → Wh: the per-bike correction's E, idle
    /// drain, the lock report's energy ranges) takes this.
    ///
    /// Parallel: the fixed-voltage 36 V battery, `battery.capacity_wh` (160 Wh).
    /// Series: Q_b·v_oc(0.5) = 10 Ah × 39.5 V = 395 Wh. Why v_oc at half charge:
    /// v_oc = 5·SoC + 37 V is linear in SoC, so the open-circuit energy from
    /// SoC 0 to 1, Q_b·∫v_oc dSoC, is exactly Q_b·v_oc(0.5); a SoC change ΔSoC
    /// is then ΔSoC·395 Wh within ±1.3 % (v_oc runs 37–42 V) wherever it happens.
    /// (ems-core's [`compute_series_setpoint`] converts the goal with v_oc at the
    /// bike's own SoC; the difference is that same ±1.3 %.)
    pub fn capacity_wh(&self, t: BikeType) -> f64 {
        match t {
            BikeType::Parallel => self.parallel.battery.capacity_wh,
            BikeType::Series => series_capacity_wh(&self.series),
        }
    }

    /// Whether a bike of type `t` at `soc` assists its rider (see [`assists`]).
    /// A series bike has no pedal-to-wheel path: its motor always drives the
    /// wheel, and its EMS keeps the SoC within [soc_min, soc_max] by asking
    /// more of the generator, so it "assists" at any SoC above its soc_min.
    pub fn assists(&self, t: BikeType, soc: f64) -> bool {
        match t {
            BikeType::Parallel => assists(soc, &self.parallel),
            BikeType::Series => soc > self.series.soc_min,
        }
    }

    /// The range of a bike of type `t` at `soc`, m (see [`assisted_range_m`]
    /// and [`series_range_m`]).
    pub fn range_m(&self, t: BikeType, soc: f64) -> Option<f64> {
        match t {
            BikeType::Parallel => assisted_range_m(soc, &self.parallel),
            BikeType::Series => series_range_m(soc, &self.series),
        }
    }

    /// The per-bike goal of a bike of type `t` (see [`bike_goal`]): the same
    /// fleet goal and correction for both types, with each battery's energy as E.
    pub fn goal(
        &self,
        t: BikeType,
        soc: f64,
        stats: FleetStats,
        correction: &BikeCorrection,
    ) -> Result<CorrectedGoal, Invalid> {
        Ok(correction.apply(&stats, soc, self.capacity_wh(t))?)
    }
}

/// The series battery's energy from empty to full, Wh: ems-core's
/// Q_b·v_oc(0.5) (see [`Bikes::capacity_wh`] for why that energy).
pub fn series_capacity_wh(p: &SeriesParams) -> f64 {
    p.energy_between_j(0.0, 1.0) / 3600.0
}

/// The range of a series bike at `soc`, m, quoted as the parallel bike's is
/// (flat road, [`RANGE_SPEED_MPS`], the rider putting nothing in): ems-core's
/// [`SeriesParams::range_m`].
pub fn series_range_m(soc: f64, p: &SeriesParams) -> Option<f64> {
    p.range_m(soc, RANGE_SPEED_MPS)
}

/// What the series set-point takes from a reservation's route (see
/// [`series_ride_setpoint`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SeriesRoute {
    /// T̂, the route's expected duration, s.
    pub duration_s: f64,
    /// d̂, the route's distance, m.
    pub distance_m: f64,
    /// Grades every `step_m` over 0..d̂, rad (empty: the route gave no elevations).
    pub slope_rad: Vec<f64>,
    /// Cell length of `slope_rad`, m.
    pub step_m: f64,
}

/// Target cell length of a route's grades for the series reference, m. The
/// reference is the integral of the planned battery power, so it is smooth:
/// 50 m resolves any hill it responds to, keeps a 5 km route (the
/// PLAN_MAX_DISTANCE_M default) at 100 cells, and averages the jitter of
/// GPS elevations over a few track points.
pub const SERIES_GRADE_STEP_M: f64 = 50.0;

/// The series set-point's view of a route: its duration and distance, and the
/// grades of its elevation profile (points or GPX, read by the planner's own
/// profile code) resampled to cells of about [`SERIES_GRADE_STEP_M`] over the
/// route's distance d̂: cell i's grade is atan of the altitude change across
/// it (z(s) of ems-core's profile, flat beyond its end: [`Route::validate`]
/// allows a stated distance slightly longer than the track). Cells of equal
/// length exactly span d̂, so the reference ends at d̂.
pub fn series_route(route: &Route) -> Result<SeriesRoute, Invalid> {
    let d = route.distance_m;
    let (slope_rad, step_m) = match route.profile()? {
        None => (Vec::new(), 0.0),
        Some(profile) => {
            let cells = (d / SERIES_GRADE_STEP_M).ceil().max(1.0);
            if !cells.is_finite() || cells > 1e6 {
                return Err(Invalid::new("route.distance_m", "too long to plan"));
            }
            let cells = cells as usize;
            let step = d / cells as f64;
            let slopes = (0..cells)
                .map(|i| {
                    let dz = profile.z((i + 1) as f64 * step) - profile.z(i as f64 * step);
                    (dz / step).atan()
                })
                .collect();
            (slopes, step)
        }
    };
    Ok(SeriesRoute {
        duration_s: route.expected_duration_s,
        distance_m: d,
        slope_rad,
        step_m,
    })
}

/// Compute the set-point of a series-bike ride on a bike at `soc`
/// (ems-core's [`compute_series_setpoint`]).
///
/// - P̄_goal,i: the per-bike corrected fleet goal a parallel bike at this SoC
///   would get ([`Bikes::goal`]), with the series battery's energy as E.
/// - T̂: the route's expected duration, else the fleet's mean ride time (as
///   the parallel set-point takes it).
/// - d̂: the route's distance, else T̂ × the rider's ψ cruise speed mean
///   (`cruise_speed_mean_mps`). Cruise speed is above the average speed of a
///   ride (starts, stops and slow stretches lower the average), so d̂ is long:
///   the reference ramps to its ΔSoC over more distance than the ride covers,
///   and its target would be held beyond the real end. Why that is the safe
///   side: the slope of the reference (SoC per metre) is the gentler one, so
///   the bike never asks the rider (a charging goal) or the battery (a
///   spending one) for more per metre than the goal needs; the ride ends a
///   little short of the full ΔSoC, and that shortfall is in the SoC the bike
///   reports at lock, which the next ride's per-bike correction sees and
///   makes up. A short d̂ would instead ask the whole ΔSoC over part of the
///   ride: a steeper effort than planned, then nothing. A ψ cruise
///   speed of zero (a sanitised or very short profile) falls
///   back to 15 km/h, [`RANGE_SPEED_MPS`].
/// - Grades: the route's elevations ([`series_route`]), else none (ems-core
///   plans a flat route, `elevation_known` false).
///
/// Every refusal of ems-core (a grade over its 0.5 rad, a duration it
/// rejects) is an [`Invalid`] naming ems-core's field: a 422, never a panic.
pub fn series_ride_setpoint(
    bikes: &Bikes,
    profile: Profile,
    soc: f64,
    stats: FleetStats,
    correction: &BikeCorrection,
    route: Option<&SeriesRoute>,
) -> Result<SeriesSetpoint, Invalid> {
    let goal = bikes.goal(BikeType::Series, soc, stats, correction)?;
    let duration_s = route.map_or(stats.mean_ride_s, |r| r.duration_s);
    let cruise = if profile.cruise_speed_mean_mps.is_finite() && profile.cruise_speed_mean_mps > 0.0
    {
        profile.cruise_speed_mean_mps
    } else {
        RANGE_SPEED_MPS
    };
    let distance_m = route.map_or(duration_s * cruise, |r| r.distance_m);
    let (slope_rad, step_m): (&[f64], f64) = route.map_or((&[], 0.0), |r| (&r.slope_rad, r.step_m));
    Ok(compute_series_setpoint(&SeriesSetpointInput {
        params: bikes.series,
        soc,
        power_goal_w: goal.power_goal_w,
        duration_s,
        distance_m,
        slope_rad,
        step_m,
    })?)
}

/// What a reservation's set-point depends on that the reservation's
/// transaction reads: the bike's SoC and type and the rider's stored ψ and
/// type. Everything else it takes (the fleet statistics, the per-bike
/// correction, the route) is fixed before the transaction
/// ([`ReservationSetpoint`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReserveRead<'a> {
    /// The bike's last SoC.
    pub soc: f64,
    /// The bike's type (`parallel` or `series`): which set-point it runs.
    pub bike_type: &'a str,
    /// The rider's stored ψ, JSON (none before their first ride).
    pub psi: Option<&'a str>,
    /// The rider's type name, if they gave one.
    pub rider_type: Option<&'a str>,
}

/// Everything a reservation's set-point takes besides its [`ReserveRead`]:
/// fixed before the transaction, so the set-point JSON is a function of the
/// read alone ([`ReservationSetpoint::json`]), the same whether it runs
/// before the transaction or inside it.
#[derive(Debug, Clone, PartialEq)]
pub struct ReservationSetpoint {
    /// Both vehicle types' parameters.
    pub bikes: Bikes,
    /// The per-bike correction of the fleet goal.
    pub correction: BikeCorrection,
    /// The fleet statistics (read once, before the transaction).
    pub stats: FleetStats,
    /// A parallel bike's terrain term of the route, if the reservation gave
    /// one (computed before the transaction for every bike that may be parallel).
    pub terrain: Option<RouteTerrain>,
    /// A series bike's view of the route, if the reservation gave one.
    pub series_route: Option<SeriesRoute>,
}

impl ReservationSetpoint {
    /// The set-point JSON of a ride on the bike and for the rider `read`
    /// describes: the rider's ψ (or their type's default), then the
    /// parallel ([`ride_setpoint`]) or series ([`series_ride_setpoint`])
    /// set-point by the bike's type. A stored ψ that does not parse is
    /// treated as none (the type's default), as before a first ride.
    pub fn json(&self, read: ReserveRead<'_>) -> Result<String, Invalid> {
        let stored: Option<Profile> = read.psi.and_then(|p| serde_json::from_str(p).ok());
        let profile = profile_or_default(stored.as_ref(), rider_type(read.rider_type)?);
        Ok(match BikeType::of_row(read.bike_type) {
            BikeType::Parallel => {
                // A parallel bike with a routed reservation always has its
                // terrain (computed for every parallel or unknown bike).
                let sp = ride_setpoint(
                    profile,
                    read.soc,
                    self.stats,
                    &self.correction,
                    &self.bikes.parallel,
                    self.terrain.as_ref(),
                )?;
                serde_json::to_string(&sp).expect("a set-point serialises")
            }
            BikeType::Series => {
                let sp = series_ride_setpoint(
                    &self.bikes,
                    profile,
                    read.soc,
                    self.stats,
                    &self.correction,
                    self.series_route.as_ref(),
                )?;
                serde_json::to_string(&sp).expect("a set-point serialises")
            }
        })
    }
}

/// A reservation's set-point computed before its transaction, with the
/// [`ReserveRead`] it was computed from (read outside the transaction).
///
/// Why: a series bike's set-point is ems-core's reference generation and φ
/// fit, which cost 0.3–0.4 ms for a city ride and milliseconds on the
/// longest routes; computed inside the transaction they held the database's
/// writer (SQLite has one) all that time. The
/// transaction reads again and takes this one only if it reads the same
/// ([`precomputed_or`]); the result, refusals included, is then exactly what
/// it would have computed itself, because [`ReservationSetpoint::json`] is a
/// function of the read alone.
#[derive(Debug, Clone, PartialEq)]
pub struct Precomputed {
    soc: f64,
    bike_type: String,
    psi: Option<String>,
    rider_type: Option<String>,
    setpoint_json: Result<String, Invalid>,
}

impl Precomputed {
    /// `setpoint_json`, what [`ReservationSetpoint::json`] gave on `read`.
    pub fn new(read: ReserveRead<'_>, setpoint_json: Result<String, Invalid>) -> Self {
        Self {
            soc: read.soc,
            bike_type: read.bike_type.to_owned(),
            psi: read.psi.map(str::to_owned),
            rider_type: read.rider_type.map(str::to_owned),
            setpoint_json,
        }
    }

    /// Whether `read` is the read this was computed from: the same SoC bit
    /// for bit (the set-point is a deterministic function of it, and a SoC
    /// the transaction reads from the same column is the same bits unless a
    /// report changed it), the same texts.
    pub fn computed_from(&self, read: &ReserveRead<'_>) -> bool {
        self.soc.to_bits() == read.soc.to_bits()
            && self.bike_type == read.bike_type
            && self.psi.as_deref() == read.psi
            && self.rider_type.as_deref() == read.rider_type
    }
}

/// The set-point JSON of a reservation whose transaction read `read`: the
/// precomputed one if it was computed from that same read, else
/// `compute(read)` (nothing was precomputed, or a report changed the SoC, or
/// a ride's lock changed ψ, between the two reads: rare, and then correct).
pub fn precomputed_or(
    pre: Option<Precomputed>,
    read: ReserveRead<'_>,
    compute: impl FnOnce(ReserveRead<'_>) -> Result<String, Invalid>,
) -> Result<String, Invalid> {
    match pre {
        Some(pre) if pre.computed_from(&read) => pre.setpoint_json,
        _ => compute(read),
    }
}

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

/// What a reservation's route tells the set-point that the rider's habits do not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RouteTerrain {
    /// Expected ride time, s (the route's `expected_duration_s`).
    pub duration_s: f64,
    /// Battery energy the route's terrain costs beyond a flat road of the same
    /// length ridden in the same time, J (negative: the route descends overall).
    pub terrain_energy_j: f64,
}

/// The terrain term of a route: the energy its elevation profile adds to a flat ride.
///
/// Why this and not the planner's optimum as the route energy: the set-point's
/// power model (CS paper Eq. 12) already predicts a ride's battery power at the
/// nominal control u₀ from the rider's ψ, which was learnt on that rider's
/// usual rides; what a route adds is how *its* hills differ from that. ems-core's
/// [`PlannedRoute`] asks for the route's energy at u₀, and turns it into a
/// constant offset of the model, offset = E_route/T − P_model(u₀). So we give it
/// E_route = P_model(u₀)·T + ΔE_terrain, which makes the offset exactly ΔE/T:
/// the average power of the hills, nothing else.
///
/// ΔE_terrain is measured on the fleet bike's model ([`BikeModel::from_bike_params`],
/// A* paper Section 2) with the A* paper's best constant voltage (Eq. 16,
/// [`exact::best_constant`]): the smallest steady motor voltage that covers the
/// route's distance in its expected time, once on the route and once on a flat
/// road of the same length; the difference is the climbing less what the
/// descents regenerate. Aerodynamic, rolling and acceleration losses at that
/// pace cancel in the difference. A steady voltage is the closer picture of an
/// assist controller than the planner's minimum-energy schedule, and it costs a
/// bisection of simulations instead of an A* search. The bike model is
/// motor-only, so ΔE is an upper bound of the battery's share of the climb (the
/// rider pedals part of it): the set-point errs toward keeping charge on hilly
/// routes, and the SoC loop corrects it during the ride. ems-core clamps the
/// offset to ±500 W.
///
/// A route without elevations (distance and duration only) has no terrain term:
/// it sets the expected duration and nothing else.
///
/// `cancel` stops the bisections (the request is gone); the answer is then an
/// `Invalid` that says so, which nobody reads.
pub fn route_terrain(
    route: &Route,
    bike: &BikeParams,
    cancel: Cancel<'_>,
) -> Result<RouteTerrain, Invalid> {
    let duration_s = route.expected_duration_s;
    let Some(profile) = route.profile()? else {
        return Ok(RouteTerrain {
            duration_s,
            terrain_energy_j: 0.0,
        });
    };
    let model = BikeModel::from_bike_params(bike);
    let length_m = profile.length_m();
    let target_m = route.distance_m.min(length_m);
    let flat = ems_core::plan::Profile::new(vec![0.0, length_m], vec![0.0, 0.0])
        .map_err(|e| Invalid::new("route", e.to_string()))?;
    let too_fast = || {
        if cancel.is_set() {
            return Invalid::new("route", "the plan was cancelled before it finished");
        }
        Invalid::new(
            "route.expected_duration_s",
            format!(
                "the fleet bike cannot cover {target_m:.0} m of this route in {duration_s} s \
                 even at full assistance"
            ),
        )
    };
    let (_, on_route) = exact::best_constant(&model, &profile, duration_s, target_m, cancel)
        .ok_or_else(too_fast)?;
    let (_, on_flat) =
        exact::best_constant(&model, &flat, duration_s, target_m, cancel).ok_or_else(too_fast)?;
    Ok(RouteTerrain {
        duration_s,
        terrain_energy_j: on_route.end.energy_j - on_flat.end.energy_j,
    })
}

/// The [`PlannedRoute`] ems-core needs: the route's energy at u₀ as the
/// rider's power model predicts it, plus the terrain term (see [`route_terrain`]).
pub fn planned_route(profile: Profile, bike: &BikeParams, terrain: &RouteTerrain) -> PlannedRoute {
    let u0 = ControlBounds::default().clamp(DEFAULT_U0);
    let habits_w = PowerModel::new(profile, bike, &CurveParams::default()).average_power_w(&u0);
    PlannedRoute {
        duration_s: terrain.duration_s,
        battery_energy_wh: (habits_w * terrain.duration_s + terrain.terrain_energy_j)
            / ems_core::plan::J_PER_WH,
    }
}

/// Compute the set-point of a ride on a bike at `soc` (ems-core's [`compute_setpoint`]),
/// shaped by the route's terrain when the reservation gave one.
pub fn ride_setpoint(
    profile: Profile,
    soc: f64,
    stats: FleetStats,
    correction: &BikeCorrection,
    bike: &BikeParams,
    route: Option<&RouteTerrain>,
) -> Result<RideSetpoint, Invalid> {
    Ok(compute_setpoint(&SetpointInput {
        profile,
        soc,
        stats,
        correction: *correction,
        params: *bike,
        route: route.map(|t| planned_route(profile, bike, t)),
    })?)
}

/// The per-bike goal alone of a parallel bike (E = its 160 Wh); per type,
/// [`Bikes::goal`] (the nearby list's "assistance to expect" uses that).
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

/// The rider's new ψ after a ride of `duration_s`: Eq. (17) with γ from
/// ems-core, from their stored ψ or, on a first ride, from the default of
/// their type. A ride shorter than ems-core's `MIN_PROFILED_RIDE_S` leaves it
/// as it was, whatever ψ_j the bike sent (a bike with older software may
/// still send one).
pub fn updated_profile(
    old: Option<&Profile>,
    rider: RiderType,
    ride: &Profile,
    duration_s: f64,
) -> Profile {
    let old = profile_or_default(old, rider);
    if duration_s < ems_core::ems::profile::MIN_PROFILED_RIDE_S {
        return old;
    }
    old.ema_update(ride, PROFILE_GAMMA)
}

/// Fleet statistics with ems-core's idle load of the fleet bike.
///
/// One fleet goal P̄_goal for a mixed fleet: the idle load is the sharing
/// box's electronics (0.3 W), the same on either drivetrain, and ν and t̄_ride
/// are the fleet's; each bike's battery enters only through the per-bike
/// correction ([`Bikes::goal`]) and the conversion to SoC. A series model with
/// its own idle load would need its own statistics; ems-core's `SeriesParams`
/// has none.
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
    use crate::domain::rental::ElevationPoint;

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

    fn route(points: &[(f64, f64)]) -> Route {
        Route {
            distance_m: points.last().unwrap().0,
            expected_duration_s: 300.0,
            elevation: Some(
                points
                    .iter()
                    .map(|&(s_m, z_m)| ElevationPoint { s_m, z_m })
                    .collect(),
            ),
            gpx: None,
        }
    }

    fn routed(terrain: &RouteTerrain) -> RideSetpoint {
        let bike = BikeParams::default();
        ride_setpoint(
            profile_or_default(None, RiderType::Fit),
            0.6,
            default_stats(&bike),
            &BikeCorrection::default(),
            &bike,
            Some(terrain),
        )
        .unwrap()
    }

    #[test]
    fn a_climbing_route_gets_less_assistance_than_a_flat_one() {
        let bike = BikeParams::default();
        // 1 km in 5 min (12 km/h): flat, and a 4 % climb of 40 m.
        let flat = route_terrain(
            &route(&[(0.0, 100.0), (500.0, 100.0), (1000.0, 100.0)]),
            &bike,
            Cancel::NEVER,
        )
        .unwrap();
        let hilly = route_terrain(
            &route(&[(0.0, 100.0), (500.0, 120.0), (1000.0, 140.0)]),
            &bike,
            Cancel::NEVER,
        )
        .unwrap();
        let down = route_terrain(
            &route(&[(0.0, 140.0), (500.0, 120.0), (1000.0, 100.0)]),
            &bike,
            Cancel::NEVER,
        )
        .unwrap();
        assert_eq!(
            flat.terrain_energy_j, 0.0,
            "a flat route adds nothing to the habits"
        );
        // At least the potential energy of 40 m for the bike alone reaches the wheel.
        let climb_j = BikeModel::from_bike_params(&bike).mass_kg * 9.81 * 40.0;
        assert!(
            hilly.terrain_energy_j > 0.5 * climb_j,
            "{hilly:?} vs {climb_j} J"
        );
        assert!(down.terrain_energy_j < 0.0, "{down:?}");
        let (f, h, d) = (routed(&flat), routed(&hilly), routed(&down));
        // The documented direction: the model expects the hills to cost charge…
        assert!(f.model_offset_w.abs() < 1e-9, "{}", f.model_offset_w);
        assert!(
            (h.model_offset_w - hilly.terrain_energy_j / 300.0).abs() < 1e-6,
            "offset = ΔE/T"
        );
        assert!(d.model_offset_w < 0.0);
        // …so Algorithm 1 starts the climb saving more than the flat ride to meet
        // the same goal: no more start assistance (u2) or uphill share (u3), no
        // less cruise regeneration (u1 scale, u4 cut-off lower = regenerates at
        // more speeds); and the descent the other way round.
        let saves_more = |a: &RideSetpoint, b: &RideSetpoint| {
            let (a, b) = (a.initial_u, b.initial_u);
            a[0] >= b[0] && a[1] <= b[1] && a[2] <= b[2] && a[3] <= b[3] && a != b
        };
        assert!(saves_more(&h, &f), "{:?} vs {:?}", h.initial_u, f.initial_u);
        // The descent spends more: no less assistance at starts and climbs, no more
        // cruise regeneration (u1 may go below 0, cruise assistance; u4 then sets
        // where that assistance starts, so its direction flips and is not compared).
        let (fu, du) = (f.initial_u, d.initial_u);
        assert!(
            du[0] <= fu[0] && du[1] >= fu[1] && du[2] >= fu[2],
            "{du:?} vs {fu:?}"
        );

        assert_eq!(
            h.goal, f.goal,
            "the goal is the fleet's; only the model moves"
        );
        assert_eq!(h.expected_duration_s, 300.0);
    }

    #[test]
    fn a_route_too_fast_for_the_bike_is_refused() {
        let bike = BikeParams::default();
        let mut r = route(&[(0.0, 100.0), (5000.0, 100.0)]);
        r.expected_duration_s = 60.0; // 300 km/h
        assert_eq!(
            route_terrain(&r, &bike, Cancel::NEVER).unwrap_err().field,
            "route.expected_duration_s"
        );
        // Without elevations only the duration matters.
        r.elevation = None;
        assert_eq!(
            route_terrain(&r, &bike, Cancel::NEVER)
                .unwrap()
                .terrain_energy_j,
            0.0
        );
    }

    #[test]
    fn impossible_stats_are_rejected_not_used() {
        let bike = BikeParams::default();
        let bad = fleet_stats(1000.0, 3600.0, &bike);
        let p = profile_or_default(None, RiderType::Fit);
        assert!(ride_setpoint(p, 0.5, bad, &BikeCorrection::default(), &bike, None).is_err());
    }

    #[test]
    fn a_ride_too_short_to_profile_leaves_the_riders_psi_as_it_was() {
        let mut psi = crate::domain::rental::tests_support::psi();
        psi.cruise_speed_mean_mps = 0.0; // what a 20 s ride without cruise gives
        let d = Profile::default_for(RiderType::Fit);
        assert_eq!(updated_profile(None, RiderType::Fit, &psi, 20.0), d);
        let stored = d.ema_update(&crate::domain::rental::tests_support::psi(), PROFILE_GAMMA);
        assert_eq!(
            updated_profile(Some(&stored), RiderType::Fit, &psi, 20.0),
            stored
        );
        assert_ne!(
            updated_profile(Some(&stored), RiderType::Fit, &psi, 600.0),
            stored
        );
    }

    fn series_plan() -> ReservationSetpoint {
        let bike = BikeParams::default();
        ReservationSetpoint {
            bikes: Bikes::new(bike),
            correction: BikeCorrection::default(),
            stats: default_stats(&bike),
            terrain: None,
            series_route: None,
        }
    }

    const PSI: &str = "{\"not\": \"a profile\"}";

    fn read(soc: f64) -> ReserveRead<'static> {
        ReserveRead {
            soc,
            bike_type: "series",
            psi: Some(PSI),
            rider_type: Some("athletic"),
        }
    }

    /// `precomputed_or` with `pre` computed on `pre_read` (its JSON marked
    /// so it cannot be mistaken for one computed now) and the transaction
    /// reading `tx_read`: the answer, and whether it computed.
    fn decide(pre_read: ReserveRead<'_>, tx_read: ReserveRead<'_>) -> (String, bool) {
        let pre = Precomputed::new(pre_read, Ok("precomputed".to_owned()));
        let mut computed = false;
        let got = precomputed_or(Some(pre), tx_read, |r| {
            computed = true;
            series_plan().json(r)
        })
        .unwrap();
        (got, computed)
    }

    #[test]
    fn the_precomputed_setpoint_is_used_when_the_transaction_reads_the_same() {
        assert_eq!(
            decide(read(0.6), read(0.6)),
            ("precomputed".to_owned(), false)
        );
        let none = ReserveRead {
            psi: None,
            rider_type: None,
            ..read(0.6)
        };
        assert_eq!(decide(none, none), ("precomputed".to_owned(), false));
        // Its refusal too: the transaction would have refused the same way.
        let refused = Precomputed::new(read(0.6), Err(Invalid::new("x", "refused")));
        assert_eq!(
            precomputed_or(Some(refused), read(0.6), |_| panic!("not computed again")),
            Err(Invalid::new("x", "refused"))
        );
    }

    #[test]
    fn a_setpoint_is_computed_in_the_transaction_when_its_read_differs() {
        let inline = |r: ReserveRead<'_>| (series_plan().json(r).unwrap(), true);
        // The race the check is for: a report moved the SoC between the reads,
        // by as little as one ulp.
        let moved = read(0.6_f64.next_up());
        assert_eq!(decide(read(0.6), moved), inline(moved));
        assert_eq!(decide(read(0.6), read(0.4)), inline(read(0.4)));
        // A lock changed ψ, or the rider's type, or (never in practice) the
        // bike's type.
        let others = [
            ReserveRead {
                psi: Some("{}"),
                ..read(0.6)
            },
            ReserveRead {
                psi: None,
                ..read(0.6)
            },
            ReserveRead {
                rider_type: Some("fit"),
                ..read(0.6)
            },
            ReserveRead {
                rider_type: None,
                ..read(0.6)
            },
            ReserveRead {
                bike_type: "parallel",
                ..read(0.6)
            },
        ];
        for r in others {
            assert_eq!(decide(read(0.6), r), inline(r), "{r:?}");
        }
        // Nothing precomputed.
        assert_eq!(
            precomputed_or(None, read(0.6), |r| series_plan().json(r)),
            series_plan().json(read(0.6))
        );
        // And the stale one would have been wrong: the set-point moves with the SoC.
        assert_ne!(inline(read(0.6)), inline(read(0.4)));
    }

    #[test]
    fn a_reservation_setpoint_is_the_one_of_its_bikes_type() {
        let plan = series_plan();
        let profile = Profile::default_for(RiderType::Athletic);
        let series: SeriesSetpoint = serde_json::from_str(&plan.json(read(0.6)).unwrap()).unwrap();
        assert_eq!(
            series,
            series_ride_setpoint(
                &plan.bikes,
                profile,
                0.6,
                plan.stats,
                &plan.correction,
                None
            )
            .unwrap()
        );
        let parallel: RideSetpoint = serde_json::from_str(
            &plan
                .json(ReserveRead {
                    bike_type: "parallel",
                    ..read(0.6)
                })
                .unwrap(),
        )
        .unwrap();
        assert_eq!(
            parallel.profile, profile,
            "ψ unreadable: the type's default"
        );
        assert_eq!(
            plan.json(ReserveRead {
                rider_type: Some("couch"),
                ..read(0.6)
            })
            .unwrap_err()
            .field,
            "rider_type"
        );
    }

    #[test]
    fn first_ride_blends_into_the_type_default() {
        let psi = crate::domain::rental::tests_support::psi();
        let d = Profile::default_for(RiderType::Athletic);
        assert_eq!(
            updated_profile(None, RiderType::Athletic, &psi, 1200.0),
            d.ema_update(&psi, PROFILE_GAMMA)
        );
        assert_eq!(rider_type(Some("sedentary")).unwrap(), RiderType::Sedentary);
        assert!(rider_type(Some("couch")).is_err());
    }
}
