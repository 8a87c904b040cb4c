//! π_2, the Hamiltonian-minimising power split with constant co-states
//! (series paper, Section 5.1), and the fit of Eq. (10).
//!
//! With constant co-states and the steady-state heart rate
//! HR_ss(u) = HR₀ + μ_c·u/η_g (DESIGN.md), the Hamiltonian of one instant is
//!
//! H(u) = l(HR_ss(u)) + ν·p̂₁·v_oc·i_b(P_m − u),
//!
//! minimised over u = P_g in the admissible box (Section 5.1, [`Split`]).
//!
//! Sign convention of the co-state: the Minimum Principle's Hamiltonian is
//! l + p₁·dSoC/dt = l − p₁·i_b/Q_b, and charge is valuable, so p₁ < 0. We use
//! p̂₁ = −p₁/(ν·v_oc·Q_b) (bpm²/W, with v_oc taken constant), the price of one
//! watt of chemical battery power v_oc·i_b in units of the running cost. So
//! p̂₁ ≥ 0 and a larger p̂₁ makes battery power dearer, hence more generation:
//! P_g* grows with p̂₁ as Eq. (10) states. p̂₁ = 0 asks nothing of the cyclist.
//!
//! The 1-D minimisation: H need not be unimodal (l is a sigmoid, convex below
//! its midpoint and concave above), so a golden-section search alone could
//! stop in a local minimum. We scan 48 equal cells, keep the best grid point,
//! and refine on its two neighbouring cells with Brent's method
//! ([`crate::minimise::brent`], at most 32 evaluations): no allocation, a
//! bounded number of evaluations, no panics.
//! Cost per call, which is π_s's whole step: on the grid HR_ss is affine in
//! u, so e^z of Eq. (6) is a geometric sequence and the scan takes two `exp`
//! calls instead of 49 ([`SmoothCost::exponent`], session 14). The scan's
//! points are independent and pipeline; the refinement's are not (each
//! depends on the last comparison), so its count of evaluations is most of
//! the time. Golden section needed 30 to shrink the two-cell bracket (≈ 20 W)
//! to ≈ 10⁻⁵ W; on a bracket this small H is nearly a parabola, and Brent's
//! parabolic steps reach 2·10⁻⁶ W in far fewer (session 15).
//! The measured heart rate is not used: π_2 works on the steady state, as
//! DESIGN.md allows (the transient enters only through the plant).
//!
//! Eq. (10) on this model: [`fit_phi`] over P_m 0–300 W and p̂₁ 0–5 bpm²/W
//! (the range π_s works in on our tracks) gives φ₁ ≈ 0.0043, φ₂ ≈ 28.2 W
//! with R² ≈ 0.78 and RMS ≈ 17 W. It is a rough law: P_g*(p̂₁) is concave
//! (it inverts the slope of the sigmoid l, so it rises fast at small p̂₁ and
//! then flattens), which no law linear in p̂₁ follows; over p̂₁ 0–60 R² drops
//! to 0.68. π_s only uses φ for its feed-forward and its gain, and its PI
//! removes the rest.

use super::cost::SmoothCost;
use super::params::{SeriesParams, Split, battery_current_a};
use super::policy::{
    SensorGuard, SeriesSensors, SplitCommand, StepFlags, finish_command, split_for,
};
use crate::{math, minimise};

/// Evaluate H(u) of the module doc.
pub fn hamiltonian(
    p: &SeriesParams,
    cost: &SmoothCost,
    soc: f64,
    motor_w: f64,
    p1_hat: f64,
    gen_power_w: f64,
) -> f64 {
    let hr = p.hr_steady_bpm(gen_power_w);
    let i = battery_current_a(p, soc, motor_w - gen_power_w).current_a;
    cost.value(hr) + p.cost_weight * p1_hat * p.ocv_v(soc) * i
}

const GRID_CELLS: usize = 48;
/// Where Brent's search stops: the bracket around the best point 2·10⁻⁶ W
/// wide (plus 1.5·10⁻⁸ relative), finer than the 10⁻⁵ W the 30 golden steps
/// of session 14 reached.
const BRENT_TOL_W: f64 = 1e-6;
/// At most the evaluations of those 30 golden steps (a kink in H, where the
/// battery current saturates, falls back on golden steps).
const BRENT_MAX_EVALS: usize = 32;

/// argmin of H over the box of `split` (see the module doc).
pub fn minimise_hamiltonian(
    p: &SeriesParams,
    cost: &SmoothCost,
    soc: f64,
    split: &Split,
    p1_hat: f64,
) -> f64 {
    let (lo, hi) = (split.gen_lo_w, split.gen_hi_w);
    if hi.partial_cmp(&lo) != Some(core::cmp::Ordering::Greater) {
        return lo;
    }
    let h = |u: f64| hamiltonian(p, cost, soc, split.motor_w, p1_hat, u);
    let step = (hi - lo) / GRID_CELLS as f64;
    let (mut best_i, mut best_h) = (0usize, f64::INFINITY);
    // The grid's e^z as a geometric sequence (module doc), where every
    // exponent is in the range `SmoothCost::value` does not clamp; else (a
    // NaN heart rate, absurd parameters) point by point as `hamiltonian`.
    let z_lo = cost.exponent(p.hr_steady_bpm(lo));
    let z_hi = cost.exponent(p.hr_steady_bpm(hi));
    let geometric = z_lo.abs() <= 700.0 && z_hi.abs() <= 700.0;
    let (mut ez, ratio) = if geometric {
        (
            math::exp(z_lo),
            math::exp((z_hi - z_lo) / GRID_CELLS as f64),
        )
    } else {
        (f64::NAN, f64::NAN)
    };
    let battery_weight = p.cost_weight * p1_hat * p.ocv_v(soc);
    for i in 0..=GRID_CELLS {
        let u = lo + step * i as f64;
        let v = if geometric {
            let i_b = battery_current_a(p, soc, split.motor_w - u).current_a;
            let v = cost.value_of_exp(ez) + battery_weight * i_b;
            ez *= ratio;
            v
        } else {
            h(u)
        };
        if v < best_h {
            best_h = v;
            best_i = i;
        }
    }
    let a = lo + step * best_i.saturating_sub(1) as f64;
    let b = (lo + step * (best_i + 1) as f64).min(hi);
    let x0 = lo + step * best_i as f64;
    // A best grid point at an end of the box is usually a bound that holds
    // (p̂₁ = 0, a battery at its limit): if H rises from it over the
    // tolerance, the minimum is there. Brent would creep to the end in
    // tolerance-sized steps, spending its whole budget.
    if best_i == 0 || best_i == GRID_CELLS {
        let inward = if best_i == 0 {
            BRENT_TOL_W
        } else {
            -BRENT_TOL_W
        };
        if h(x0 + inward) >= best_h {
            return math::clamp(x0, lo, hi);
        }
    }
    let u = minimise::brent(h, (a, b), (x0, best_h), BRENT_TOL_W, BRENT_MAX_EVALS).x;
    math::clamp(u, lo, hi)
}

/// One step of π_2.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HamiltonianOutput {
    /// The command.
    pub command: SplitCommand,
    /// p̂₁ used, bpm²/W.
    pub p1_hat: f64,
    /// Steady-state HR of the command, bpm.
    pub hr_steady_bpm: f64,
    /// Flags.
    pub flags: StepFlags,
}

/// π_2 with a fixed p̂₁ (the acausal approximation of Section 5.1 once p̂₁ is tuned).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HamiltonianPolicy {
    params: SeriesParams,
    cost: SmoothCost,
    /// p̂₁, bpm²/W (≥ 0).
    pub p1_hat: f64,
    guard: SensorGuard,
}

impl HamiltonianPolicy {
    /// π_2 on `params` with co-state `p1_hat` (a non-finite or negative value is taken as 0).
    pub fn new(params: SeriesParams, p1_hat: f64) -> Self {
        Self {
            params,
            cost: SmoothCost::new(&params),
            p1_hat: if p1_hat.is_finite() {
                p1_hat.max(0.0)
            } else {
                0.0
            },
            guard: SensorGuard::new(params.soc_init),
        }
    }

    /// One step (uses `soc` and `motor_power_w` of the sensors).
    pub fn step(&mut self, s: &SeriesSensors, dt_s: f64) -> HamiltonianOutput {
        let (s, _dt, mut flags) = self.guard.clean(s, dt_s);
        let split = split_for(&self.params, &s);
        let u = minimise_hamiltonian(&self.params, &self.cost, s.soc, &split, self.p1_hat);
        let command = finish_command(&split, u, &mut flags);
        HamiltonianOutput {
            command,
            p1_hat: self.p1_hat,
            hr_steady_bpm: self.params.hr_steady_bpm(command.gen_power_w),
            flags,
        }
    }
}

/// φ(P_m) = φ₁·P_m + φ₂ of Eq. (10), fitted to π_2's steady-state outputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhiFit {
    /// φ₁, W of P_g per unit p̂₁ per W of P_m.
    pub phi1: f64,
    /// φ₂, W of P_g per unit p̂₁.
    pub phi2: f64,
    /// Coefficient of determination R² of P_g* ≈ p̂₁·φ(P_m) over the grid.
    pub r2: f64,
    /// RMS residual, W.
    pub rms_w: f64,
}

impl PhiFit {
    /// φ(P_m), W per unit p̂₁ (floored at a small positive value so that
    /// Eqs. (14)–(15), which divide by it, stay finite).
    pub fn phi(&self, motor_power_w: f64) -> f64 {
        (self.phi1 * motor_power_w + self.phi2).max(1e-3)
    }
}

/// Where Eq. (10) is fitted for π_s's gains on urban rides: P_m over 0–300 W
/// and p̂₁ over 0–5 bpm²/W, the range π_s works in (R² ≈ 0.78 there; the PI of
/// Eqs. (14)–(15) removes what the linear law misses).
pub const URBAN_PHI_MOTOR_W: (f64, f64) = (0.0, 300.0);
/// The co-state range of [`URBAN_PHI_MOTOR_W`]'s fit, bpm²/W.
pub const URBAN_PHI_P1: (f64, f64) = (0.0, 5.0);

/// [`fit_phi`] on the urban range ([`URBAN_PHI_MOTOR_W`], [`URBAN_PHI_P1`]),
/// 11 × 11 points, at `soc`: the fit the server puts in every series
/// set-point, and the one the experiments and tests tune π_s with, so that
/// they all use one φ rather than copies of its numbers.
pub fn fit_phi_urban(p: &SeriesParams, soc: f64) -> PhiFit {
    fit_phi(p, soc, URBAN_PHI_MOTOR_W, 11, URBAN_PHI_P1, 11)
}

/// Least-squares fit of Eq. (10) to π_2's P_g* on a grid of `n_pm` motor powers
/// in `pm_range_w` and `n_p1` co-states in `p1_range` (as Fig. 6), at `soc`.
/// P_g* = p̂₁(φ₁P_m + φ₂) is linear in (φ₁, φ₂): 2×2 normal equations.
pub fn fit_phi(
    p: &SeriesParams,
    soc: f64,
    pm_range_w: (f64, f64),
    n_pm: usize,
    p1_range: (f64, f64),
    n_p1: usize,
) -> PhiFit {
    let cost = SmoothCost::new(p);
    let grid = |r: (f64, f64), n: usize, i: usize| {
        if n <= 1 {
            r.0
        } else {
            r.0 + (r.1 - r.0) * i as f64 / (n - 1) as f64
        }
    };
    let sample = |i: usize, j: usize| {
        let pm = grid(pm_range_w, n_pm, i);
        let q = grid(p1_range, n_p1, j);
        let split = super::params::admissible_split(p, soc, pm);
        (pm, q, minimise_hamiltonian(p, &cost, soc, &split, q))
    };
    let (mut s11, mut s12, mut s22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut sy, mut syy, mut n) = (0.0, 0.0, 0.0);
    for i in 0..n_pm {
        for j in 0..n_p1 {
            let (pm, q, y) = sample(i, j);
            let (x1, x2) = (q * pm, q);
            s11 += x1 * x1;
            s12 += x1 * x2;
            s22 += x2 * x2;
            b1 += x1 * y;
            b2 += x2 * y;
            sy += y;
            syy += y * y;
            n += 1.0;
        }
    }
    let det = s11 * s22 - s12 * s12;
    let (phi1, phi2) = if det.abs() > 0.0 {
        ((b1 * s22 - b2 * s12) / det, (s11 * b2 - s12 * b1) / det)
    } else {
        (0.0, 0.0)
    };
    let mut sse = 0.0;
    for i in 0..n_pm {
        for j in 0..n_p1 {
            let (pm, q, y) = sample(i, j);
            let e = y - q * (phi1 * pm + phi2);
            sse += e * e;
        }
    }
    let sst = syy - sy * sy / n;
    PhiFit {
        phi1,
        phi2,
        r2: if sst > 0.0 { 1.0 - sse / sst } else { 1.0 },
        rms_w: math::sqrt(sse / n),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::series::params::admissible_split;

    #[test]
    fn generation_rises_with_the_co_state() {
        let p = SeriesParams::default();
        let c = SmoothCost::new(&p);
        for &pm in &[0.0, 150.0, 400.0, 800.0] {
            let split = admissible_split(&p, 0.6, pm);
            let mut prev = -1.0;
            for j in 0..40 {
                let q = j as f64 * 2.0;
                let u = minimise_hamiltonian(&p, &c, 0.6, &split, q);
                assert!(u >= prev - 1e-6, "pm {pm} q {q}: {u} < {prev}");
                assert!(u >= split.gen_lo_w && u <= split.gen_hi_w);
                prev = u;
            }
            assert!(prev > split.gen_lo_w + 100.0 || split.gen_hi_w - split.gen_lo_w < 100.0);
        }
        // p̂₁ = 0: nothing asked beyond what the battery cannot cover.
        let split = admissible_split(&p, 0.6, 400.0);
        assert!((minimise_hamiltonian(&p, &c, 0.6, &split, 0.0) - 150.0).abs() < 1e-6);
    }

    /// The minimiser as it was until session 14: every grid point through
    /// `exp`, 60 golden-section steps.
    fn minimise_reference(
        p: &SeriesParams,
        c: &SmoothCost,
        soc: f64,
        split: &Split,
        q: f64,
    ) -> f64 {
        let (lo, hi) = (split.gen_lo_w, split.gen_hi_w);
        if hi.partial_cmp(&lo) != Some(core::cmp::Ordering::Greater) {
            return lo;
        }
        let h = |u: f64| hamiltonian(p, c, soc, split.motor_w, q, u);
        let step = (hi - lo) / GRID_CELLS as f64;
        let (mut best_i, mut best_h) = (0usize, f64::INFINITY);
        for i in 0..=GRID_CELLS {
            let v = h(lo + step * i as f64);
            if v < best_h {
                best_h = v;
                best_i = i;
            }
        }
        let mut a = lo + step * best_i.saturating_sub(1) as f64;
        let mut b = (lo + step * (best_i + 1) as f64).min(hi);
        let r = 0.618_033_988_749_894_9;
        for _ in 0..60 {
            let (c1, d1) = (b - r * (b - a), a + r * (b - a));
            if h(c1) < h(d1) {
                b = d1;
            } else {
                a = c1;
            }
        }
        let mid = 0.5 * (a + b);
        let u = if h(mid) <= best_h {
            mid
        } else {
            lo + step * best_i as f64
        };
        math::clamp(u, lo, hi)
    }

    /// The faster minimiser (geometric grid, Brent's refinement) lands where the
    /// reference does, to 10⁻³ W, over the whole range π_s and π_2 meet:
    /// motor powers from full regeneration to beyond the battery's limit,
    /// co-states 0–80 bpm²/W, SoC 0.2–0.9.
    #[test]
    fn the_fast_minimiser_agrees_with_the_reference() {
        let p = SeriesParams::default();
        let c = SmoothCost::new(&p);
        let mut worst = 0.0f64;
        for soc in [0.2, 0.45, 0.6, 0.75, 0.9] {
            for k in 0..=60 {
                let pm = -400.0 + 20.0 * k as f64;
                let split = admissible_split(&p, soc, pm);
                for j in 0..=40 {
                    let q = 2.0 * j as f64;
                    let fast = minimise_hamiltonian(&p, &c, soc, &split, q);
                    let slow = minimise_reference(&p, &c, soc, &split, q);
                    worst = worst.max((fast - slow).abs());
                    assert!(
                        (fast - slow).abs() < 1e-3,
                        "soc {soc} pm {pm} q {q}: {fast} against {slow}"
                    );
                }
            }
        }
        assert!(
            worst > 0.0,
            "identical everywhere: the comparison is not exercised"
        );
    }

    #[test]
    fn the_minimiser_beats_a_dense_scan() {
        let p = SeriesParams::default();
        let c = SmoothCost::new(&p);
        for &(pm, q) in &[
            (100.0, 5.0),
            (300.0, 20.0),
            (-200.0, 10.0),
            (600.0, 50.0),
            (200.0, 70.0),
        ] {
            let split = admissible_split(&p, 0.5, pm);
            let u = minimise_hamiltonian(&p, &c, 0.5, &split, q);
            let hu = hamiltonian(&p, &c, 0.5, split.motor_w, q, u);
            for k in 0..=10_000 {
                let v = split.gen_lo_w + (split.gen_hi_w - split.gen_lo_w) * k as f64 / 10_000.0;
                assert!(
                    hu <= hamiltonian(&p, &c, 0.5, split.motor_w, q, v) + 1e-6,
                    "{pm} {q}"
                );
            }
        }
    }
}
