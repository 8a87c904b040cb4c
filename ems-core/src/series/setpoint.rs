//! The ride set-point of a series bike: what the server computes at
//! reservation and the bike receives at unlock, as [`crate::ems::setpoint`]
//! is for the parallel bike (DESIGN.md, "A rental, step by step": "for a
//! series bike the route-based SoC reference and p̂₁ feed-forward").
//!
//! [`compute_series_setpoint`] (with `alloc`) runs on the server: from the
//! ride's battery power goal (the fleet's P̄_goal,i, the same quantity the
//! parallel bikes get), the expected duration and distance and, when the
//! rider gave a route with elevations, its grades, it runs the reference
//! generation of the series paper's Section 5.3 ([`super::reference`]) and
//! keeps what the bike needs: the SoC reference against distance, P̂_m and
//! the φ of Eq. (10) for π_s's gains (Eqs. (14)–(15)). The bike builds its
//! controller from it with [`super::system::SeriesEms::from_setpoint`].
//!
//! The wire type is `Copy` and fixed-size ([`REFERENCE_KNOTS`] knots), so the
//! bike decodes it without an allocator. The reference is stored *relative*
//! to the SoC at unlock: the server knows the bike's SoC only from its last
//! report, the bike reads its own at unlock, and the charge asked of the ride
//! (the knots) does not depend on where it starts.
//!
//! JSON shape (version 1): `{"version":1,"expected_duration_s":..,
//! "expected_distance_m":..,"motor_power_avg_w":..,"elevation_known":..,
//! "soc_reference":[0.0, .., ΔSoC],"phi1":..,"phi2":..,"omega_c_rad_per_s":..}`.

use crate::ParamError;
use crate::error::check_range;
use serde::{Deserialize, Serialize};

/// Version of the serialised [`SeriesSetpoint`]. Bump on any change of meaning.
pub const SERIES_SETPOINT_VERSION: u32 = 1;

/// Knots of the SoC reference, evenly spaced in distance from the start
/// (0 m) to the expected distance d̂. 32 knots put one every 100–300 m on a
/// 3–10 km ride, finer than any hill the reference responds to (it is the
/// integral of the planned battery power, so it is smooth), and 32 is the
/// longest array serde derives for.
pub const REFERENCE_KNOTS: usize = 32;

/// The set-point of one series-bike ride (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeriesSetpoint {
    /// [`SERIES_SETPOINT_VERSION`].
    pub version: u32,
    /// T̂, the expected ride duration, s.
    pub expected_duration_s: f64,
    /// d̂, the expected ride distance, m: the reference spans 0..d̂ and is
    /// held at its last value beyond.
    pub expected_distance_m: f64,
    /// P̂_m, the time-averaged traction motor power the plan expects, W.
    pub motor_power_avg_w: f64,
    /// The reference was planned on the route's grades (false: a flat route
    /// of the expected distance, the paper's "elevation unknown" case).
    pub elevation_known: bool,
    /// SoC°(d_i) − SoC(0) at d_i = i·d̂/(K − 1), fraction; the first is 0 and
    /// the last is the ride's change of charge ΔSoC (positive charges).
    pub soc_reference: [f64; REFERENCE_KNOTS],
    /// φ₁ of Eq. (10), 1/W·(W per bpm²/W) (see [`super::hamiltonian::PhiFit`]).
    pub phi1: f64,
    /// φ₂ of Eq. (10), W per bpm²/W.
    pub phi2: f64,
    /// ω_c of the p̂₁ loop (Eq. (14)), rad/s.
    pub omega_c_rad_per_s: f64,
}

impl SeriesSetpoint {
    /// The ride's change of charge ΔSoC = SoC°(T̂) − SoC(0), fraction.
    pub fn soc_change(&self) -> f64 {
        self.soc_reference[REFERENCE_KNOTS - 1]
    }

    /// Check the version and every number (a bike must not run on a corrupt set-point).
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.version != SERIES_SETPOINT_VERSION {
            return Err(ParamError::Inconsistent {
                field: "series_setpoint.version",
                reason: "unsupported set-point version",
            });
        }
        check_range(
            "series_setpoint.expected_duration_s",
            self.expected_duration_s,
            1.0,
            86_400.0,
        )?;
        check_range(
            "series_setpoint.expected_distance_m",
            self.expected_distance_m,
            1.0,
            1_000_000.0,
        )?;
        check_range(
            "series_setpoint.motor_power_avg_w",
            self.motor_power_avg_w,
            -10_000.0,
            10_000.0,
        )?;
        for &d in &self.soc_reference {
            check_range("series_setpoint.soc_reference", d, -1.0, 1.0)?;
        }
        if self.soc_reference[0] != 0.0 {
            return Err(ParamError::Inconsistent {
                field: "series_setpoint.soc_reference",
                reason: "the reference must start at the SoC of unlock (0)",
            });
        }
        check_range("series_setpoint.phi1", self.phi1, -1.0, 1.0)?;
        check_range("series_setpoint.phi2", self.phi2, -1e4, 1e4)?;
        check_range(
            "series_setpoint.omega_c_rad_per_s",
            self.omega_c_rad_per_s,
            1e-6,
            10.0,
        )?;
        Ok(())
    }
}

/// Everything a series set-point depends on (see [`compute_series_setpoint`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesSetpointInput<'a> {
    /// The bike's parameters.
    pub params: super::SeriesParams,
    /// The bike's last reported SoC, fraction.
    pub soc: f64,
    /// The ride's battery power goal P̄_goal,i, W: negative charges the
    /// battery (the fleet goal with the per-bike correction, [`crate::fleet`]).
    pub power_goal_w: f64,
    /// T̂, s.
    pub duration_s: f64,
    /// d̂, m.
    pub distance_m: f64,
    /// Grades of the route every `step_m` from the start, rad; empty when
    /// the rider gave no elevations (the reference is then planned flat).
    pub slope_rad: &'a [f64],
    /// Spacing of `slope_rad`, m (ignored when it is empty).
    pub step_m: f64,
}

/// Cell length of the flat-route plan when no grades are given, m. On a flat
/// route the reference is a ramp but for the start and the final stop, so
/// cells of 100 m lose nothing the 32 knots would keep (they are 100–300 m
/// apart on a 3–10 km ride), and the plan's cost grows with the cell count
/// (measured with the first, bisecting speed heuristic of
/// [`super::reference`]: 10.7 ms for a 6 km ride in 25 m cells, which fleetd
/// pays per reservation).
#[cfg(feature = "alloc")]
const FLAT_STEP_M: f64 = 100.0;

/// Compute the set-point of a series-bike ride.
///
/// The change of charge asked of the ride is ΔSoC = −P̄_goal·T̂/(Q_b·v_oc),
/// v_oc at the bike's SoC (the series paper's battery, Section 3; the same
/// energy balance as the parallel bike's SoC₀(t), CS paper Eq. (18) in
/// consistent units); the target SoC(0) + ΔSoC is kept inside the battery's
/// [soc_min, soc_max]. The reference itself is Section 5.3's, on the route's
/// grades or, without them, on a flat route of the expected distance. When
/// ΔSoC cannot be met within the power limits the reference is the plan's
/// nearest feasible one, and so is its last knot.
#[cfg(feature = "alloc")]
pub fn compute_series_setpoint(
    input: &SeriesSetpointInput<'_>,
) -> Result<SeriesSetpoint, ParamError> {
    use super::causal::DEFAULT_OMEGA_C_RAD_PER_S;
    use super::hamiltonian::fit_phi_urban;
    use super::reference::{RouteInput, plan_route};
    use crate::math;
    use alloc::vec;

    let p = &input.params;
    p.validate()?;
    check_range("series_setpoint.soc", input.soc, 0.0, 1.0)?;
    check_range(
        "series_setpoint.power_goal_w",
        input.power_goal_w,
        -1000.0,
        1000.0,
    )?;
    check_range(
        "series_setpoint.duration_s",
        input.duration_s,
        1.0,
        86_400.0,
    )?;
    check_range(
        "series_setpoint.distance_m",
        input.distance_m,
        1.0,
        1_000_000.0,
    )?;
    let soc_target = math::clamp(
        input.soc - input.power_goal_w * input.duration_s / (p.capacity_c() * p.ocv_v(input.soc)),
        p.soc_min,
        p.soc_max,
    );
    let elevation_known = !input.slope_rad.is_empty();
    let flat;
    let (slopes, step_m): (&[f64], f64) = if elevation_known {
        check_range("series_setpoint.step_m", input.step_m, 1.0, 10_000.0)?;
        for &th in input.slope_rad {
            check_range("series_setpoint.slope_rad", th, -0.5, 0.5)?;
        }
        (input.slope_rad, input.step_m)
    } else {
        let cells = libm::ceil(input.distance_m / FLAT_STEP_M).max(1.0) as usize;
        flat = vec![0.0; cells];
        (&flat, input.distance_m / cells as f64)
    };
    let plan = plan_route(
        p,
        &RouteInput {
            slope_rad: slopes,
            step_m,
            duration_s: input.duration_s,
            soc_start: input.soc,
            soc_target,
            elevation_known,
        },
    )?;
    let distance_m = plan.distance_m();
    let mut soc_reference = [0.0; REFERENCE_KNOTS];
    for (i, knot) in soc_reference.iter_mut().enumerate().skip(1) {
        let d = distance_m * i as f64 / (REFERENCE_KNOTS - 1) as f64;
        *knot = plan.soc_at(d) - input.soc;
    }
    let phi = fit_phi_urban(p, input.soc);
    let sp = SeriesSetpoint {
        version: SERIES_SETPOINT_VERSION,
        expected_duration_s: plan.duration_s,
        expected_distance_m: distance_m,
        motor_power_avg_w: plan.motor_power_avg_w,
        elevation_known,
        soc_reference,
        phi1: phi.phi1,
        phi2: phi.phi2,
        omega_c_rad_per_s: DEFAULT_OMEGA_C_RAD_PER_S,
    };
    sp.validate()?;
    Ok(sp)
}
