//! The ride set-point: what fleetd computes at reservation and the bike
//! receives at unlock (DESIGN.md, "A rental, step by step").
//!
//! [`compute_setpoint`] runs on the server: from the rider's profile ψ, the
//! bike's SoC, the fleet statistics and the per-bike correction it computes
//! the ride's power goal P̄_goal,i, the SoC reference SoC₀(t), the initial
//! control vector ū (Algorithm 1) and the regulator gains (Eq. 16). The
//! result, [`RideSetpoint`], is a versioned serde wire type; the bike builds
//! its EMS from it with [`crate::ems::Ems::from_setpoint`].
//!
//! JSON shape (version 1), every value in SI units or as a fraction:
//! `{"version":1,"goal":{...},"soc_reference":{...},"expected_duration_s":..,
//!  "initial_u":[u1,u2,u3,u4_mps],"bounds":{...},"init":{...},"gains":{...},
//!  "soc_gains":{...},"model_offset_w":..,"profile":{...}}`.

use crate::ParamError;
use crate::ems::assist::{ControlBounds, CurveParams, DEFAULT_U0};
use crate::ems::power_loop::{
    DEFAULT_CROSSOVER_RAD_PER_S, DEFAULT_FILTER_POLE_RAD_PER_S, InitResult, PowerModel,
    RegulatorGains, initialize,
};
use crate::ems::profile::Profile;
use crate::ems::soc_loop::SocLoopGains;
use crate::error::check_range;
use crate::fleet::{BikeCorrection, CorrectedGoal, FleetStats, SocReference};
use crate::motor::Motor;
use crate::params::BikeParams;
use serde::{Deserialize, Serialize};

/// Version of the serialised [`RideSetpoint`]. Bump on any change of meaning.
pub const SETPOINT_VERSION: u32 = 1;

/// A planned route, when the rider gave a destination at reservation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannedRoute {
    /// Expected ride duration, s.
    pub duration_s: f64,
    /// Battery energy the route is expected to need with the nominal control u₀,
    /// Wh (positive discharging; e.g. from the route planner).
    pub battery_energy_wh: f64,
}

/// Everything the set-point depends on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SetpointInput {
    /// The rider's profile ψ (or the default for a new rider).
    pub profile: Profile,
    /// The bike's last reported SoC, fraction.
    pub soc: f64,
    /// Fleet statistics (ν, t̄_ride, P_idle).
    pub stats: FleetStats,
    /// The per-bike correction in force.
    pub correction: BikeCorrection,
    /// The bike's parameters.
    pub params: BikeParams,
    /// The planned route, if any.
    pub route: Option<PlannedRoute>,
}

impl SetpointInput {
    /// A set-point request for `profile` at `soc` on the defaults: the
    /// default fleet statistics (ν = 3, 20-minute rides, 0.3 W idle), the
    /// default per-bike correction (K = 0.25 towards SoC 0.6, see
    /// [`BikeCorrection`]), the default bike and no planned route. What a
    /// new fleet asks for before it has statistics of its own; override a
    /// field with struct update syntax.
    pub fn new(profile: Profile, soc: f64) -> Self {
        Self {
            profile,
            soc,
            stats: FleetStats::default(),
            correction: BikeCorrection::default(),
            params: BikeParams::default(),
            route: None,
        }
    }
}

/// The ride set-point sent to the bike at unlock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RideSetpoint {
    /// Must equal [`SETPOINT_VERSION`].
    pub version: u32,
    /// P̄_goal with the per-bike correction and its terms, W.
    pub goal: CorrectedGoal,
    /// SoC₀(t) of this ride.
    pub soc_reference: SocReference,
    /// Expected ride duration, s (the route's if given, else the fleet mean).
    pub expected_duration_s: f64,
    /// Initial control vector ū = [u1, u2, u3, u4 (m/s)] from Algorithm 1.
    pub initial_u: [f64; 4],
    /// Bounds of u.
    pub bounds: ControlBounds,
    /// Algorithm 1's details (priority, saturations, model power).
    pub init: InitResult,
    /// Daisy-chain regulator gains (Eq. 16).
    pub gains: RegulatorGains,
    /// SoC-loop gains.
    pub soc_gains: SocLoopGains,
    /// Constant correction of the power model from the planned route, W (0 without a route).
    pub model_offset_w: f64,
    /// The profile ψ the set-point was computed from.
    pub profile: Profile,
}

impl RideSetpoint {
    /// Check the version and every number (a bike must not run on a corrupt set-point).
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.version != SETPOINT_VERSION {
            return Err(ParamError::Inconsistent {
                field: "setpoint.version",
                reason: "unsupported set-point version",
            });
        }
        self.profile.validate()?;
        self.bounds.validate()?;
        check_range(
            "setpoint.goal.power_goal_w",
            self.goal.power_goal_w,
            -1000.0,
            1000.0,
        )?;
        check_range(
            "setpoint.soc_reference.soc_init",
            self.soc_reference.soc_init,
            0.0,
            1.0,
        )?;
        check_range(
            "setpoint.soc_reference.cap_soc",
            self.soc_reference.cap_soc,
            0.0,
            1.0,
        )?;
        check_range(
            "setpoint.soc_reference.power_goal_w",
            self.soc_reference.power_goal_w,
            -1000.0,
            1000.0,
        )?;
        check_range(
            "setpoint.soc_reference.capacity_wh",
            self.soc_reference.capacity_wh,
            1.0,
            10_000.0,
        )?;
        check_range(
            "setpoint.expected_duration_s",
            self.expected_duration_s,
            1.0,
            86_400.0,
        )?;
        for k in 0..4 {
            check_range(
                "setpoint.initial_u",
                self.initial_u[k],
                self.bounds.lower[k],
                self.bounds.upper[k],
            )?;
            check_range("setpoint.gains.alpha_w", self.gains.alpha_w[k], -1e4, 1e4)?;
            check_range(
                "setpoint.gains.integral_gain",
                self.gains.integral_gain[k],
                -1e4,
                1e4,
            )?;
            if self.gains.priority[k] > 3 {
                return Err(ParamError::Inconsistent {
                    field: "setpoint.gains.priority",
                    reason: "index out of 0..=3",
                });
            }
        }
        // A permutation with u4 last (CS paper IV-B, Algorithm 1: u4 changes an
        // activation speed, the least predictable for the rider): [0, 0, 0, 0]
        // passed the range check and left u2, u3 and u4 never regulated.
        let mut seen = [false; 4];
        for &k in &self.gains.priority {
            seen[k as usize] = true;
        }
        if seen.contains(&false) || self.gains.priority[3] != 3 {
            return Err(ParamError::Inconsistent {
                field: "setpoint.gains.priority",
                reason: "must order u1..u4 each once, with u4 last",
            });
        }
        check_range(
            "setpoint.gains.crossover_rad_per_s",
            self.gains.crossover_rad_per_s,
            1e-5,
            1.0,
        )?;
        check_range(
            "setpoint.gains.filter_pole_rad_per_s",
            self.gains.filter_pole_rad_per_s,
            1e-4,
            10.0,
        )?;
        // Below it a regulator counts as having no authority; at 0 a variable
        // with α = 0 would step by ±∞ (I·e/α) from bound to bound.
        check_range(
            "setpoint.gains.min_authority_w",
            self.gains.min_authority_w,
            1e-3,
            100.0,
        )?;
        check_range(
            "setpoint.soc_gains.proportional_per_s",
            self.soc_gains.proportional_per_s,
            0.0,
            1.0,
        )?;
        check_range(
            "setpoint.soc_gains.integral_per_s2",
            self.soc_gains.integral_per_s2,
            0.0,
            1.0,
        )?;
        check_range(
            "setpoint.soc_gains.correction_min_w",
            self.soc_gains.correction_min_w,
            -1000.0,
            0.0,
        )?;
        check_range(
            "setpoint.soc_gains.correction_max_w",
            self.soc_gains.correction_max_w,
            0.0,
            1000.0,
        )?;
        check_range(
            "setpoint.model_offset_w",
            self.model_offset_w,
            -1000.0,
            1000.0,
        )
    }

    /// The control-oriented model the set-point was computed on (Eq. 12).
    pub fn power_model(&self, params: &BikeParams) -> PowerModel {
        let mut m = PowerModel::new(self.profile, params, &CurveParams::default());
        m.offset_w = self.model_offset_w;
        m
    }
}

/// Compute the ride set-point (CS paper IV-B.1 initialisation and IV-C reference;
/// DESIGN.md "Settled readings").
///
/// 1. P̄_goal,i = P̄_goal + correction ([`BikeCorrection::apply`]).
/// 2. SoC₀(t) from the bike's SoC and P̄_goal,i, capped at the regeneration taper start.
/// 3. The power model of Eq. (12) from ψ; with a planned route, a constant offset makes
///    the model predict the route's planned energy at u₀ (the route knows this trip's
///    hills better than the habits do).
/// 4. Algorithm 1 from u₀ = [`DEFAULT_U0`] for P_ref = P̄_goal,i.
/// 5. Eq. (16) gains from the sensitivities at ū (α1 as the motor map's slope over ū1 ± 0.5,
///    [`PowerModel::regulator_sensitivities`]; α4 is re-evaluated live by the loop),
///    regulators in Algorithm 1's priority order.
pub fn compute_setpoint(input: &SetpointInput) -> Result<RideSetpoint, ParamError> {
    compute_setpoint_with_bounds(input, &ControlBounds::default())
}

/// [`compute_setpoint`] with other bounds on u than the comfort bounds of
/// [`ControlBounds::default`]: Algorithm 1 and the regulators' gains are computed
/// within `bounds` (design studies of the EMS's authority, `fleet-sim rentals --bounds`).
pub fn compute_setpoint_with_bounds(
    input: &SetpointInput,
    bounds: &ControlBounds,
) -> Result<RideSetpoint, ParamError> {
    bounds.validate()?;
    input.params.validate()?;
    input.profile.validate()?;
    check_range("setpoint.soc", input.soc, 0.0, 1.0)?;
    let p = &input.params;
    let goal = input
        .correction
        .apply(&input.stats, input.soc, p.battery.capacity_wh)?;
    let soc_reference = SocReference {
        soc_init: input.soc,
        power_goal_w: goal.power_goal_w,
        capacity_wh: p.battery.capacity_wh,
        cap_soc: p.battery.regen_taper_start_soc,
    };
    let bounds = *bounds;
    let mut model = PowerModel::new(input.profile, p, &CurveParams::default());
    let mut expected_duration_s = input.stats.mean_ride_s;
    if let Some(route) = input.route {
        check_range("setpoint.route.duration_s", route.duration_s, 1.0, 86_400.0)?;
        check_range(
            "setpoint.route.battery_energy_wh",
            route.battery_energy_wh,
            -1000.0,
            1000.0,
        )?;
        expected_duration_s = route.duration_s;
        let planned_w = route.battery_energy_wh * 3600.0 / route.duration_s;
        model.offset_w =
            (planned_w - model.average_power_w(&bounds.clamp(DEFAULT_U0))).clamp(-500.0, 500.0);
    }
    let init = initialize(&model, goal.power_goal_w, DEFAULT_U0, &bounds);
    let motor = Motor::new(p.motor, p.vehicle.wheel_radius_m);
    let alpha = model.regulator_sensitivities(&motor, &init.u);
    let gains = RegulatorGains::new(
        alpha,
        init.priority,
        DEFAULT_CROSSOVER_RAD_PER_S,
        DEFAULT_FILTER_POLE_RAD_PER_S,
    );
    let sp = RideSetpoint {
        version: SETPOINT_VERSION,
        goal,
        soc_reference,
        expected_duration_s,
        initial_u: init.u,
        bounds,
        init,
        gains,
        soc_gains: SocLoopGains::for_crossover(DEFAULT_CROSSOVER_RAD_PER_S),
        model_offset_w: model.offset_w,
        profile: input.profile,
    };
    sp.validate()?;
    Ok(sp)
}
