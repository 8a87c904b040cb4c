//! The acausal benchmarks on a whole track (series paper, Section 5.1):
//! π_1, the optimum of the OCP, by a direct method, and π_2 with the best
//! constant co-state.
//!
//! The OCP: minimise J = Σ_k (l(HR_{k+1}) − l(HR₀))·dt (Eq. (6) above rest,
//! see [`super::sim`]: the offset changes no optimum) + V(x₂(T), x₃(T)) over
//! u_k = P_g on the track's 1 s grid, with the discrete model of
//! [`super::sim`] (SoC by Euler of Eq. (4) with the exact circuit current,
//! (x₂, x₃) by the exact ZOH of [`HeartModel`]), where V is the terminal
//! cost of the heart-rate tail ([`free_response`], [`super::sim`]'s module
//! doc): the cost of the free response after T, less the resting cost,
//! subject to
//! - per-step boxes u_k ∈ [P_g, P̄_g] ∩ [P_m,k − P̄_b, P_m,k − P_b]: boxes,
//!   because P_m(t) is exogenous (a 1 s control grid, the simulation grid,
//!   keeps them exact; a coarser piecewise-constant u would need the
//!   intersection over each interval, which a hard brake can make empty);
//! - SoC ∈ [SoC, S̄oC] by a quadratic penalty (ρ_b = 10¹⁰ per unit SoC²);
//! - the terminal constraint SoC(T) = SoC°(T) by an augmented Lagrangian:
//!   J + λ·(s_N − s°) + ρ/2·(s_N − s°)², with λ ← λ + ρ·(s_N − s°) between
//!   inner solves, so the constraint is met to a tolerance, not only softly.
//!
//! The gradient is the discrete adjoint (exact for the discrete model; a
//! test checks it against finite differences). Inner solver: the spectral
//! projected gradient (Barzilai–Borwein steps, non-monotone Armijo search,
//! projection on the boxes; Birgin, Martínez, Raydan 2000). It starts from
//! the π_2-best-p̂₁ trajectory, with λ from that co-state
//! (λ = p₁ = −ν·p̂₁·v_oc·Q_b, see [`super::hamiltonian`]), so π_1 is at least
//! as good as π_2 up to the terminal tolerance.
//!
//! Why the terminal cost V: the heart rate lags P_c (Eqs. (7)–(8), T₁ = 22 s,
//! T₂ = 55 s), so with J stopped at T, as the paper's OCP states it, power
//! generated in the last minute barely shows in the cost. The optimum
//! exploited this with a burst at the end (on our T2: 358 W on average over
//! the last 60 s, ‖HR‖∞ = 108 bpm at the last sample against 88 bpm before
//! the last two minutes; on T1 111 bpm against π_2's 66): a cheap-looking
//! ride that the rider pays for after T: charged with its tail, that plan
//! costs 1.7, 2.8 and 1.3 times π_2*'s J on T1, T2, T3 (seed 7) and its HR
//! goes on to 142, 138, 150 bpm after T. V charges that response, the same
//! V for every policy ([`simulate`] adds it), so π_1 stays the lower bound
//! of a fair comparison. With V the burst is gone (last 60 s: 24, 34, 69 W
//! against ride means of 13, 22, 40 W) and π_1's ‖HR‖∞ is within 1.2 bpm
//! of π_2*'s or below it; π_1 then gains 0.06 %, 1.8 %, 3.2 % of J over
//! π_2* (with the burst, 6 %, 19 %, 7 % of the J that stopped at T). These
//! ratios were measured with the resting floor still in J; without it
//! (seed 1, `fleet-sim series`, docs/VALIDATION.md) π_1 gains 0.2–0.4 % of
//! J over π_2* on T1 and 0.5–6 % on T2 and T3.
//!
//! The adjoint starts from the matching terminal condition: the co-state of
//! (x₂, x₃) at N is dt·l'(HR_N)·e₁ + ∇V(x_N), where ∇V = Σ_j dt·l'(HR_{N+j})·(Aʲ)ᵀe₁ goes forward with the tail (the
//! finite-difference test covers it). [`Ocp::tail_steps`] = 0 restores the
//! paper's OCP as printed.

use super::cost::SmoothCost;
use super::hamiltonian::HamiltonianPolicy;
use super::heart::HeartModel;
use super::params::{SeriesParams, admissible_split, battery_current_a};
use super::sim::{Replay, SimResult, free_response, simulate, tail_steps};
use super::track::Track;
use crate::math;
use alloc::vec::Vec;

/// The best constant co-state for a target: π_2 with p̂₁ bisected so that
/// SoC(T) = `soc_target` (the acausal approximation of Section 5.1).
#[derive(Debug, Clone, PartialEq)]
pub struct BestConstant {
    /// p̂₁, bpm²/W.
    pub p1_hat: f64,
    /// The ride under π_2 with that p̂₁.
    pub result: SimResult,
}

/// Bisect p̂₁ ∈ [0, 200] (48 halvings) so that π_2 ends at `soc_target`.
/// SoC(T) grows with p̂₁, so the bisection is well posed; a target outside
/// the reachable range returns the nearest end.
pub fn best_constant_p1(
    p: &SeriesParams,
    track: &Track,
    soc0: f64,
    soc_target: f64,
) -> BestConstant {
    let run = |q: f64| {
        simulate(
            p,
            track,
            soc0,
            &|_| soc0,
            &mut HamiltonianPolicy::new(*p, q),
        )
    };
    let (mut lo, mut hi) = (0.0f64, 200.0f64);
    for _ in 0..48 {
        let mid = 0.5 * (lo + hi);
        if run(mid).final_soc() < soc_target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let q = 0.5 * (lo + hi);
    BestConstant {
        p1_hat: q,
        result: run(q),
    }
}

/// The discretised OCP of the module doc for one track.
#[derive(Debug, Clone)]
pub struct Ocp {
    params: SeriesParams,
    heart: HeartModel,
    cost: SmoothCost,
    dt_s: f64,
    motor_w: Vec<f64>,
    /// Lower box per step, W.
    pub lo_w: Vec<f64>,
    /// Upper box per step, W.
    pub hi_w: Vec<f64>,
    soc0: f64,
    target: f64,
    /// Terminal multiplier λ.
    pub lambda: f64,
    /// Terminal penalty ρ, per unit SoC².
    pub rho: f64,
    /// SoC-bound penalty ρ_b, per unit SoC².
    pub rho_bound: f64,
    /// Steps of the heart-rate tail whose cost V enters J ([`tail_steps`];
    /// 0 drops the terminal cost, the paper's OCP as printed).
    pub tail_steps: usize,
}

impl Ocp {
    /// The OCP on `track` from `soc0` to `soc_target`.
    pub fn new(p: &SeriesParams, track: &Track, soc0: f64, soc_target: f64) -> Self {
        let demand = track.motor_power_w(p);
        let mid = 0.5 * (p.soc_min + p.soc_max);
        let (mut motor_w, mut lo_w, mut hi_w) = (Vec::new(), Vec::new(), Vec::new());
        for &d in &demand {
            let s = admissible_split(p, mid, d);
            motor_w.push(s.motor_w);
            lo_w.push(s.gen_lo_w);
            hi_w.push(s.gen_hi_w);
        }
        Self {
            params: *p,
            heart: HeartModel::new(p, track.dt_s),
            cost: SmoothCost::new(p),
            dt_s: track.dt_s,
            motor_w,
            lo_w,
            hi_w,
            soc0,
            target: soc_target,
            lambda: 0.0,
            rho: 1e8,
            rho_bound: 1e10,
            tail_steps: tail_steps(p, track.dt_s),
        }
    }

    /// Number of controls.
    pub fn len(&self) -> usize {
        self.motor_w.len()
    }

    /// True when there are no controls.
    pub fn is_empty(&self) -> bool {
        self.motor_w.is_empty()
    }

    /// Project `u` on the boxes.
    pub fn project(&self, u: &mut [f64]) {
        for (k, uk) in u.iter_mut().enumerate() {
            *uk = math::clamp(*uk, self.lo_w[k], self.hi_w[k]);
        }
    }

    fn bound_violation(&self, s: f64) -> f64 {
        (s - self.params.soc_max).max(0.0) - (self.params.soc_min - s).max(0.0)
    }

    /// Final SoC under `u`.
    pub fn final_soc(&self, u: &[f64]) -> f64 {
        let p = &self.params;
        let mut s = self.soc0;
        for (k, &uk) in u.iter().enumerate() {
            s -= self.dt_s * battery_current_a(p, s, self.motor_w[k] - uk).current_a
                / p.capacity_c();
        }
        s
    }

    /// The augmented objective and, if `grad` is given, its gradient by the adjoint.
    #[allow(clippy::needless_range_loop)] // k indexes four arrays in step
    pub fn eval(&self, u: &[f64], grad: Option<&mut [f64]>) -> f64 {
        let p = &self.params;
        let n = self.len();
        let q = p.capacity_c();
        let dt = self.dt_s;
        let mut soc = Vec::with_capacity(n + 1);
        let mut hr = Vec::with_capacity(n + 1);
        let mut sq = Vec::with_capacity(n);
        let mut s = self.soc0;
        let mut x = [0.0, 0.0];
        let mut j = 0.0;
        let rest = self.cost.value(self.heart.hr_base_bpm);
        soc.push(s);
        hr.push(self.heart.hr_bpm(x));
        for k in 0..n {
            let bc = battery_current_a(p, s, self.motor_w[k] - u[k]);
            sq.push(bc.sqrt_disc_v.max(1e-6));
            s -= dt * bc.current_a / q;
            x = self.heart.step(x, u[k]);
            let h = self.heart.hr_bpm(x);
            // Above rest, as `simulate` charges it (sim.rs, module doc).
            j += dt * (self.cost.value(h) - rest);
            let v = self.bound_violation(s);
            j += 0.5 * self.rho_bound * v * v;
            soc.push(s);
            hr.push(h);
        }
        // The terminal cost of the heart-rate tail, V(x_N), and ∇V.
        let tail = free_response(&self.heart, &self.cost, x, self.tail_steps, |_| {});
        j += tail.cost;
        let e = s - self.target;
        j += self.lambda * e + 0.5 * self.rho * e * e;
        if let Some(g) = grad {
            let eta = p.generator_efficiency;
            let b = self.heart.b;
            let a = self.heart.a;
            let mut a_s =
                self.lambda + self.rho * e + self.rho_bound * self.bound_violation(soc[n]);
            // Terminal condition of the (x₂, x₃) co-state: the last running
            // cost plus the tail's ∇V (module doc).
            let mut a_h = [
                dt * self.cost.value_and_slope(hr[n]).1 + tail.grad[0],
                tail.grad[1],
            ];
            for k in (0..n).rev() {
                let ds_du = dt / (q * sq[k]);
                g[k] = a_s * ds_du + (a_h[0] * b[0] + a_h[1] * b[1]) / eta;
                if k == 0 {
                    break;
                }
                let voc = p.ocv_v(soc[k]);
                let di_dv = (1.0 - voc / sq[k]) / (2.0 * p.resistance_ohm);
                let ds_ds = 1.0 - dt / q * p.ocv_slope_v * di_dv;
                a_s = a_s * ds_ds + self.rho_bound * self.bound_violation(soc[k]);
                let h0 =
                    a[0][0] * a_h[0] + a[1][0] * a_h[1] + dt * self.cost.value_and_slope(hr[k]).1;
                let h1 = a[0][1] * a_h[0] + a[1][1] * a_h[1];
                a_h = [h0, h1];
            }
        }
        j
    }

    /// Spectral projected gradient on the current (λ, ρ): at most `max_iter` iterations.
    pub fn solve_inner(&self, u: &mut [f64], max_iter: usize) -> usize {
        let n = self.len();
        self.project(u);
        let mut g = alloc::vec![0.0; n];
        let mut f = self.eval(u, Some(&mut g));
        let mut hist = [f; 10];
        let mut alpha = 1.0;
        let mut trial = alloc::vec![0.0; n];
        let mut g_new = alloc::vec![0.0; n];
        let mut d = alloc::vec![0.0; n];
        for it in 0..max_iter {
            let mut dmax: f64 = 0.0;
            for k in 0..n {
                let t = math::clamp(u[k] - alpha * g[k], self.lo_w[k], self.hi_w[k]);
                d[k] = t - u[k];
                dmax = dmax.max(math::abs(d[k]));
            }
            if dmax < 1e-7 {
                return it;
            }
            let gtd: f64 = g.iter().zip(&d).map(|(a, b)| a * b).sum();
            let fmax = hist.iter().copied().fold(f64::MIN, f64::max);
            let mut lam = 1.0;
            let mut f_new;
            loop {
                for k in 0..n {
                    trial[k] = u[k] + lam * d[k];
                }
                f_new = self.eval(&trial, None);
                if f_new <= fmax + 1e-4 * lam * gtd || lam < 1e-12 {
                    break;
                }
                lam *= 0.5;
            }
            self.eval(&trial, Some(&mut g_new));
            let (mut ss, mut sy) = (0.0, 0.0);
            for k in 0..n {
                let sk = trial[k] - u[k];
                ss += sk * sk;
                sy += sk * (g_new[k] - g[k]);
            }
            alpha = if sy > 0.0 {
                (ss / sy).clamp(1e-8, 1e10)
            } else {
                1e4
            };
            u.copy_from_slice(&trial);
            core::mem::swap(&mut g, &mut g_new);
            f = f_new;
            hist[it % hist.len()] = f;
        }
        max_iter
    }
}

/// The acausal optimum π_1 on a track.
#[derive(Debug, Clone, PartialEq)]
pub struct Optimum {
    /// The optimal P_g per step, W.
    pub gen_w: Vec<f64>,
    /// The ride replayed through [`simulate`].
    pub result: SimResult,
    /// The final multiplier λ (≈ p₁(T)).
    pub lambda: f64,
    /// Inner iterations used in total.
    pub iterations: usize,
    /// The π_2-best-p̂₁ start.
    pub start: BestConstant,
}

/// Solve π_1 on `track` from `soc0` to `soc_target` (see the module doc):
/// `outer` augmented-Lagrangian rounds of at most `inner` SPG iterations.
pub fn solve_optimum(
    p: &SeriesParams,
    track: &Track,
    soc0: f64,
    soc_target: f64,
    outer: usize,
    inner: usize,
) -> Optimum {
    let start = best_constant_p1(p, track, soc0, soc_target);
    let mut ocp = Ocp::new(p, track, soc0, soc_target);
    let v_oc = p.ocv_v(0.5 * (soc0 + soc_target));
    ocp.lambda = -p.cost_weight * start.p1_hat * v_oc * p.capacity_c();
    let mut u = start.result.gen_w.clone();
    let mut iterations = 0;
    for _ in 0..outer {
        iterations += ocp.solve_inner(&mut u, inner);
        let e = ocp.final_soc(&u) - soc_target;
        ocp.lambda += ocp.rho * e;
    }
    let result = simulate(p, track, soc0, &|_| soc0, &mut Replay::new(u.clone()));
    Optimum {
        gen_w: u,
        result,
        lambda: ocp.lambda,
        iterations,
        start,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::series::track::{TrackId, synthetic};

    fn short_track() -> Track {
        let t = synthetic(TrackId::T2, 7);
        // The first 400 s: the descent and the start of the climb.
        Track {
            dt_s: t.dt_s,
            speed_mps: t.speed_mps[600..1000].to_vec(),
            slope_rad: t.slope_rad[600..1000].to_vec(),
            route_slope_rad: t.route_slope_rad.clone(),
            route_step_m: t.route_step_m,
        }
    }

    #[test]
    fn adjoint_gradient_matches_finite_differences() {
        let p = SeriesParams::default();
        let t = short_track();
        let mut ocp = Ocp::new(&p, &t, 0.75, 0.74);
        ocp.lambda = -3e5;
        let n = ocp.len();
        let mut u: Vec<f64> = (0..n)
            .map(|k| 80.0 + 60.0 * math::sin(k as f64 / 17.0))
            .collect();
        ocp.project(&mut u);
        let mut g = alloc::vec![0.0; n];
        ocp.eval(&u, Some(&mut g));
        for &k in &[0usize, 1, 57, 200, n - 2, n - 1] {
            let h = 1e-3;
            let mut up = u.clone();
            up[k] += h;
            let mut dn = u.clone();
            dn[k] -= h;
            let fd = (ocp.eval(&up, None) - ocp.eval(&dn, None)) / (2.0 * h);
            assert!(
                (fd - g[k]).abs() < 1e-4 * (1.0 + g[k].abs()),
                "k={k}: fd {fd} adj {}",
                g[k]
            );
        }
        // The tail's terminal cost shapes the last controls' gradient (and
        // only the tail is different between the two).
        let mut bare = ocp.clone();
        bare.tail_steps = 0;
        let mut g0 = alloc::vec![0.0; n];
        bare.eval(&u, Some(&mut g0));
        assert!(
            g[n - 1] - g0[n - 1] > 0.2 * g[n - 1].abs(),
            "{} {}",
            g[n - 1],
            g0[n - 1]
        );
    }
}
