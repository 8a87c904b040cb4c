//! The cyclist's state of fatigue (CS paper, Section III-D, Eqs. 1–4).
//!
//! - Eq. (2): `MVC_ω = MVC·(1 − ω_ped/ω_max)`, cadence in rpm, ω_max = 190 rpm;
//! - Eq. (3): `dF_max/dt = −k·F_max·F_cyclist/MVC_ω + R·(MVC_ω − F_max)`;
//! - F_th, the equilibrium of Eq. (3) at full effort (`F_cyclist = F_max`):
//!   `F_th = MVC_ω·R/(2k)·(−1 + √(1 + d·k/R))` with d = 4 (DESIGN.md);
//! - Eq. (1): `SoF = (MVC − F_max)/(MVC − F_th)`;
//! - Eq. (4): `ξ = (1/T)∫ 9·SoF² + SoF dt`.
//!
//! Eq. (1) is implemented *as printed* ([`FatigueSample::sof`]) because the
//! paper's results are computed so, and also in the consistent form with
//! `MVC_ω` in numerator and denominator ([`FatigueSample::sof_consistent`]),
//! which is 0 for a rested rider at any cadence. The printed form is not: a
//! rested rider pedalling at 72 rpm already has SoF > 0 because F_max relaxes
//! towards MVC_ω < MVC.
//!
//! Eq. (3) is linear in F_max for inputs held over a step, so we integrate it
//! exactly (exponential step), which makes the fatigue state independent of
//! the simulation rate for piecewise-constant inputs.

use crate::error::{ParamError, check_range};
use crate::math::{clamp, exp, sqrt};
use serde::{Deserialize, Serialize};

/// Maximum pedalling frequency ω_max of Eq. (2), rpm (CS paper, from its ref. [24]).
pub const OMEGA_MAX_RPM: f64 = 190.0;

/// The constant d of F_th (DESIGN.md: from the equilibrium of Eq. 3, d = 4).
pub const F_TH_D: f64 = 4.0;

/// Fatigue parameters of one cyclist (CS paper, Section V-A gives them per type).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FatigueParams {
    /// Maximum voluntary contraction MVC when rested, N.
    pub mvc_n: f64,
    /// Fatigue rate k, 1/s.
    pub k_per_s: f64,
    /// Recovery rate R, 1/s.
    pub r_per_s: f64,
}

impl FatigueParams {
    /// Reject non-physical values.
    pub fn validate(&self) -> Result<(), ParamError> {
        check_range("fatigue.mvc_n", self.mvc_n, 50.0, 5000.0)?;
        check_range("fatigue.k_per_s", self.k_per_s, 1e-5, 1.0)?;
        check_range("fatigue.r_per_s", self.r_per_s, 1e-5, 1.0)
    }

    /// MVC_ω of Eq. (2) for a cadence in rpm (negative cadence, back-pedalling,
    /// counts as zero; cadence is capped just below ω_max so MVC_ω stays > 0).
    pub fn mvc_omega_n(&self, cadence_rpm: f64) -> f64 {
        let c = clamp(cadence_rpm, 0.0, 0.95 * OMEGA_MAX_RPM);
        self.mvc_n * (1.0 - c / OMEGA_MAX_RPM)
    }

    /// F_th for a given MVC_ω, N (equilibrium of Eq. 3 at full effort, d = 4).
    pub fn f_th_n(&self, mvc_omega_n: f64) -> f64 {
        mvc_omega_n * self.f_th_ratio()
    }

    /// F_th/MVC_ω, which depends on k and R only: `R/(2k)·(−1 + √(1 + d·k/R))`.
    pub fn f_th_ratio(&self) -> f64 {
        let (k, r) = (self.k_per_s, self.r_per_s);
        r / (2.0 * k) * (-1.0 + sqrt(1.0 + F_TH_D * k / r))
    }
}

/// One evaluation of the fatigue model.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FatigueSample {
    /// Current maximum force F_max, N.
    pub f_max_n: f64,
    /// MVC_ω at the current cadence, N.
    pub mvc_omega_n: f64,
    /// F_th at the current cadence, N.
    pub f_th_n: f64,
    /// SoF of Eq. (1) as printed.
    pub sof: f64,
    /// SoF with MVC_ω in numerator and denominator.
    pub sof_consistent: f64,
}

/// The fatigue state F_max of one cyclist.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fatigue {
    /// Parameters.
    pub params: FatigueParams,
    f_max_n: f64,
    f_th_ratio: f64,
}

impl Fatigue {
    /// A rested cyclist: F_max = MVC.
    pub fn rested(params: FatigueParams) -> Self {
        Self {
            params,
            f_max_n: params.mvc_n,
            f_th_ratio: params.f_th_ratio(),
        }
    }

    /// Current F_max, N.
    pub fn f_max_n(&self) -> f64 {
        self.f_max_n
    }

    /// Advance Eq. (3) by `dt_s` with the pedal force `force_n` and cadence
    /// held over the step (exact exponential integration), and evaluate SoF.
    pub fn step(&mut self, force_n: f64, cadence_rpm: f64, dt_s: f64) -> FatigueSample {
        let p = &self.params;
        let mvc_w = p.mvc_omega_n(cadence_rpm);
        let f = if force_n.is_finite() {
            force_n.max(0.0)
        } else {
            0.0
        };
        // dF/dt = −a·F + b with a = k·F_c/MVC_ω + R, b = R·MVC_ω.
        let a = p.k_per_s * f / mvc_w + p.r_per_s;
        let b = p.r_per_s * mvc_w;
        let f_inf = b / a;
        self.f_max_n = f_inf + (self.f_max_n - f_inf) * exp(-a * dt_s);
        self.sample(cadence_rpm)
    }

    /// SoF at the current F_max for a cadence, both forms of Eq. (1).
    pub fn sample(&self, cadence_rpm: f64) -> FatigueSample {
        let p = &self.params;
        let mvc_w = p.mvc_omega_n(cadence_rpm);
        let f_th = mvc_w * self.f_th_ratio;
        FatigueSample {
            f_max_n: self.f_max_n,
            mvc_omega_n: mvc_w,
            f_th_n: f_th,
            sof: (p.mvc_n - self.f_max_n) / (p.mvc_n - f_th),
            sof_consistent: (mvc_w - self.f_max_n) / (mvc_w - f_th),
        }
    }
}

/// The integrand of Eq. (4): `9·SoF² + SoF`.
pub fn xi_integrand(sof: f64) -> f64 {
    9.0 * sof * sof + sof
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fit() -> FatigueParams {
        FatigueParams {
            mvc_n: 1000.0,
            k_per_s: 0.0153,
            r_per_s: 0.0063,
        }
    }

    /// F_max under sustained full effort (F_cyclist = F_max) settles at F_th.
    #[test]
    fn f_max_under_sustained_full_effort_settles_at_f_th() {
        let p = fit();
        let cadence = 70.0;
        let mut f = Fatigue::rested(p);
        for _ in 0..200_000 {
            let force = f.f_max_n();
            f.step(force, cadence, 0.01);
        }
        let f_th = p.f_th_n(p.mvc_omega_n(cadence));
        assert!(
            (f.f_max_n() - f_th).abs() < 1e-6 * f_th,
            "{} vs {f_th}",
            f.f_max_n()
        );
        // At F_th the consistent SoF is exactly 1.
        assert!((f.sample(cadence).sof_consistent - 1.0).abs() < 1e-6);
    }

    #[test]
    fn rested_rider_has_zero_consistent_sof_but_not_printed_sof_at_cadence() {
        let mut f = Fatigue::rested(fit());
        // Exact integration: 1 s steps for three hours of rest.
        for _ in 0..10_000 {
            f.step(0.0, 72.0, 1.0);
        }
        let s = f.sample(72.0);
        assert!(s.sof_consistent.abs() < 1e-9);
        assert!(s.sof > 0.3, "printed SoF at rest and 72 rpm: {}", s.sof);
    }

    #[test]
    fn exact_integration_is_rate_independent() {
        let (mut a, mut b) = (Fatigue::rested(fit()), Fatigue::rested(fit()));
        for _ in 0..1000 {
            a.step(400.0, 60.0, 0.01);
        }
        for _ in 0..100 {
            b.step(400.0, 60.0, 0.1);
        }
        assert!((a.f_max_n() - b.f_max_n()).abs() < 1e-9);
    }

    #[test]
    fn f_th_formula_matches_the_equilibrium_of_eq_3() {
        let p = fit();
        let mvc_w = p.mvc_omega_n(80.0);
        let f = p.f_th_n(mvc_w);
        // Equilibrium at full effort: −k F²/MVC_ω + R (MVC_ω − F) = 0.
        let residual = -p.k_per_s * f * f / mvc_w + p.r_per_s * (mvc_w - f);
        assert!(residual.abs() < 1e-9);
    }
}
