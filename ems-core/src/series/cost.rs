//! Running costs on the heart rate (series paper, Eqs. (5)–(6)) and the fit
//! of the smooth cost's κ₁..κ₄ to the piecewise-quadratic one.
//!
//! l*(HR) = ν·(HR − H̃R)² above the threshold H̃R and 0 below (Eq. (5); its
//! printed "dt" is a stray, DESIGN.md). The smooth cost of Eq. (6) is
//! l(HR) = ν·κ₁² / (κ₂ + e^(−κ₃·HR + κ₄))²: increasing for κ₃ > 0 and bounded
//! by ν·κ₁²/κ₂².
//!
//! The paper does not publish κ. Eq. (6) has one redundant parameter
//! (dividing κ₁ and κ₂ by c and shifting κ₄ by ln c gives the same l), so we
//! fix κ₂ = 1 and fit κ₁, κ₃, κ₄ by unweighted least squares to l* on a
//! 1 bpm grid over 60–200 bpm with H̃R = 100 bpm ([`fit_smooth_cost`], a small
//! Levenberg–Marquardt on the 3×3 normal equations, no allocation). The
//! result is stored as [`KAPPA_FIT`]; a test re-fits and checks both the
//! constants and the fit quality. Result: κ₁ ≈ 127.1 (bound ≈ 1.62·10⁴ bpm²·ν),
//! κ₃ ≈ 0.0345/bpm, κ₄ ≈ 5.65 (midpoint 164 bpm). Quality (per unit ν):
//! RMS residual 107 bpm², i.e. 1.1 % of l*(200) = 10⁴ bpm², largest error
//! 259 bpm² (2.6 %); below the threshold l stays under ≈ 200 bpm² where l*
//! is 0, the price of smoothness (and what gives π_2 a trade-off there).

use super::params::SeriesParams;
use crate::math;

/// κ₁..κ₄ of Eq. (6) as fitted by [`fit_smooth_cost`] (κ₂ fixed to 1), for
/// H̃R = 100 bpm over 60–200 bpm.
pub const KAPPA_FIT: Kappa = Kappa {
    k1: 127.097_862_584_053_81,
    k2: 1.0,
    k3: 0.034_475_771_022_319_7,
    k4: 5.649_583_552_142_697,
};

/// The parameters κ₁..κ₄ of Eq. (6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kappa {
    /// κ₁, √bpm²: the cost saturates at ν·κ₁²/κ₂².
    pub k1: f64,
    /// κ₂ (dimensionless).
    pub k2: f64,
    /// κ₃, 1/bpm: steepness.
    pub k3: f64,
    /// κ₄ (dimensionless): κ₄/κ₃ is the heart rate of the sigmoid's midpoint.
    pub k4: f64,
}

/// l*(HR) of Eq. (5), cost per s.
pub fn cost_piecewise(p: &SeriesParams, hr_bpm: f64) -> f64 {
    let d = hr_bpm - p.hr_threshold_bpm;
    if d > 0.0 { p.cost_weight * d * d } else { 0.0 }
}

/// The smooth cost of Eq. (6): l and dl/dHR.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothCost {
    /// Weight ν.
    pub weight: f64,
    /// κ₁..κ₄.
    pub kappa: Kappa,
}

impl SmoothCost {
    /// The smooth cost of `p` with the fitted [`KAPPA_FIT`].
    pub fn new(p: &SeriesParams) -> Self {
        Self {
            weight: p.cost_weight,
            kappa: KAPPA_FIT,
        }
    }

    /// l(HR), cost per s (series paper, Eq. (6)). A NaN heart rate costs the bound.
    pub fn value(&self, hr_bpm: f64) -> f64 {
        self.value_and_slope(hr_bpm).0
    }

    /// (l, dl/dHR) at `hr_bpm`.
    pub fn value_and_slope(&self, hr_bpm: f64) -> (f64, f64) {
        let k = &self.kappa;
        if hr_bpm.is_nan() {
            return (self.weight * k.k1 * k.k1 / (k.k2 * k.k2), 0.0);
        }
        // Clamp the exponent: beyond ±700 e^z over/underflows and l is flat anyway.
        let z = math::clamp(-k.k3 * hr_bpm + k.k4, -700.0, 700.0);
        let ez = math::exp(z);
        let den = k.k2 + ez;
        let l = self.weight * k.k1 * k.k1 / (den * den);
        // dl/dHR = ν κ₁² · (−2) den⁻³ · e^z · (−κ₃)
        let dl = 2.0 * self.weight * k.k1 * k.k1 * ez * k.k3 / (den * den * den);
        (l, dl)
    }

    /// The exponent z = −κ₃·HR + κ₄ of Eq. (6), unclamped. It is affine in
    /// HR, so along an affine sweep of heart rates e^z is geometric: a caller
    /// that evaluates l on a grid can multiply instead of calling `exp` at
    /// every point ([`Self::value_of_exp`]).
    pub fn exponent(&self, hr_bpm: f64) -> f64 {
        -self.kappa.k3 * hr_bpm + self.kappa.k4
    }

    /// l of Eq. (6) from e^z ([`Self::exponent`]): ν·κ₁² / (κ₂ + e^z)².
    /// `value(hr)` is `value_of_exp(exp(exponent(hr)))` for |z| ≤ 700.
    pub fn value_of_exp(&self, ez: f64) -> f64 {
        let k = &self.kappa;
        let den = k.k2 + ez;
        self.weight * k.k1 * k.k1 / (den * den)
    }

    /// The upper bound ν·κ₁²/κ₂².
    pub fn bound(&self) -> f64 {
        self.weight * self.kappa.k1 * self.kappa.k1 / (self.kappa.k2 * self.kappa.k2)
    }
}

/// Quality of a fit of Eq. (6) to Eq. (5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitReport {
    /// The fitted κ (κ₂ = 1).
    pub kappa: Kappa,
    /// RMS residual over the grid, per unit ν (bpm²).
    pub rms: f64,
    /// Largest absolute residual over the grid, per unit ν.
    pub max_abs: f64,
    /// Levenberg–Marquardt iterations used.
    pub iterations: usize,
}

fn residual_and_jacobian(theta: [f64; 3], hr: f64, thr: f64) -> (f64, [f64; 3]) {
    // θ = (κ₁, κ₃, m) with m = κ₄/κ₃ (the midpoint) for good scaling.
    let (a, k, m) = (theta[0], theta[1], theta[2]);
    let z = math::clamp(-k * (hr - m), -700.0, 700.0);
    let s = 1.0 / (1.0 + math::exp(z));
    let d = hr - thr;
    let target = if d > 0.0 { d * d } else { 0.0 };
    let r = a * a * s * s - target;
    // ds/dz = −s(1 − s); dz/dk = −(hr − m); dz/dm = k.
    let ds_dz = -s * (1.0 - s);
    let j = [
        2.0 * a * s * s,
        2.0 * a * a * s * ds_dz * (-(hr - m)),
        2.0 * a * a * s * ds_dz * k,
    ];
    (r, j)
}

fn sum_sq(theta: [f64; 3], lo: f64, hi: f64, thr: f64) -> f64 {
    let n = (hi - lo) as usize;
    (0..=n)
        .map(|i| {
            let (r, _) = residual_and_jacobian(theta, lo + i as f64, thr);
            r * r
        })
        .sum()
}

fn solve3(m: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    if !d.is_finite() || d == 0.0 {
        return None;
    }
    let mut x = [0.0; 3];
    for (c, xc) in x.iter_mut().enumerate() {
        let mut mc = m;
        for r in 0..3 {
            mc[r][c] = b[r];
        }
        *xc = det(&mc) / d;
    }
    Some(x)
}

/// Fit κ₁, κ₃, κ₄ of Eq. (6) (κ₂ = 1) to l* of Eq. (5) with threshold
/// `threshold_bpm`, on the 1 bpm grid `lo_bpm..=hi_bpm`, by Levenberg–Marquardt.
/// Costs are per unit ν (the weight factors out).
pub fn fit_smooth_cost(threshold_bpm: f64, lo_bpm: f64, hi_bpm: f64) -> FitReport {
    let n = (hi_bpm - lo_bpm) as usize;
    let span = hi_bpm - threshold_bpm;
    // Start: saturation a bit above the top value, midpoint near the top.
    let mut theta = [1.2 * span, 4.0 / span, threshold_bpm + 0.7 * span];
    let mut lambda = 1e-3;
    let mut f = sum_sq(theta, lo_bpm, hi_bpm, threshold_bpm);
    let mut iterations = 0;
    for it in 0..500 {
        iterations = it + 1;
        let mut jtj = [[0.0; 3]; 3];
        let mut jtr = [0.0; 3];
        for i in 0..=n {
            let (r, j) = residual_and_jacobian(theta, lo_bpm + i as f64, threshold_bpm);
            for a in 0..3 {
                jtr[a] += j[a] * r;
                for b in 0..3 {
                    jtj[a][b] += j[a] * j[b];
                }
            }
        }
        let mut improved = false;
        while lambda < 1e12 {
            let mut m = jtj;
            for (a, row) in m.iter_mut().enumerate() {
                row[a] *= 1.0 + lambda;
            }
            let Some(step) = solve3(m, [-jtr[0], -jtr[1], -jtr[2]]) else {
                lambda *= 10.0;
                continue;
            };
            let cand = [theta[0] + step[0], theta[1] + step[1], theta[2] + step[2]];
            let fc = sum_sq(cand, lo_bpm, hi_bpm, threshold_bpm);
            if fc.is_finite() && fc < f {
                let rel = (f - fc) / f;
                theta = cand;
                f = fc;
                lambda = (lambda / 10.0).max(1e-12);
                improved = rel > 1e-14;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let mut max_abs: f64 = 0.0;
    for i in 0..=n {
        let (r, _) = residual_and_jacobian(theta, lo_bpm + i as f64, threshold_bpm);
        max_abs = max_abs.max(math::abs(r));
    }
    let kappa = Kappa {
        k1: math::abs(theta[0]),
        k2: 1.0,
        k3: theta[1],
        k4: theta[1] * theta[2],
    };
    FitReport {
        kappa,
        rms: math::sqrt(f / (n + 1) as f64),
        max_abs,
        iterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refit_reproduces_the_stored_kappa_and_fits_well() {
        let r = fit_smooth_cost(100.0, 60.0, 200.0);
        std::println!("{r:?}");
        let k = KAPPA_FIT;
        assert!((r.kappa.k1 - k.k1).abs() < 1e-6 * k.k1, "{r:?}");
        assert!((r.kappa.k3 - k.k3).abs() < 1e-6 * k.k3.abs(), "{r:?}");
        assert!((r.kappa.k4 - k.k4).abs() < 1e-6 * k.k4.abs(), "{r:?}");
        // Quality: RMS below 1.5 % and worst point below 4 % of l*(200).
        assert!(r.rms < 150.0 && r.max_abs < 400.0, "{r:?}");
    }

    #[test]
    fn smooth_cost_is_monotone_bounded_and_its_slope_is_the_derivative() {
        let p = SeriesParams::default();
        let c = SmoothCost::new(&p);
        let mut prev = -1.0;
        for i in 0..=400 {
            let hr = 40.0 + i as f64;
            let (l, dl) = c.value_and_slope(hr);
            assert!(l > prev && l <= c.bound() && dl >= 0.0, "hr {hr}");
            prev = l;
            let h = 1e-4;
            let fd = (c.value(hr + h) - c.value(hr - h)) / (2.0 * h);
            assert!(
                (fd - dl).abs() < 1e-5 * (1.0 + dl.abs()),
                "hr {hr}: {fd} vs {dl}"
            );
        }
        assert!(c.value(1e9).is_finite() && c.value(-1e9) >= 0.0);
        assert_eq!(c.value(f64::NAN), c.bound());
        // Low where l* is zero, close where it is large.
        assert!(c.value(70.0) < 100.0 && c.value(100.0) < 200.0);
        assert!((c.value(180.0) - cost_piecewise(&p, 180.0)).abs() < 0.05 * 6400.0);
    }

    #[test]
    fn piecewise_cost_is_zero_below_the_threshold() {
        let p = SeriesParams::default();
        assert_eq!(cost_piecewise(&p, 99.0), 0.0);
        assert_eq!(cost_piecewise(&p, 110.0), 100.0);
    }
}
