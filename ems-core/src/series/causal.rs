//! π_s, the proposed causal policy (series paper, Sections 5.2–5.3, Figs. 5 and 7):
//! π_2 with a co-state p̂₁ adapted online by a PI on the SoC error.
//!
//! p̂₁ = p̂₁^FF + K_p·(e + (1/T_i)·∫e dt), e = SoC°(d) − SoC,
//!
//! - p̂₁^FF = P̂_m/φ(P̂_m) + Q_b·v_oc/φ(P̂_m)·ΔSoC/T̂ (Eq. (15)), with
//!   ΔSoC = SoC°(T̂) − SoC(0) and P̂_m the route plan's average motor power;
//! - K_p = ω_c·Q_b·v_oc/φ(P̂_m) (Eq. (14)).
//!
//! Sign: with our p̂₁ (see [`super::hamiltonian`]) more p̂₁ means more
//! generation, so SoC/p̂₁ = +φ/(s·Q_b·v_oc) (Eq. (11) differentiated; the
//! printed minus of Eq. (12) belongs to the opposite sign of p₁), and a SoC
//! below the reference (e > 0) raises p̂₁.
//!
//! Choices where the paper is silent: ω_c = 0.005 rad/s (a 3.3 min time
//! constant: slow enough to leave π_2 free to absorb the seconds-scale
//! swings of P_m, fast enough to follow a reference that changes over the
//! several minutes of a climb), T_i = 10/ω_c (T_i ≫ 1/ω_c as Section 5.2
//! asks). p̂₁ is clamped to [0, p̂₁_max]; the integrator is frozen when that
//! clamp, or π_2's box, blocks the direction the integral pushes
//! (conditional integration), and on a bad step.

use super::cost::SmoothCost;
use super::hamiltonian::{PhiFit, minimise_hamiltonian};
use super::params::SeriesParams;
use super::policy::{
    SensorGuard, SeriesSensors, SplitCommand, StepFlags, finish_command, split_for,
};
use crate::error::{ParamError, check_range};
use crate::math;

/// Default crossover ω_c of the p̂₁ loop, rad/s.
pub const DEFAULT_OMEGA_C_RAD_PER_S: f64 = 0.005;
/// Upper clamp of p̂₁, bpm²/W: far above the value (≈ 60) where π_2 already
/// asks the most of the cyclist.
pub const P1_HAT_MAX: f64 = 200.0;

/// Tuning of π_s, computed at trip start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CausalConfig {
    /// p̂₁^FF of Eq. (15), bpm²/W.
    pub p1_ff: f64,
    /// K_p of Eq. (14), bpm²/W per unit SoC.
    pub kp: f64,
    /// T_i, s.
    pub ti_s: f64,
    /// ω_c, rad/s.
    pub omega_c_rad_per_s: f64,
    /// Clamp of p̂₁.
    pub p1_max: f64,
    /// SoC(0).
    pub soc_start: f64,
}

impl CausalConfig {
    /// Tune π_s from the trip estimates: φ fit, P̂_m (W), T̂ (s), SoC(0),
    /// SoC°(T̂), and the crossover `omega_c_rad_per_s` (T_i = 10/ω_c).
    pub fn new(
        p: &SeriesParams,
        phi: &PhiFit,
        motor_power_avg_w: f64,
        duration_s: f64,
        soc_start: f64,
        soc_target: f64,
        omega_c_rad_per_s: f64,
    ) -> Result<Self, ParamError> {
        check_range("causal.motor_power_avg_w", motor_power_avg_w, -1e4, 1e4)?;
        check_range("causal.duration_s", duration_s, 1.0, 1e6)?;
        check_range("causal.soc_start", soc_start, 0.0, 1.0)?;
        check_range("causal.soc_target", soc_target, 0.0, 1.0)?;
        check_range("causal.omega_c_rad_per_s", omega_c_rad_per_s, 1e-6, 10.0)?;
        let qv = p.capacity_c() * p.ocv_v(0.5 * (soc_start + soc_target));
        let f = phi.phi(motor_power_avg_w);
        // Eq. (15).
        let ff = motor_power_avg_w / f + qv / f * (soc_target - soc_start) / duration_s;
        // Eq. (14).
        let kp = omega_c_rad_per_s * qv / f;
        Ok(Self {
            p1_ff: math::clamp(ff, 0.0, P1_HAT_MAX),
            kp,
            ti_s: 10.0 / omega_c_rad_per_s,
            omega_c_rad_per_s,
            p1_max: P1_HAT_MAX,
            soc_start,
        })
    }
}

/// Every term of one π_s step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CausalOutput {
    /// The command.
    pub command: SplitCommand,
    /// e = SoC° − SoC, fraction.
    pub error: f64,
    /// p̂₁^FF, bpm²/W.
    pub feedforward: f64,
    /// K_p·e.
    pub proportional: f64,
    /// (K_p/T_i)·∫e.
    pub integral: f64,
    /// p̂₁ used (after the clamp).
    pub p1_hat: f64,
    /// p̂₁ hit its clamp.
    pub p1_saturated: bool,
    /// The integrator held this step.
    pub integrator_frozen: bool,
    /// Input and saturation flags.
    pub flags: StepFlags,
}

/// π_s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CausalPolicy {
    params: SeriesParams,
    cost: SmoothCost,
    config: CausalConfig,
    integral_s: f64,
    guard: SensorGuard,
}

impl CausalPolicy {
    /// π_s on `params` with `config`.
    pub fn new(params: SeriesParams, config: CausalConfig) -> Self {
        Self {
            params,
            cost: SmoothCost::new(&params),
            config,
            integral_s: 0.0,
            guard: SensorGuard::new(config.soc_start),
        }
    }

    /// One step (uses `soc`, `motor_power_w` and `soc_ref`).
    pub fn step(&mut self, s: &SeriesSensors, dt_s: f64) -> CausalOutput {
        let (s, dt, mut flags) = self.guard.clean(s, dt_s);
        let c = &self.config;
        let e = s.soc_ref - s.soc;
        let prop = c.kp * e;
        let ki = c.kp / c.ti_s;
        let raw = c.p1_ff + prop + ki * self.integral_s;
        let p1 = math::clamp(raw, 0.0, c.p1_max);
        let p1_saturated = p1 != raw;
        let split = split_for(&self.params, &s);
        let u = minimise_hamiltonian(&self.params, &self.cost, s.soc, &split, p1);
        let command = finish_command(&split, u, &mut flags);
        // e > 0 pushes p̂₁ (and P_g) up: blocked at the top clamp or P_g at its max.
        let blocked = (e > 0.0 && (raw >= c.p1_max || flags.gen_at_max))
            || (e < 0.0 && (raw <= 0.0 || flags.gen_at_min));
        let frozen = blocked || dt == 0.0;
        if !frozen {
            self.integral_s += e * dt;
        }
        CausalOutput {
            command,
            error: e,
            feedforward: c.p1_ff,
            proportional: prop,
            integral: ki * self.integral_s,
            p1_hat: p1,
            p1_saturated,
            integrator_frozen: frozen,
            flags,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn phi() -> PhiFit {
        crate::series::hamiltonian::fit_phi_urban(&SeriesParams::default(), 0.6)
    }

    fn sensors(soc: f64, soc_ref: f64, pm: f64) -> SeriesSensors {
        SeriesSensors {
            soc,
            motor_power_w: pm,
            hr_bpm: 90.0,
            distance_m: 0.0,
            soc_ref,
        }
    }

    #[test]
    fn gains_follow_equations_fourteen_and_fifteen() {
        let p = SeriesParams::default();
        let phi = phi();
        let c = CausalConfig::new(&p, &phi, 60.0, 1500.0, 0.75, 0.71, 0.005).unwrap();
        // φ(P̂_m) of Eq. (10), by hand from the fit's two coefficients.
        let f = phi.phi1 * 60.0 + phi.phi2;
        let qv = 36_000.0 * p.ocv_v(0.73);
        assert!((c.kp - 0.005 * qv / f).abs() < 1e-9);
        assert!((c.p1_ff - (60.0 / f + qv / f * (-0.04) / 1500.0)).abs() < 1e-9);
        assert!((c.ti_s - 2000.0).abs() < 1e-9);
    }

    #[test]
    fn below_the_reference_the_co_state_and_generation_rise() {
        let p = SeriesParams::default();
        let c = CausalConfig::new(&p, &phi(), 60.0, 1500.0, 0.75, 0.71, 0.005).unwrap();
        let mut on = CausalPolicy::new(p, c);
        let mut below = CausalPolicy::new(p, c);
        let a = on.step(&sensors(0.72, 0.72, 100.0), 1.0);
        let b = below.step(&sensors(0.71, 0.72, 100.0), 1.0);
        assert!((a.p1_hat - c.p1_ff).abs() < 1e-12);
        assert!((b.proportional - c.kp * 0.01).abs() < 1e-12);
        assert!(b.p1_hat > a.p1_hat);
        assert!(b.command.gen_power_w > a.command.gen_power_w);
    }

    #[test]
    fn integrator_freezes_at_the_clamp_and_when_generation_is_at_its_limit() {
        let p = SeriesParams::default();
        let c = CausalConfig::new(&p, &phi(), 60.0, 1500.0, 0.75, 0.71, 0.005).unwrap();
        // Far below the reference with a fast loop: p̂₁ clamps at its maximum.
        let fast = CausalConfig::new(&p, &phi(), 60.0, 1500.0, 0.75, 0.71, 0.05).unwrap();
        let mut pol = CausalPolicy::new(p, fast);
        for _ in 0..20 {
            let o = pol.step(&sensors(0.50, 0.72, 100.0), 1.0);
            assert!(
                o.p1_saturated && o.integrator_frozen && o.integral == 0.0,
                "{o:?}"
            );
        }
        // Slightly below, but the demand needs all the cyclist can give.
        let mut pol = CausalPolicy::new(p, c);
        for _ in 0..20 {
            let o = pol.step(&sensors(0.715, 0.72, 1300.0), 1.0);
            assert!(
                o.flags.gen_at_max && o.integrator_frozen && o.integral == 0.0,
                "{o:?}"
            );
        }
        let o = pol.step(&sensors(0.715, 0.72, 100.0), 1.0);
        assert!(!o.integrator_frozen && o.integral > 0.0);
    }
}
