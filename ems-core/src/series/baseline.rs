//! π_b, the baseline policy (series paper, Section 4, Fig. 4): a PI on the
//! SoC error against a reference ramp that falls linearly with distance.
//!
//! SoC°(d) = SoC(0) + (SoC°(T̂) − SoC(0))·min(d/d̂, 1), and the battery power
//! request is P_b = K_p·e + K_i·∫e dt with e = SoC − SoC° (SoC above the
//! ramp: discharge more).
//!
//! Units of the paper's gains (K_p 3.2·10⁴, K_i 0.77): with SoC as a fraction
//! and P_b in W, K_p is W per unit of SoC (1 % of error asks 320 W) and K_i
//! is W per unit SoC per second. Check against "bandwidth ≈ 0.01 rad/s": the
//! linearised battery is dSoC/dt = −P_b/(Q_b·v_oc) with Q_b·v_oc ≈ 1.47 MJ,
//! so the loop crosses over at K_p/(Q_b·v_oc) ≈ 0.022 rad/s (the paper's
//! initial 0.01 rad/s, raised in its final tuning), and the integral's zero at
//! K_i/K_p ≈ 2.4·10⁻⁵ rad/s sits far below it, as a PI's should. Read with
//! SoC in % the crossover would be 100× lower (2·10⁻⁴ rad/s, a 1.4-hour loop
//! that could not follow a 25-minute trip), so the fraction reading is the
//! one consistent with the stated bandwidth.
//!
//! Split logic: P_b is limited to [P_b, P̄_b] (250 W by legislation) and the
//! SoC bounds; P_g = P_m − P_b in [P_g, P̄_g]; when the cyclist cannot give
//! the rest (P_g at P̄_g) the battery covers it up to 250 W and beyond that
//! the motor gets less ([`super::params::Split::shortfall_w`]). The
//! integrator is frozen while the battery request is clipped in the direction
//! the integral pushes (anti-windup, conditional integration).
//!
//! Section 6.3 also feeds π_b the reference π_s uses (generated from the
//! route, with or without its elevation), to compare the two power splits
//! on the same SoC°: [`BaselineConfig::following`] makes π_b track the
//! sensors' `soc_ref` instead of its own ramp.

use super::params::SeriesParams;
use super::policy::{
    SensorGuard, SeriesSensors, SplitCommand, StepFlags, finish_command, split_for,
};
use crate::error::{ParamError, check_range};

/// Gains and ramp of π_b.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaselineConfig {
    /// K_p, W per unit SoC.
    pub kp_w: f64,
    /// K_i, W per unit SoC per s.
    pub ki_w_per_s: f64,
    /// SoC at the start, fraction.
    pub soc_start: f64,
    /// Target SoC°(T̂), fraction.
    pub soc_target: f64,
    /// Estimated trip distance d̂, m.
    pub distance_m: f64,
    /// Track the sensors' `soc_ref` (Section 6.3) instead of the ramp.
    pub follow_reference: bool,
}

impl BaselineConfig {
    /// The paper's gains for a ramp from `soc_start` to `soc_target` over `distance_m`.
    pub fn new(soc_start: f64, soc_target: f64, distance_m: f64) -> Result<Self, ParamError> {
        check_range("baseline.soc_start", soc_start, 0.0, 1.0)?;
        check_range("baseline.soc_target", soc_target, 0.0, 1.0)?;
        check_range("baseline.distance_m", distance_m, 1.0, 1e7)?;
        Ok(Self {
            kp_w: 3.2e4,
            ki_w_per_s: 0.77,
            soc_start,
            soc_target,
            distance_m,
            follow_reference: false,
        })
    }

    /// The same gains, tracking the reference the sensors carry (SoC°(d)
    /// of a route plan, as π_s does) instead of the ramp (series paper,
    /// Section 6.3: "the two policies are here fed with the same reference").
    pub fn following(self) -> Self {
        Self {
            follow_reference: true,
            ..self
        }
    }

    /// SoC°(d) of the ramp.
    pub fn soc_ref(&self, distance_m: f64) -> f64 {
        let f = (distance_m / self.distance_m).clamp(0.0, 1.0);
        self.soc_start + (self.soc_target - self.soc_start) * f
    }
}

/// Every term of one π_b step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaselineOutput {
    /// The command.
    pub command: SplitCommand,
    /// SoC° of the ramp, fraction.
    pub soc_ref: f64,
    /// e = SoC − SoC°, fraction.
    pub error: f64,
    /// Proportional term K_p·e, W.
    pub proportional_w: f64,
    /// Integral term K_i·∫e, W.
    pub integral_w: f64,
    /// The PI's battery power request before the limits, W.
    pub battery_request_w: f64,
    /// The request was clipped by the battery limits or the power link.
    pub battery_saturated: bool,
    /// The integrator held this step (anti-windup or a bad step).
    pub integrator_frozen: bool,
    /// Input and saturation flags.
    pub flags: StepFlags,
}

/// π_b.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaselinePolicy {
    params: SeriesParams,
    config: BaselineConfig,
    integral_s: f64,
    guard: SensorGuard,
}

impl BaselinePolicy {
    /// π_b on `params` with `config`.
    pub fn new(params: SeriesParams, config: BaselineConfig) -> Self {
        Self {
            params,
            config,
            integral_s: 0.0,
            guard: SensorGuard::new(config.soc_start),
        }
    }

    /// One step (uses `soc`, `motor_power_w`, `distance_m`).
    pub fn step(&mut self, s: &SeriesSensors, dt_s: f64) -> BaselineOutput {
        let (s, dt, mut flags) = self.guard.clean(s, dt_s);
        let c = &self.config;
        let soc_ref = if c.follow_reference {
            s.soc_ref
        } else {
            c.soc_ref(s.distance_m)
        };
        let e = s.soc - soc_ref;
        let split = split_for(&self.params, &s);
        let prop = c.kp_w * e;
        let request = prop + c.ki_w_per_s * self.integral_s;
        // P_b → P_g = P_m − P_b → admissible box → back to P_b.
        let command = finish_command(&split, split.motor_w - request, &mut flags);
        let delivered = command.battery_power_w;
        let saturated = (delivered - request).abs() > 1e-9;
        // The integral pushes the request up when e > 0; freeze if that is blocked.
        let blocked =
            saturated && ((e > 0.0 && delivered < request) || (e < 0.0 && delivered > request));
        let frozen = blocked || dt == 0.0;
        if !frozen {
            self.integral_s += e * dt;
        }
        BaselineOutput {
            command,
            soc_ref,
            error: e,
            proportional_w: prop,
            integral_w: c.ki_w_per_s * self.integral_s,
            battery_request_w: request,
            battery_saturated: saturated,
            integrator_frozen: frozen,
            flags,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensors(soc: f64, pm: f64, d: f64) -> SeriesSensors {
        SeriesSensors {
            soc,
            motor_power_w: pm,
            hr_bpm: 80.0,
            distance_m: d,
            soc_ref: 0.5,
        }
    }

    #[test]
    fn above_the_ramp_the_battery_discharges_in_proportion() {
        let p = SeriesParams::default();
        let cfg = BaselineConfig::new(0.75, 0.55, 10_000.0).unwrap();
        let mut b = BaselinePolicy::new(p, cfg);
        let out = b.step(&sensors(0.652, 300.0, 5_000.0), 1.0);
        assert!((out.soc_ref - 0.65).abs() < 1e-12);
        assert!((out.proportional_w - 64.0).abs() < 1e-6, "{out:?}");
        assert!((out.command.battery_power_w - 64.0).abs() < 1e-3);
        assert!((out.command.gen_power_w - 236.0).abs() < 1e-3);
    }

    #[test]
    fn battery_covers_what_the_cyclist_cannot_up_to_the_legal_limit() {
        let p = SeriesParams::default();
        let cfg = BaselineConfig::new(0.75, 0.55, 10_000.0).unwrap();
        let mut b = BaselinePolicy::new(p, cfg);
        // Far below the ramp: the PI wants to charge hard, but the demand is 1100 W.
        let out = b.step(&sensors(0.60, 1100.0, 0.0), 1.0);
        assert_eq!(out.command.gen_power_w, 1000.0);
        assert!((out.command.battery_power_w - 100.0).abs() < 1e-9);
        let out = b.step(&sensors(0.60, 1400.0, 0.0), 1.0);
        assert!((out.command.battery_power_w - 250.0).abs() < 1e-9);
        assert!((out.command.shortfall_w - 150.0).abs() < 1e-9);
        assert!(out.flags.shortfall && out.battery_saturated);
    }

    #[test]
    fn following_tracks_the_sensors_reference_not_the_ramp() {
        let p = SeriesParams::default();
        let cfg = BaselineConfig::new(0.75, 0.55, 10_000.0)
            .unwrap()
            .following();
        let mut b = BaselinePolicy::new(p, cfg);
        // The ramp would say 0.65 at 5 km; the route's reference says 0.70.
        let s = SeriesSensors {
            soc_ref: 0.70,
            ..sensors(0.702, 300.0, 5_000.0)
        };
        let out = b.step(&s, 1.0);
        assert!((out.soc_ref - 0.70).abs() < 1e-12);
        assert!((out.proportional_w - 64.0).abs() < 1e-6, "{out:?}");
        // A bad reference is held at the last good one (the sensor guard).
        let bad = b.step(
            &SeriesSensors {
                soc_ref: f64::NAN,
                ..s
            },
            1.0,
        );
        assert!(bad.flags.bad_soc_ref && (bad.soc_ref - 0.70).abs() < 1e-12);
    }

    #[test]
    fn integrator_freezes_while_the_battery_is_at_its_limit() {
        let p = SeriesParams::default();
        let cfg = BaselineConfig::new(0.75, 0.55, 10_000.0).unwrap();
        let mut b = BaselinePolicy::new(p, cfg);
        // SoC far above the ramp: wants > 250 W of discharge, clipped.
        for _ in 0..10 {
            let out = b.step(&sensors(0.80, 400.0, 0.0), 1.0);
            assert!(out.integrator_frozen && out.integral_w == 0.0);
        }
        let out = b.step(&sensors(0.7501, 400.0, 0.0), 1.0);
        assert!(!out.integrator_frozen && out.integral_w > 0.0);
    }
}
