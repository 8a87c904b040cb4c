//! Reference solutions: the best constant voltage (paper Eq. 16), the exact
//! average-speed correction applied to every control, and an exact optimum for
//! smooth profiles by an independent direct method.
//!
//! **Exact optimum.** The paper (Section 3) shoots on the two unknown initial
//! costates of the Pontryagin system, a notoriously ill-conditioned search. We solve
//! the same optimal-control problem (minimise Eq. 8 subject to Eq. 7, Eq. 9 and the
//! average-speed constraint Eq. 10, `0 ≤ u ≤ u_max`) by a direct method, independent of
//! the A* graph: the voltage is piecewise linear on fine knots (0.5 s), the dynamics
//! are integrated by explicit Euler at 20 ms, and the gradient of the energy with
//! respect to every knot comes from the discrete adjoint (the costates λ1, λ2 of
//! Eqs. 12–13, integrated backwards). The bound constraints are handled by projection
//! (spectral projected gradient with a non-monotone line search, Birgin, Martínez and
//! Raydan 2000), the distance constraint by an augmented Lagrangian whose multiplier
//! is the paper's γ. At convergence the voltage satisfies the corrected Eq. (15),
//! `u = sat((k_v·x2 + k_i·λ2/J)/2)` (DESIGN.md), which the tests check. The direct
//! method needs `dz/ds` to be differentiable along s, hence the continuous slope of
//! [`super::profile`]. Every energy reported is the control re-simulated by RK4 at
//! 100 Hz, after the distance correction below.
//!
//! **Distance correction.** A control found on a discretised model lands a few
//! centimetres off the distance `D` on the fine simulation. [`meet_distance`] shifts the
//! whole voltage by the constant δ (clamped to `[0, u_max]`) that makes the fine
//! simulation end at `D` exactly (bisection; distance is increasing in δ), so the
//! average-speed constraint holds exactly for every reported control.

use alloc::vec;
use alloc::vec::Vec;

use super::Cancel;
use super::model::{BikeModel, Control, FINE_DT_S, SimResult, simulate};
use super::profile::Profile;
use crate::math;

/// Tolerance on the distance after correction, m.
pub const DISTANCE_TOL_M: f64 = 1e-4;

/// Step of the simulations that search the distance correction, s (then polished at
/// [`FINE_DT_S`]).
const COARSE_DT_S: f64 = 0.05;

/// Distance at the end of a control, m.
fn distance_m(model: &BikeModel, profile: &Profile, c: &Control, dt_s: f64) -> f64 {
    simulate(model, profile, c, dt_s).end.x1_rad * model.wheel_radius_m
}

/// Shift `control` by a constant voltage so that the fine simulation ends exactly at
/// `target_m` when it falls short; when it overshoots, the shift down is kept only if it
/// costs less. Returns `None` when even the shift to `u_max` everywhere falls short.
pub fn meet_distance(
    model: &BikeModel,
    profile: &Profile,
    control: &Control,
    target_m: f64,
) -> Option<(Control, SimResult)> {
    shift_to_distance(model, profile, control, target_m, true)
}

/// Shift `control` by a constant voltage so that the fine simulation ends exactly at
/// `end_m` (within [`DISTANCE_TOL_M`] above it), also when that costs more: for a plan
/// that rolls past the route end L, whose final position must stay in [D, L]. Returns
/// `None` when no shift reaches `end_m`.
pub fn end_exactly_at(
    model: &BikeModel,
    profile: &Profile,
    control: &Control,
    end_m: f64,
) -> Option<(Control, SimResult)> {
    shift_to_distance(model, profile, control, end_m, false)
}

/// [`meet_distance`] (`keep_cheaper_overshoot`: an overshooting plan keeps its control
/// when the shift down costs more) and [`end_exactly_at`].
fn shift_to_distance(
    model: &BikeModel,
    profile: &Profile,
    control: &Control,
    target_m: f64,
    keep_cheaper_overshoot: bool,
) -> Option<(Control, SimResult)> {
    let base = simulate(model, profile, control, FINE_DT_S);
    let d0 = base.end.x1_rad * model.wheel_radius_m;
    if (d0 - target_m).abs() <= DISTANCE_TOL_M {
        return Some((control.clone(), base));
    }
    let umax = model.max_voltage_v;
    // The shift is searched on a 20 Hz simulation (5× cheaper; RK4 at 50 ms is within
    // millimetres of 100 Hz on these smooth dynamics), then polished at 100 Hz.
    let fc = |d: f64| distance_m(model, profile, &control.shifted(d, umax), COARSE_DT_S) - target_m;
    let f = |d: f64| distance_m(model, profile, &control.shifted(d, umax), FINE_DT_S) - target_m;
    // Bracket the shift from 0 outwards: a plan from the search is seconds off the
    // budget, so the shift is a fraction of a volt, and a bracket [0, ±u_max] costs
    // several more simulations to shrink. The first step assumes the distance grows by
    // at least 0.1·T m per volt (a steady ride gains k_v/(k_v·k_i + R_c·…)·R_w·T ≈
    // 0.2·T m/V on the paper's bike), then the step grows ×4 up to ±u_max.
    let short = d0 < target_m;
    let sign = if short { 1.0 } else { -1.0 };
    let f_zero = fc(0.0);
    let mut step = math::clamp(
        (target_m - d0).abs() / (0.1 * control.t_s.last().copied().unwrap_or(1.0).max(1.0)),
        1e-3,
        umax,
    );
    let (mut lo, mut hi, mut f_lo, mut f_hi) = loop {
        let f_step = fc(sign * step);
        if short && f_step >= 0.0 {
            break (0.0, step, f_zero, f_step);
        }
        if !short && f_step <= 0.0 {
            break (-step, 0.0, f_step, f_zero);
        }
        if step >= umax {
            if short || !keep_cheaper_overshoot {
                return None;
            }
            return Some((control.clone(), base));
        }
        step = (4.0 * step).min(umax);
    };
    if f_lo >= 0.0 || f_hi < 0.0 {
        // The coarse simulation disagrees with the fine one about the bracket: search
        // the whole range at 100 Hz.
        (lo, hi, f_lo, f_hi) = (-umax, umax, f(-umax), f(umax));
        if f_hi < 0.0 {
            return None;
        }
    }
    // Regula falsi with the Illinois modification on the shift δ (distance is
    // increasing and smooth in δ, so this converges in a handful of simulations where
    // bisection needed ~35). The root is kept bracketed, and `hi` always covers the
    // distance.
    let mut side = 0i32;
    for _ in 0..60 {
        if hi - lo < 1e-9 {
            break;
        }
        let mid = if f_hi > f_lo {
            (lo - f_lo * (hi - lo) / (f_hi - f_lo)).clamp(lo, hi)
        } else {
            0.5 * (lo + hi)
        };
        let fm = fc(mid);
        if fm < 0.0 {
            lo = mid;
            f_lo = fm;
            if side == -1 {
                f_hi *= 0.5;
            }
            side = -1;
        } else {
            hi = mid;
            f_hi = fm;
            if fm <= 0.5 * DISTANCE_TOL_M {
                break;
            }
            if side == 1 {
                f_lo *= 0.5;
            }
            side = 1;
        }
    }
    // Polish at 100 Hz: secant steps from the coarse root, aiming inside [0, tol].
    let slope = if hi > lo {
        ((f_hi - f_lo) / (hi - lo)).max(1e-6)
    } else {
        1.0
    };
    // The polish keeps its last 100 Hz simulation: it is the result when it lands.
    let fine = |d: f64| simulate(model, profile, &control.shifted(d, umax), FINE_DT_S);
    let miss = |r: &SimResult| r.end.x1_rad * model.wheel_radius_m - target_m;
    let mut delta = hi;
    let mut last = fine(delta);
    let mut fd = miss(&last);
    for _ in 0..8 {
        if (0.0..=DISTANCE_TOL_M).contains(&fd) {
            break;
        }
        delta += (0.5 * DISTANCE_TOL_M - fd) / slope;
        last = fine(delta);
        fd = miss(&last);
    }
    let polished = fd >= 0.0;
    if !polished {
        // Still short: bisect at 100 Hz between here and the full shift.
        let (mut a, mut b) = (delta, umax);
        for _ in 0..50 {
            let mid = 0.5 * (a + b);
            let fm = f(mid);
            if fm < 0.0 {
                a = mid;
            } else {
                b = mid;
                if fm <= DISTANCE_TOL_M {
                    break;
                }
            }
        }
        delta = b;
    }
    let c = control.shifted(delta, umax);
    let r = if polished {
        last
    } else {
        simulate(model, profile, &c, FINE_DT_S)
    };
    if keep_cheaper_overshoot && d0 > target_m && r.end.energy_j > base.end.energy_j {
        return Some((control.clone(), base));
    }
    Some((c, r))
}

/// The best constant voltage (paper Eq. 16): the smallest constant `u_c` whose fine
/// simulation covers `target_m` in `duration_s` (energy grows with `u_c`, so the
/// smallest feasible one is the best). `None` when `u_max` falls short, or when
/// `cancel` was raised (looked at before each bisection step).
pub fn best_constant(
    model: &BikeModel,
    profile: &Profile,
    duration_s: f64,
    target_m: f64,
    cancel: Cancel<'_>,
) -> Option<(f64, SimResult)> {
    let umax = model.max_voltage_v;
    let dist = |u: f64| distance_m(model, profile, &Control::constant(u, duration_s), FINE_DT_S);
    if cancel.is_set() || dist(umax) < target_m {
        return None;
    }
    let (mut lo, mut hi) = (0.0, umax);
    for _ in 0..60 {
        if cancel.is_set() {
            return None;
        }
        let mid = 0.5 * (lo + hi);
        if dist(mid) < target_m {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-10 {
            break;
        }
    }
    let r = simulate(
        model,
        profile,
        &Control::constant(hi, duration_s),
        FINE_DT_S,
    );
    Some((hi, r))
}

/// Settings of the direct method.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExactSettings {
    /// Knot spacing of the voltage, s.
    pub knot_s: f64,
    /// Euler step, s.
    pub dt_s: f64,
    /// Inner iterations per augmented-Lagrangian round.
    pub inner_iterations: usize,
    /// Augmented-Lagrangian rounds.
    pub outer_iterations: usize,
}

impl Default for ExactSettings {
    fn default() -> Self {
        Self {
            knot_s: 0.5,
            dt_s: 0.02,
            inner_iterations: 1500,
            outer_iterations: 20,
        }
    }
}

/// The exact reference optimum.
#[derive(Debug, Clone, PartialEq)]
pub struct ExactSolution {
    /// The optimal control after the distance correction.
    pub control: Control,
    /// Its fine re-simulation.
    pub sim: SimResult,
    /// Largest deviation from the corrected Eq. (15) over the unsaturated knots, V.
    pub pontryagin_residual_v: f64,
    /// The multiplier γ of the distance constraint, J/rad.
    pub gamma_j_per_rad: f64,
}

struct Direct<'a> {
    model: &'a BikeModel,
    profile: &'a Profile,
    n_knots: usize,
    knot_s: f64,
    steps: usize,
    dt_s: f64,
    target_x1: f64,
    x1: Vec<f64>,
    x2: Vec<f64>,
}

impl Direct<'_> {
    /// Voltage at Euler step n and the two interpolation weights (knot j, j+1).
    #[inline]
    fn u_at(&self, u: &[f64], n: usize) -> (f64, usize, f64) {
        let t = n as f64 * self.dt_s;
        let pos = t / self.knot_s;
        let j = (libm::floor(pos) as usize).min(self.n_knots - 2);
        let w = pos - j as f64;
        (u[j] * (1.0 - w) + u[j + 1] * w, j, w)
    }

    /// Forward pass: energy and final angle; stores the trajectory.
    fn forward(&mut self, u: &[f64]) -> (f64, f64) {
        let m = self.model;
        let (mut x1, mut x2, mut e) = (0.0, 0.0, 0.0);
        for n in 0..self.steps {
            self.x1[n] = x1;
            self.x2[n] = x2;
            let (un, _, _) = self.u_at(u, n);
            let i = m.current_a(un, x2);
            let slope = self.profile.slope(x1 * m.wheel_radius_m);
            let a = m.accel_rad_s2(i, x2, slope);
            e += self.dt_s * m.battery_power_w(i, x2);
            x1 += self.dt_s * x2;
            x2 = (x2 + self.dt_s * a).max(0.0);
        }
        self.x1[self.steps] = x1;
        self.x2[self.steps] = x2;
        (e, x1)
    }

    /// Backward pass after `forward`: gradient of energy + p1_N·x1_N with respect to the
    /// knots, and λ2 (= −p2) at every step for the Pontryagin check.
    fn backward(&self, u: &[f64], p1_end: f64, grad: &mut [f64], lambda2: &mut [f64]) {
        let m = self.model;
        let r = m.coil_resistance_ohm;
        let rw = m.wheel_radius_m;
        grad.iter_mut().for_each(|g| *g = 0.0);
        let (mut p1, mut p2) = (p1_end, 0.0);
        for n in (0..self.steps).rev() {
            let (x1, x2) = (self.x1[n], self.x2[n]);
            let (un, j, w) = self.u_at(u, n);
            let i = m.current_a(un, x2);
            let i_free = (un - m.speed_const_v_s_per_rad * x2) / r;
            let unclamped = (i - i_free).abs() < 1e-12;
            let (di_du, di_dx2) = if unclamped {
                (1.0 / r, -m.speed_const_v_s_per_rad / r)
            } else {
                (0.0, 0.0)
            };
            let moving = x2 > 0.0;
            let slope = self.profile.slope(x1 * rw);
            let drive = m.current_const_nm_per_a * i + m.slope_torque_nm(slope);
            let active = moving || drive + m.friction_total_nm() > 0.0;
            let next_positive = self.x2[n + 1] > 0.0;
            let jinv = 1.0 / m.inertia_kg_m2;
            let (da_dx1, da_dx2, da_du) = if active {
                let dtg = -m.mass_kg
                    * crate::math::G_MPS2
                    * rw
                    * rw
                    * self.profile.curvature_per_m(x1 * rw);
                let dx2 = if moving {
                    m.current_const_nm_per_a * di_dx2 + 2.0 * m.drag_coeff_nm_s2_per_rad2 * x2
                        - m.viscous_nm_s_per_rad
                } else {
                    0.0
                };
                (
                    dtg * jinv,
                    dx2 * jinv,
                    m.current_const_nm_per_a * di_du * jinv,
                )
            } else {
                (0.0, 0.0, 0.0)
            };
            let k2 = m.speed_const_v_s_per_rad * x2 + 2.0 * r * i;
            let dp_dx2 = m.speed_const_v_s_per_rad * i + k2 * di_dx2;
            let dp_du = k2 * di_du;
            let p2n = if next_positive { p2 } else { 0.0 };
            let gu = self.dt_s * (dp_du + p2n * da_du);
            grad[j] += gu * (1.0 - w);
            grad[j + 1] += gu * w;
            let p1_new = p1 + self.dt_s * p2n * da_dx1;
            let p2_new = if moving { p1 * self.dt_s } else { 0.0 }
                + p2n * (1.0 + self.dt_s * da_dx2)
                + self.dt_s * dp_dx2;
            p1 = p1_new;
            p2 = p2_new;
            lambda2[n] = -p2n;
        }
    }
}

/// Solve the exact reference problem from rest over `duration_s`, reaching `target_m`,
/// starting the iterations from `initial` (e.g. the best constant voltage). `None`
/// when `cancel` was raised (looked at before every inner iteration).
pub fn solve_exact(
    model: &BikeModel,
    profile: &Profile,
    duration_s: f64,
    target_m: f64,
    initial: &Control,
    settings: &ExactSettings,
    cancel: Cancel<'_>,
) -> Option<ExactSolution> {
    let n_knots = (libm::ceil(duration_s / settings.knot_s) as usize).max(1) + 1;
    let knot_s = duration_s / (n_knots - 1) as f64;
    let steps = (libm::ceil(duration_s / settings.dt_s) as usize).max(1);
    let dt_s = duration_s / steps as f64;
    let mut d = Direct {
        model,
        profile,
        n_knots,
        knot_s,
        steps,
        dt_s,
        target_x1: target_m / model.wheel_radius_m,
        x1: vec![0.0; steps + 1],
        x2: vec![0.0; steps + 1],
    };
    let umax = model.max_voltage_v;
    let mut u: Vec<f64> = (0..n_knots)
        .map(|j| initial.voltage_at(j as f64 * knot_s))
        .collect();
    let mut grad = vec![0.0; n_knots];
    let mut lambda2 = vec![0.0; steps];
    // Augmented Lagrangian for g = D − x1_N ≤ 0: ψ = (max(0, μ + ρg)² − μ²)/(2ρ).
    let mut mu = 0.0f64;
    let mut rho = 50.0f64;
    let eval = |d: &mut Direct, u: &[f64], mu: f64, rho: f64| -> (f64, f64, f64) {
        let (e, x1) = d.forward(u);
        let g = d.target_x1 - x1;
        let q = (mu + rho * g).max(0.0);
        (e + (q * q - mu * mu) / (2.0 * rho), e, x1)
    };
    let project = |v: f64| crate::math::clamp(v, 0.0, umax);
    let mut last_violation = f64::INFINITY;
    for _outer in 0..settings.outer_iterations {
        let (mut f, _, x1) = eval(&mut d, &u, mu, rho);
        let p1_end = -(mu + rho * (d.target_x1 - x1)).max(0.0);
        d.backward(&u, p1_end, &mut grad, &mut lambda2);
        let mut history = [f; 8];
        let mut alpha = 1.0;
        let mut trial = vec![0.0; n_knots];
        let mut grad_new = vec![0.0; n_knots];
        for it in 0..settings.inner_iterations {
            if cancel.is_set() {
                return None;
            }
            // Projected-gradient direction and stationarity measure.
            let mut pg = 0.0f64;
            for j in 0..n_knots {
                pg = pg.max((project(u[j] - grad[j]) - u[j]).abs());
            }
            if pg < 1e-7 {
                break;
            }
            let fref = history.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let dir: Vec<f64> = (0..n_knots)
                .map(|j| project(u[j] - alpha * grad[j]) - u[j])
                .collect();
            let slope: f64 = dir.iter().zip(&grad).map(|(a, b)| a * b).sum();
            let mut theta = 1.0;
            let mut accepted = None;
            for _ in 0..30 {
                for j in 0..n_knots {
                    trial[j] = u[j] + theta * dir[j];
                }
                let (ft, _, _) = eval(&mut d, &trial, mu, rho);
                if ft <= fref + 1e-4 * theta * slope {
                    accepted = Some(ft);
                    break;
                }
                theta *= 0.5;
            }
            let Some(ft) = accepted else { break };
            // `eval` left the trial trajectory in `d`: take its gradient.
            let x1 = d.x1[d.steps];
            let p1_end = -(mu + rho * (d.target_x1 - x1)).max(0.0);
            d.backward(&trial, p1_end, &mut grad_new, &mut lambda2);
            let (mut ss, mut sy) = (0.0, 0.0);
            for j in 0..n_knots {
                let s = trial[j] - u[j];
                let y = grad_new[j] - grad[j];
                ss += s * s;
                sy += s * y;
            }
            alpha = if sy > 0.0 {
                (ss / sy).clamp(1e-6, 1e6)
            } else {
                1e3
            };
            u.copy_from_slice(&trial);
            grad.copy_from_slice(&grad_new);
            f = ft;
            history[it % history.len()] = f;
        }
        let (_, _, x1) = eval(&mut d, &u, mu, rho);
        let g = d.target_x1 - x1;
        mu = (mu + rho * g).max(0.0);
        let violation = g.max(0.0);
        if violation > 0.25 * last_violation {
            rho *= 4.0;
        }
        last_violation = violation;
    }
    // Pontryagin check on the final iterate (corrected Eq. 15).
    let (_, x1) = d.forward(&u);
    let p1_end = -(mu + rho * (d.target_x1 - x1)).max(0.0);
    d.backward(&u, p1_end, &mut grad, &mut lambda2);
    let mut residual = 0.0f64;
    for (j, &uj) in u.iter().enumerate().take(n_knots - 1).skip(1) {
        if uj <= 1e-6 || uj >= umax - 1e-6 {
            continue;
        }
        let n = ((j as f64 * knot_s / dt_s) as usize).min(steps - 1);
        let eq15 = 0.5
            * (model.speed_const_v_s_per_rad * d.x2[n]
                + model.current_const_nm_per_a * lambda2[n] / model.inertia_kg_m2);
        residual = residual.max((crate::math::clamp(eq15, 0.0, umax) - uj).abs());
    }
    let control = Control {
        t_s: (0..n_knots).map(|j| j as f64 * knot_s).collect(),
        voltage_v: u,
    };
    let (control, sim) = meet_distance(model, profile, &control, target_m)?;
    Some(ExactSolution {
        control,
        sim,
        pontryagin_residual_v: residual,
        gamma_j_per_rad: mu,
    })
}
