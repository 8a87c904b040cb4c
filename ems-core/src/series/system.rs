//! The series bike's on-board EMS: π_s (series paper, Sections 5.2–5.3)
//! built from a [`SeriesSetpoint`] and fed by the bike's own sensors, as
//! [`crate::ems::Ems`] is for the parallel bike.
//!
//! At unlock the bike reads its SoC, and the set-point's reference (relative
//! to the SoC at unlock) becomes SoC°(d) = SoC(unlock) + Δ(d), with Δ linear
//! between the [`REFERENCE_KNOTS`] knots and held at the last beyond d̂ (the
//! paper's baseline reference is "a constant afterwards", Section 4: a ride
//! longer than planned keeps the target it had). π_s's gains follow from
//! the set-point's φ, P̂_m and T̂ by Eqs. (14)–(15), on the bike, so the two
//! formulas have one home ([`CausalConfig::new`]).
//!
//! The step allocates nothing and never panics. The reference is looked up
//! at the measured distance; a distance that is not finite gives a NaN
//! reference, which π_s's sensor guard replaces by the last good one and
//! flags (`StepFlags::bad_soc_ref`, `bad_distance`).

use super::SeriesParams;
use super::causal::{CausalConfig, CausalOutput, CausalPolicy};
use super::hamiltonian::PhiFit;
use super::policy::SeriesSensors;
use super::setpoint::{REFERENCE_KNOTS, SeriesSetpoint};
use crate::ParamError;
use crate::error::check_range;
use crate::math;

/// What the series bike measures at each step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SeriesRideSensors {
    /// Battery SoC from the BMS, fraction.
    pub soc: f64,
    /// Traction motor power demand P_m, W.
    pub motor_power_w: f64,
    /// Heart rate, bpm (logged by π_s, which plans on the steady state).
    pub hr_bpm: f64,
    /// Distance since unlock, m.
    pub distance_m: f64,
}

/// The series bike's EMS for one ride.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesEms {
    policy: CausalPolicy,
    soc_start: f64,
    soc_target: f64,
    knot_distance_m: [f64; REFERENCE_KNOTS],
    knot_soc: [f64; REFERENCE_KNOTS],
    last: CausalOutput,
}

impl SeriesEms {
    /// Build the EMS of a ride from its set-point, on a bike whose SoC at
    /// unlock is `soc_at_unlock`. The target SoC(unlock) + ΔSoC is kept in
    /// the battery's [soc_min, soc_max].
    pub fn from_setpoint(
        params: SeriesParams,
        setpoint: &SeriesSetpoint,
        soc_at_unlock: f64,
    ) -> Result<Self, ParamError> {
        params.validate()?;
        setpoint.validate()?;
        check_range("series_ems.soc_at_unlock", soc_at_unlock, 0.0, 1.0)?;
        let soc_target = math::clamp(
            soc_at_unlock + setpoint.soc_change(),
            params.soc_min,
            params.soc_max,
        );
        let phi = PhiFit {
            phi1: setpoint.phi1,
            phi2: setpoint.phi2,
            // The fit's quality is the server's to know; π_s does not use it.
            r2: f64::NAN,
            rms_w: f64::NAN,
        };
        let config = CausalConfig::new(
            &params,
            &phi,
            setpoint.motor_power_avg_w,
            setpoint.expected_duration_s,
            soc_at_unlock,
            soc_target,
            setpoint.omega_c_rad_per_s,
        )?;
        let mut knot_distance_m = [0.0; REFERENCE_KNOTS];
        let mut knot_soc = [0.0; REFERENCE_KNOTS];
        for i in 0..REFERENCE_KNOTS {
            knot_distance_m[i] =
                setpoint.expected_distance_m * i as f64 / (REFERENCE_KNOTS - 1) as f64;
            knot_soc[i] = math::clamp(
                soc_at_unlock + setpoint.soc_reference[i],
                params.soc_min.min(soc_at_unlock),
                params.soc_max.max(soc_at_unlock),
            );
        }
        Ok(Self {
            policy: CausalPolicy::new(params, config),
            soc_start: soc_at_unlock,
            soc_target,
            knot_distance_m,
            knot_soc,
            last: CausalOutput::default(),
        })
    }

    /// SoC°(d), fraction: the reference at `distance_m` from unlock (NaN for
    /// a distance that is not finite).
    pub fn soc_reference(&self, distance_m: f64) -> f64 {
        if !distance_m.is_finite() {
            return f64::NAN;
        }
        math::interp(&self.knot_distance_m, &self.knot_soc, distance_m)
    }

    /// The SoC the ride should end at, fraction.
    pub fn soc_target(&self) -> f64 {
        self.soc_target
    }

    /// The SoC at unlock, fraction.
    pub fn soc_start(&self) -> f64 {
        self.soc_start
    }

    /// One step: the power split asked of the cyclist and the battery, with
    /// every term of π_s.
    pub fn step(&mut self, s: &SeriesRideSensors, dt_s: f64) -> &CausalOutput {
        let sensors = SeriesSensors {
            soc: s.soc,
            motor_power_w: s.motor_power_w,
            hr_bpm: s.hr_bpm,
            distance_m: s.distance_m,
            soc_ref: self.soc_reference(s.distance_m),
        };
        self.last = self.policy.step(&sensors, dt_s);
        &self.last
    }

    /// The last step's output (all zeros before the first step).
    pub fn status(&self) -> &CausalOutput {
        &self.last
    }
}

/// The simulator drives the on-board EMS like any policy; the EMS keeps its
/// own reference (the one of its set-point), so the simulator's is ignored.
#[cfg(feature = "alloc")]
impl super::sim::SeriesPolicy for SeriesEms {
    fn request_w(&mut self, s: &SeriesSensors, dt_s: f64) -> f64 {
        let ride = SeriesRideSensors {
            soc: s.soc,
            motor_power_w: s.motor_power_w,
            hr_bpm: s.hr_bpm,
            distance_m: s.distance_m,
        };
        self.step(&ride, dt_s).command.gen_power_w
    }
}
