//! The state-of-charge loop, the outermost EMS layer (CS paper, Section IV-C).
//!
//! It tracks the fleet reference SoC₀(t) ([`crate::fleet::SocReference`]) by
//! setting the battery power reference P_ref of the power loop:
//!
//! P_ref = P_ff − E·(k_p·e + k_i·∫e dt),  e = SoC₀(t) − SoC,
//!
//! with the feed-forward P_ff = −E·dSoC₀/dt (= P̄_goal,i while the reference is
//! not capped) and E the battery capacity in J.
//!
//! Reading of "an integral controller … augmented with a feed-forward" (the
//! paper is silent on the structure): SoC is itself the integral of the
//! battery power, so the paper's integral action on the *power* tracking error
//! is the term proportional to the *SoC* error, k_p. A literal integral of the
//! SoC error would put a double integrator in the loop (unstable behind the
//! power loop's lag); we keep only a weak one (k_i, zero at k_p/8) to remove a
//! constant power bias and protect it with anti-windup: it is frozen whenever
//! the correction saturates or the power loop reports every variable saturated
//! in the direction the integral would push. k_p = ω_c/3 puts the SoC loop a
//! factor three below the power loop's crossover ("tuned on the closed-loop
//! dynamics").

use crate::fleet::SocReference;
use crate::math;
use serde::{Deserialize, Serialize};

/// Gains and limits of the SoC loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SocLoopGains {
    /// k_p, 1/s: W of correction per J of SoC error.
    pub proportional_per_s: f64,
    /// k_i, 1/s²: W of correction per J·s of integrated SoC error.
    pub integral_per_s2: f64,
    /// Most negative correction added to the feed-forward, W.
    pub correction_min_w: f64,
    /// Most positive correction, W.
    pub correction_max_w: f64,
}

impl SocLoopGains {
    /// Gains tuned on the power loop's crossover `power_crossover_rad_per_s`.
    pub fn for_crossover(power_crossover_rad_per_s: f64) -> Self {
        let kp = power_crossover_rad_per_s / 3.0;
        Self {
            proportional_per_s: kp,
            integral_per_s2: kp * kp / 8.0,
            correction_min_w: -20.0,
            correction_max_w: 20.0,
        }
    }
}

/// Every term of one SoC-loop step.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SocLoopOutput {
    /// Time since unlock, s.
    pub t_s: f64,
    /// SoC₀(t), fraction.
    pub soc_ref: f64,
    /// SoC used, fraction.
    pub soc: f64,
    /// e = SoC₀ − SoC, fraction.
    pub error: f64,
    /// Feed-forward P_ff, W.
    pub feedforward_w: f64,
    /// Proportional term −E·k_p·e, W.
    pub proportional_w: f64,
    /// Integral term −E·k_i·∫e, W.
    pub integral_w: f64,
    /// P_ref handed to the power loop, W.
    pub power_ref_w: f64,
    /// The correction hit its limits.
    pub saturated: bool,
    /// The integrator did not integrate this step (anti-windup).
    pub integrator_frozen: bool,
}

/// The SoC loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SocLoop {
    reference: SocReference,
    gains: SocLoopGains,
    capacity_j: f64,
    t_s: f64,
    integral_s: f64,
}

impl SocLoop {
    /// A loop tracking `reference` on a battery of `reference.capacity_wh`.
    pub fn new(reference: SocReference, gains: SocLoopGains) -> Self {
        Self {
            reference,
            gains,
            capacity_j: reference.capacity_wh * 3600.0,
            t_s: 0.0,
            integral_s: 0.0,
        }
    }

    /// The reference tracked.
    pub fn reference(&self) -> &SocReference {
        &self.reference
    }

    /// Time since unlock, s.
    pub fn elapsed_s(&self) -> f64 {
        self.t_s
    }

    /// One step. `inner_saturated` is the sign of the power change the power loop
    /// could not deliver (−1: could not lower the power, +1: could not raise it, 0: fine).
    pub fn step(&mut self, soc: f64, dt_s: f64, inner_saturated: i8) -> SocLoopOutput {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        self.t_s += dt;
        let soc_ref = self.reference.at(self.t_s);
        let soc = math::clamp(soc, 0.0, 1.0);
        let e = soc_ref - soc;
        let ff = -self.reference.rate_per_s(self.t_s) * self.capacity_j;
        let g = &self.gains;
        let prop = -self.capacity_j * g.proportional_per_s * e;
        // Candidate integral; conditional integration for anti-windup.
        let cand = self.integral_s + e * dt;
        let integ_cand = -self.capacity_j * g.integral_per_s2 * cand;
        let raw = prop + integ_cand;
        let corr = math::clamp(raw, g.correction_min_w, g.correction_max_w);
        let saturated = corr != raw;
        // The integral pushes the power down when e > 0; freeze if that direction is blocked.
        let push = -math::sign(e) as i8;
        let frozen = saturated || (inner_saturated != 0 && inner_saturated == push);
        if !frozen {
            self.integral_s = cand;
        }
        let integ = -self.capacity_j * g.integral_per_s2 * self.integral_s;
        let corr = math::clamp(prop + integ, g.correction_min_w, g.correction_max_w);
        SocLoopOutput {
            t_s: self.t_s,
            soc_ref,
            soc,
            error: e,
            feedforward_w: ff,
            proportional_w: prop,
            integral_w: integ,
            power_ref_w: ff + corr,
            saturated,
            integrator_frozen: frozen,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference() -> SocReference {
        SocReference {
            soc_init: 0.6,
            power_goal_w: -6.9,
            capacity_wh: 160.0,
            cap_soc: 0.9,
        }
    }

    #[test]
    fn on_reference_the_output_is_the_feedforward() {
        let mut l = SocLoop::new(reference(), SocLoopGains::for_crossover(0.009));
        let out = l.step(0.6, 0.0, 0);
        assert!((out.power_ref_w + 6.9).abs() < 1e-9, "{out:?}");
    }

    #[test]
    fn behind_the_reference_asks_for_more_charge() {
        let mut l = SocLoop::new(reference(), SocLoopGains::for_crossover(0.009));
        let out = l.step(0.595, 0.01, 0);
        // 0.5 % of 576 kJ times 0.003/s = 8.64 W more charging.
        assert!(
            (out.proportional_w + 0.005 * 576_000.0 * 0.003).abs() < 0.01,
            "{out:?}"
        );
        assert!(out.power_ref_w < -6.9);
    }

    #[test]
    fn integral_freezes_when_the_inner_loop_is_saturated() {
        let mut l = SocLoop::new(reference(), SocLoopGains::for_crossover(0.009));
        for _ in 0..10 {
            let out = l.step(0.599, 1.0, -1);
            assert!(out.integrator_frozen);
            assert_eq!(out.integral_w, 0.0);
        }
        let out = l.step(0.599, 1.0, 0);
        assert!(!out.integrator_frozen);
        assert!(out.integral_w < 0.0);
    }
}
