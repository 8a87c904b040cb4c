//! The cyclist's heart-rate model (series paper, Eqs. (7)–(8)).
//!
//! HR = HR₀ + G_c(s)·P_c with G_c(s) = μ_c / ((1 + sT₁)(1 + sT₂)) and
//! P_c = P_g/η_g. The state is the paper's (x₂, x₃) = (HR − HR₀, d(HR)/dt).
//!
//! Discretisation: exact zero-order hold. With distinct poles G_c splits into
//! two unity-gain lags, G_c = μ_c/(T₁−T₂)·(T₁/(1+sT₁) − T₂/(1+sT₂)), whose
//! states z₁ = (x₂ + T₂x₃)/μ_c and z₂ = (x₂ + T₁x₃)/μ_c step exactly as
//! z ← P_c + (z − P_c)·e^(−dt/T). Exact ZOH is unconditionally stable, has no
//! step-size error for the piecewise-constant power an EMS commands, and the
//! same linear map x⁺ = A x + B P_c serves the acausal optimum's adjoint.

use super::params::SeriesParams;
use crate::math;

/// The discrete heart-rate model for one step length: x⁺ = A·x + B·P_c.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeartModel {
    /// State matrix A (row major) of (x₂, x₃).
    pub a: [[f64; 2]; 2],
    /// Input vector B, per W of cyclist power P_c.
    pub b: [f64; 2],
    /// Step length the matrices are for, s.
    pub dt_s: f64,
    /// HR₀, bpm.
    pub hr_base_bpm: f64,
    /// η_g (to go from P_g to P_c).
    pub generator_efficiency: f64,
}

impl HeartModel {
    /// The exact ZOH model of `p` for steps of `dt_s` (a non-positive or
    /// non-finite `dt_s` gives the identity: the state holds).
    pub fn new(p: &SeriesParams, dt_s: f64) -> Self {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        let (t1, t2, mu) = (p.hr_t1_s, p.hr_t2_s, p.hr_gain_bpm_per_w);
        let e1 = math::exp(-dt / t1);
        let e2 = math::exp(-dt / t2);
        let d = t1 - t2;
        // x = M z with x₂ = μ(T₁z₁ − T₂z₂)/d, x₃ = μ(z₂ − z₁)/d;
        // z = N x with z₁ = (x₂ + T₂x₃)/μ, z₂ = (x₂ + T₁x₃)/μ.
        // z⁺ = E z + (1 − E) P, so A = M E N and B = M (1 − E).
        let m = [[mu * t1 / d, -mu * t2 / d], [-mu / d, mu / d]];
        let n = [[1.0 / mu, t2 / mu], [1.0 / mu, t1 / mu]];
        let e = [e1, e2];
        let mut a = [[0.0; 2]; 2];
        for (i, row) in a.iter_mut().enumerate() {
            for (j, aij) in row.iter_mut().enumerate() {
                *aij = m[i][0] * e[0] * n[0][j] + m[i][1] * e[1] * n[1][j];
            }
        }
        let mut b = [
            m[0][0] * (1.0 - e1) + m[0][1] * (1.0 - e2),
            m[1][0] * (1.0 - e1) + m[1][1] * (1.0 - e2),
        ];
        if dt == 0.0 {
            // Hold exactly (no rounding from M·N).
            a = [[1.0, 0.0], [0.0, 1.0]];
            b = [0.0, 0.0];
        }
        Self {
            a,
            b,
            dt_s: dt,
            hr_base_bpm: p.hr_base_bpm,
            generator_efficiency: p.generator_efficiency,
        }
    }

    /// One step with generated power `gen_power_w` held over the step.
    pub fn step(&self, x: [f64; 2], gen_power_w: f64) -> [f64; 2] {
        let pc = gen_power_w / self.generator_efficiency;
        [
            self.a[0][0] * x[0] + self.a[0][1] * x[1] + self.b[0] * pc,
            self.a[1][0] * x[0] + self.a[1][1] * x[1] + self.b[1] * pc,
        ]
    }

    /// HR = HR₀ + x₂, bpm.
    pub fn hr_bpm(&self, x: [f64; 2]) -> f64 {
        self.hr_base_bpm + x[0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_settles_at_mu_times_power_with_the_right_time_constants() {
        let p = SeriesParams::default();
        let h = HeartModel::new(&p, 1.0);
        let pg = 80.0; // P_c = 100 W → +30 bpm
        let mut x = [0.0, 0.0];
        let mut hr = [0.0; 1001];
        for v in hr.iter_mut().skip(1) {
            x = h.step(x, pg);
            *v = x[0];
        }
        assert!((hr[1000] - 30.0).abs() < 1e-6, "{}", hr[1000]);
        // Analytic step response of two lags: 1 − (T₁e^(−t/T₁) − T₂e^(−t/T₂))/(T₁ − T₂).
        for &t in &[5usize, 22, 55, 100, 200] {
            let ts = t as f64;
            let y = 30.0
                * (1.0
                    - (22.0 * math::exp(-ts / 22.0) - 55.0 * math::exp(-ts / 55.0))
                        / (22.0 - 55.0));
            assert!((hr[t] - y).abs() < 1e-9, "t={t}: {} vs {y}", hr[t]);
        }
        // x₃ is the derivative of x₂: compare with a central difference.
        let mut x = [0.0, 0.0];
        for _ in 0..40 {
            x = h.step(x, pg);
        }
        let hs = HeartModel::new(&p, 1e-3);
        let xp = hs.step(x, pg);
        assert!(((xp[0] - x[0]) / 1e-3 - x[1]).abs() < 1e-3 * x[1].abs().max(1e-3));
    }

    #[test]
    fn one_long_step_equals_many_short_ones() {
        let p = SeriesParams::default();
        let mut x = [5.0, 0.3];
        let h = HeartModel::new(&p, 0.1);
        for _ in 0..100 {
            x = h.step(x, 200.0);
        }
        let y = HeartModel::new(&p, 10.0).step([5.0, 0.3], 200.0);
        assert!((x[0] - y[0]).abs() < 1e-9 && (x[1] - y[1]).abs() < 1e-9);
        let id = HeartModel::new(&p, f64::NAN);
        assert_eq!(id.step([5.0, 0.3], 200.0), [5.0, 0.3]);
    }
}
