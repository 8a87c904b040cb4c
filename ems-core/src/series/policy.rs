//! What every series-bike policy reads and writes at each step, and the
//! sanitising of sensor input they share.
//!
//! A policy's `step(&mut self, &SeriesSensors, dt_s)` allocates nothing and
//! never panics. Bad input (NaN, ±∞, a SoC outside 0..1, dt ≤ 0 or NaN) is
//! replaced by a safe value, named in [`StepFlags`], and the command stays
//! finite and inside the admissible box of [`super::params::admissible_split`].

use super::params::{SeriesParams, Split, admissible_split};
use crate::math;

/// Sensor values of one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SeriesSensors {
    /// Battery state of charge (from the BMS), fraction.
    pub soc: f64,
    /// Traction motor power demand P_m, W (from the speed regulator).
    pub motor_power_w: f64,
    /// Measured heart rate, bpm (logged; π_2 uses the steady-state HR).
    pub hr_bpm: f64,
    /// Distance travelled since the start, m.
    pub distance_m: f64,
    /// SoC reference SoC°(d) at this distance, fraction (used by π_s; π_b
    /// computes its own ramp).
    pub soc_ref: f64,
}

/// What a step had to fix or could not deliver. All false is a clean step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepFlags {
    /// `dt_s` was not finite, not positive, or an hour or more: integrators held.
    pub bad_dt: bool,
    /// SoC was not finite or outside 0..=1: the last good value was held.
    pub bad_soc: bool,
    /// P_m was not finite: the last good value was held.
    pub bad_motor_power: bool,
    /// HR was not finite or outside 20..=260 bpm.
    pub bad_hr: bool,
    /// Distance was not finite or went backwards: the last good value was held.
    pub bad_distance: bool,
    /// SoC reference was not finite or outside 0..=1: the last good one was held.
    pub bad_soc_ref: bool,
    /// The generated power sits at its lower admissible bound.
    pub gen_at_min: bool,
    /// The generated power sits at its upper admissible bound.
    pub gen_at_max: bool,
    /// Part of the traction demand could not be served.
    pub shortfall: bool,
    /// Part of the braking went to the friction brake.
    pub friction: bool,
}

impl StepFlags {
    /// Some input was replaced.
    pub fn degraded(&self) -> bool {
        self.bad_dt
            || self.bad_soc
            || self.bad_motor_power
            || self.bad_hr
            || self.bad_distance
            || self.bad_soc_ref
    }
}

/// The power split commanded by a policy.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SplitCommand {
    /// P_g asked of the cyclist, W.
    pub gen_power_w: f64,
    /// P_b = P_m − P_g expected from the battery, W.
    pub battery_power_w: f64,
    /// Motor power served, W (see [`Split::motor_w`]).
    pub motor_power_w: f64,
    /// Power to the friction brake, W.
    pub friction_w: f64,
    /// Traction demand not served, W.
    pub shortfall_w: f64,
}

/// Last good sensor values, for holding through faults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorGuard {
    /// Last good SoC.
    pub soc: f64,
    /// Last good P_m, W.
    pub motor_power_w: f64,
    /// Last good distance, m.
    pub distance_m: f64,
    /// Last good SoC reference.
    pub soc_ref: f64,
}

impl SensorGuard {
    /// A guard starting from `soc`, at rest, with the reference on `soc`.
    pub fn new(soc: f64) -> Self {
        Self {
            soc,
            motor_power_w: 0.0,
            distance_m: 0.0,
            soc_ref: soc,
        }
    }

    /// Replace bad values by the last good ones; returns the cleaned sensors,
    /// the usable step (0 when bad) and the flags.
    pub fn clean(&mut self, s: &SeriesSensors, dt_s: f64) -> (SeriesSensors, f64, StepFlags) {
        let mut f = StepFlags::default();
        let dt = if dt_s.is_finite() && dt_s > 0.0 && dt_s < 3600.0 {
            dt_s
        } else {
            f.bad_dt = true;
            0.0
        };
        if s.soc.is_finite() && (0.0..=1.0).contains(&s.soc) {
            self.soc = s.soc;
        } else {
            f.bad_soc = true;
        }
        if s.motor_power_w.is_finite() {
            self.motor_power_w = s.motor_power_w;
        } else {
            f.bad_motor_power = true;
        }
        if !(s.hr_bpm.is_finite() && (20.0..=260.0).contains(&s.hr_bpm)) {
            f.bad_hr = true;
        }
        if s.distance_m.is_finite() && s.distance_m >= self.distance_m {
            self.distance_m = s.distance_m;
        } else {
            f.bad_distance = true;
        }
        if s.soc_ref.is_finite() && (0.0..=1.0).contains(&s.soc_ref) {
            self.soc_ref = s.soc_ref;
        } else {
            f.bad_soc_ref = true;
        }
        let out = SeriesSensors {
            soc: self.soc,
            motor_power_w: self.motor_power_w,
            hr_bpm: s.hr_bpm,
            distance_m: self.distance_m,
            soc_ref: self.soc_ref,
        };
        (out, dt, f)
    }
}

/// Put a requested generated power into the admissible box of `split` and
/// build the command; sets the bound and brake flags in `flags`.
pub fn finish_command(split: &Split, gen_request_w: f64, flags: &mut StepFlags) -> SplitCommand {
    let u = math::clamp(gen_request_w, split.gen_lo_w, split.gen_hi_w);
    flags.gen_at_min = u <= split.gen_lo_w;
    flags.gen_at_max = u >= split.gen_hi_w;
    flags.shortfall = split.shortfall_w > 0.0;
    flags.friction = split.friction_w > 0.0;
    SplitCommand {
        gen_power_w: u,
        battery_power_w: split.motor_w - u,
        motor_power_w: split.motor_w,
        friction_w: split.friction_w,
        shortfall_w: split.shortfall_w,
    }
}

/// The admissible split for cleaned sensors (a convenience over [`admissible_split`]).
pub fn split_for(p: &SeriesParams, s: &SeriesSensors) -> Split {
    admissible_split(p, s.soc, s.motor_power_w)
}
