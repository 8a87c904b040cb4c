//! Closed-loop simulation of a series-bike policy along a [`Track`], and the
//! paper's indices (series paper, Eqs. (17)–(19)).
//!
//! The plant is the model of Section 3 on the track's 1 s grid: P_m(t) from
//! the track (exogenous), the commanded P_g put in the admissible box of
//! [`admissible_split`] (the cyclist is taken to produce exactly that, within
//! [P_g, P̄_g]), P_b = P_m − P_g, SoC by explicit Euler of Eq. (4) with the
//! exact circuit current (SoC moves by < 10⁻⁵ per step, so Euler's error is
//! negligible), HR by the exact ZOH of [`HeartModel`], and the cost
//! J = Σ (l(HR_{k+1}) − l(HR₀))·dt with the smooth l of Eq. (6), plus the
//! tail below. [`super::optimal`] optimises exactly this discrete model, so
//! costs compare like for like.
//!
//! # The cost is the exertion above rest
//!
//! l* of Eq. (5) is 0 below the threshold H̃R, and the paper's Tables 3–4
//! report Φ = 0 for the policies that keep the heart rate below it. The
//! smooth l of Eq. (6), fitted to l* over 60–200 bpm ([`super::cost`]), is not
//! 0 at rest: ≈ 11.9·ν at HR₀ = 60 bpm, the fit's residual there. Summed over
//! a ride that floor is a constant of the track (17 900 on T2's 25 min, about
//! three quarters of π_1's whole cost there), the same for every policy: it
//! says nothing about the policy and pulls every Φ (Eq. (17)) towards 100 %.
//! So J charges l(HR) − l(HR₀) (the tail below does the same). The offset is
//! a constant per step, so no policy or optimum changes, only the indices.
//!
//! # The heart-rate tail (a terminal cost on (x₂, x₃))
//!
//! The heart rate is a lagged response of the cyclist's power (Eqs. (7)–(8),
//! T₁ = 22 s, T₂ = 55 s), so effort made in the last minute shows in HR only
//! after T. Stopping J at T leaves that effort unpaid, and the acausal
//! optimum exploits it: before this tail, π_1 asked for 358 W on average
//! over T2's last 60 s and peaked at the last sample, above π_2 and π_s
//! (T1: 111 bpm against 66 and 80), the opposite of Tables 3–4. The rider
//! feels the effort whether or not the track has ended, so every ride is
//! charged with the response it leaves behind: from the terminal state
//! (x₂(T), x₃(T)) the heart model runs free (P_c = 0, hence P_g = 0 and, the
//! bike being parked, P_m = 0, P_b = 0: SoC does not move) for
//! [`tail_steps`] = ⌈6·max(T₁, T₂)/dt⌉ steps (330 s with Table 1's 55 s),
//! after which the slow mode is below e⁻⁶ ≈ 0.25 % of its value at T, and
//! J gains the terminal cost
//!
//! V(x(T)) = Σ_{j=1..M} (l(HR_{N+j}) − l(HR₀))·dt,
//!
//! see [`free_response`]. The resting cost l(HR₀) is subtracted because the
//! smooth l of Eq. (6) is not zero at rest (≈ 11.9·ν at 60 bpm): without it
//! every ride would gain the same 330 s of resting cost, which says nothing
//! about the policy and would only pull every Φ towards 100 %. With it,
//! V(x) → 0 as x → 0 (a ride ending at rest pays nothing more), V ≥ 0
//! (the free response of a non-negative P_c stays ≥ HR₀, l increases), and
//! V is the truncation of a convergent integral, so the tail's length only
//! matters to within its decay. The same V enters every policy's J, so Φ
//! (Eq. (17)) compares like with like, and ‖HR‖∞ (Eq. (18)) is taken over
//! the tail too: the heart rate may keep rising for tens of seconds after T.
//! Γ_SoC (Eq. (19)) is unchanged (SoC is frozen in the tail). This is a
//! departure from the paper's Eqs. (17)–(18), whose integral and supremum
//! stop at T; [`SimResult::tail_cost`] keeps the split visible.

use super::baseline::BaselinePolicy;
use super::causal::CausalPolicy;
use super::cost::SmoothCost;
use super::hamiltonian::HamiltonianPolicy;
use super::heart::HeartModel;
use super::params::{SeriesParams, admissible_split, battery_current_a, motor_power_w};
use super::policy::SeriesSensors;
use super::track::Track;
use crate::math;
use alloc::vec::Vec;

/// A policy that the simulator can drive: the requested P_g for one step.
pub trait SeriesPolicy {
    /// P_g requested for the step, W.
    fn request_w(&mut self, s: &SeriesSensors, dt_s: f64) -> f64;
}

impl SeriesPolicy for BaselinePolicy {
    fn request_w(&mut self, s: &SeriesSensors, dt_s: f64) -> f64 {
        self.step(s, dt_s).command.gen_power_w
    }
}

impl SeriesPolicy for HamiltonianPolicy {
    fn request_w(&mut self, s: &SeriesSensors, dt_s: f64) -> f64 {
        self.step(s, dt_s).command.gen_power_w
    }
}

impl SeriesPolicy for CausalPolicy {
    fn request_w(&mut self, s: &SeriesSensors, dt_s: f64) -> f64 {
        self.step(s, dt_s).command.gen_power_w
    }
}

/// An open-loop sequence of P_g (π_1's optimum replayed), W per step.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    /// P_g per step, W.
    pub gen_w: Vec<f64>,
    k: usize,
}

impl Replay {
    /// Replay `gen_w`.
    pub fn new(gen_w: Vec<f64>) -> Self {
        Self { gen_w, k: 0 }
    }
}

impl SeriesPolicy for Replay {
    fn request_w(&mut self, _s: &SeriesSensors, _dt_s: f64) -> f64 {
        let u = self.gen_w.get(self.k).copied().unwrap_or(0.0);
        self.k += 1;
        u
    }
}

/// Trajectories and totals of one simulated ride.
#[derive(Debug, Clone, PartialEq)]
pub struct SimResult {
    /// SoC at each sample (N + 1 values), fraction.
    pub soc: Vec<f64>,
    /// HR at each sample (N + 1 values), bpm.
    pub hr_bpm: Vec<f64>,
    /// P_g applied per step, W.
    pub gen_w: Vec<f64>,
    /// P_b per step, W.
    pub battery_w: Vec<f64>,
    /// Motor power served per step, W.
    pub motor_w: Vec<f64>,
    /// The ride's cost J: Σ l(HR) dt over the ride (Eq. (6)) plus the tail's
    /// terminal cost V(x(T)) (module doc); `cost − tail_cost` is the part
    /// before T.
    pub cost: f64,
    /// The terminal cost V(x(T)) of the free heart-rate response after T
    /// (module doc), included in `cost`.
    pub tail_cost: f64,
    /// HR of the free response after T, at T + dt, …, T + M·dt (M =
    /// [`tail_steps`]), bpm.
    pub hr_tail_bpm: Vec<f64>,
    /// ‖HR‖∞ over the ride and its tail, bpm (Eq. (18), module doc).
    pub hr_peak_bpm: f64,
    /// ∫ P_m dt of the served motor power, J.
    pub motor_energy_j: f64,
    /// Traction energy not served, J.
    pub shortfall_j: f64,
    /// Energy the friction brake took at the wheel, J: braking beyond the
    /// motor's limit (Eq. (3)'s clamp) plus the regeneration the battery
    /// could not take ([`super::params::Split::friction_w`], brought back to
    /// the wheel through 1/η_m).
    pub friction_brake_j: f64,
}

impl SimResult {
    /// SoC(T).
    pub fn final_soc(&self) -> f64 {
        *self.soc.last().unwrap_or(&0.0)
    }

    /// Γ_SoC of Eq. (19), %: 100·v_oc·Q_b/∫P_m dt·(SoC(T) − SoC°(T)), with
    /// v_oc at the target.
    pub fn gamma_soc_pct(&self, p: &SeriesParams, soc_target: f64) -> f64 {
        100.0 * p.ocv_v(soc_target) * p.capacity_c() / self.motor_energy_j.max(1.0)
            * (self.final_soc() - soc_target)
    }
}

/// How many steps of `dt_s` the heart-rate tail lasts: ⌈6·max(T₁, T₂)/dt⌉
/// (module doc), 330 for Table 1 and dt = 1 s; 0 for a non-positive or
/// non-finite `dt_s` (the heart model then holds its state and the tail would
/// never decay).
pub fn tail_steps(p: &SeriesParams, dt_s: f64) -> usize {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return 0;
    }
    let steps = TAIL_TIME_CONSTANTS * p.hr_t1_s.max(p.hr_t2_s) / dt_s;
    // Round up (the float-to-int cast truncates and saturates).
    let whole = steps as usize;
    if (whole as f64) < steps {
        whole + 1
    } else {
        whole
    }
}

/// The tail's length in units of the slower heart-rate time constant.
pub const TAIL_TIME_CONSTANTS: f64 = 6.0;

/// The free heart-rate response after T and what it costs (module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FreeResponse {
    /// V(x(T)) = Σ_{j=1..M} (l(HR_{N+j}) − l(HR₀))·dt.
    pub cost: f64,
    /// ∂V/∂(x₂, x₃) at x(T), for the optimiser's adjoint.
    pub grad: [f64; 2],
    /// The largest HR of the tail (HR₀ for an empty tail), bpm.
    pub hr_peak_bpm: f64,
}

/// The terminal cost of the state `x` = (x₂, x₃): run `heart` free (P_g = 0)
/// for `steps` steps and add (l(HR) − l(HR₀))·dt at each new sample (≥ 0
/// for any state reached from rest with P_g ≥ 0). The
/// gradient goes forward with the rows e₁ᵀAʲ, so nothing is stored; the HR
/// samples go to `on_sample` (the simulator keeps them).
pub fn free_response(
    heart: &HeartModel,
    cost: &SmoothCost,
    x: [f64; 2],
    steps: usize,
    mut on_sample: impl FnMut(f64),
) -> FreeResponse {
    let dt = heart.dt_s;
    let rest = cost.value(heart.hr_base_bpm);
    let a = heart.a;
    let mut out = FreeResponse {
        cost: 0.0,
        grad: [0.0, 0.0],
        hr_peak_bpm: heart.hr_base_bpm,
    };
    let mut x = x;
    // r = e₁ᵀAʲ: HR_{N+j} − HR₀ = r·x(T).
    let mut r = [1.0, 0.0];
    for _ in 0..steps {
        x = heart.step(x, 0.0);
        r = [
            r[0] * a[0][0] + r[1] * a[1][0],
            r[0] * a[0][1] + r[1] * a[1][1],
        ];
        let hr = heart.hr_bpm(x);
        let (l, dl) = cost.value_and_slope(hr);
        out.cost += dt * (l - rest);
        out.grad[0] += dt * dl * r[0];
        out.grad[1] += dt * dl * r[1];
        out.hr_peak_bpm = out.hr_peak_bpm.max(hr);
        on_sample(hr);
    }
    out
}

/// Φ of Eq. (17), %: 100·J(π)/J(π_b), with the costs of [`SimResult::cost`]
/// (each J includes its heart-rate tail, module doc).
pub fn phi_pct(cost: f64, baseline_cost: f64) -> f64 {
    // The ratio first: π_b against itself is then exactly 100.
    100.0 * (cost / baseline_cost)
}

/// Simulate `policy` along `track` from SoC `soc0` and HR at rest, then the
/// heart-rate tail after T (module doc). `soc_ref` gives SoC°(d) for the
/// sensors (π_s reads it).
pub fn simulate<P: SeriesPolicy + ?Sized>(
    p: &SeriesParams,
    track: &Track,
    soc0: f64,
    soc_ref: &dyn Fn(f64) -> f64,
    policy: &mut P,
) -> SimResult {
    let wheel = track.wheel_power_w(p);
    let pm: Vec<f64> = wheel.iter().map(|&pw| motor_power_w(p, pw)).collect();
    let dt = track.dt_s;
    let heart = HeartModel::new(p, dt);
    let cost_fn = SmoothCost::new(p);
    let rest = cost_fn.value(p.hr_base_bpm);
    let n = track.len();
    let dist = track.distance_m();
    let mut r = SimResult {
        soc: Vec::with_capacity(n + 1),
        hr_bpm: Vec::with_capacity(n + 1),
        gen_w: Vec::with_capacity(n),
        battery_w: Vec::with_capacity(n),
        motor_w: Vec::with_capacity(n),
        cost: 0.0,
        tail_cost: 0.0,
        hr_tail_bpm: Vec::new(),
        hr_peak_bpm: p.hr_base_bpm,
        motor_energy_j: 0.0,
        shortfall_j: 0.0,
        friction_brake_j: 0.0,
    };
    let mut soc = soc0;
    let mut x = [0.0, 0.0];
    r.soc.push(soc);
    r.hr_bpm.push(heart.hr_bpm(x));
    for k in 0..n {
        let sensors = SeriesSensors {
            soc,
            motor_power_w: pm[k],
            hr_bpm: heart.hr_bpm(x),
            distance_m: dist[k],
            soc_ref: soc_ref(dist[k]),
        };
        let req = policy.request_w(&sensors, dt);
        let split = admissible_split(p, soc, pm[k]);
        let u = math::clamp(req, split.gen_lo_w, split.gen_hi_w);
        let pb = split.motor_w - u;
        soc -= dt * battery_current_a(p, soc, pb).current_a / p.capacity_c();
        x = heart.step(x, u);
        let hr = heart.hr_bpm(x);
        r.cost += dt * (cost_fn.value(hr) - rest);
        r.hr_peak_bpm = r.hr_peak_bpm.max(hr);
        r.motor_energy_j += dt * split.motor_w;
        r.shortfall_j += dt * split.shortfall_w;
        let beyond_motor_w = (-wheel[k] - p.motor_power_max_w).max(0.0);
        r.friction_brake_j += dt * (beyond_motor_w + split.friction_w / p.motor_efficiency);
        r.soc.push(soc);
        r.hr_bpm.push(hr);
        r.gen_w.push(u);
        r.battery_w.push(pb);
        r.motor_w.push(split.motor_w);
    }
    // The heart-rate tail after T (module doc); SoC is frozen.
    let m = tail_steps(p, dt);
    let mut tail_hr = Vec::with_capacity(m);
    let tail = free_response(&heart, &cost_fn, x, m, |hr| tail_hr.push(hr));
    r.hr_tail_bpm = tail_hr;
    r.tail_cost = tail.cost;
    r.cost += tail.cost;
    r.hr_peak_bpm = r.hr_peak_bpm.max(tail.hr_peak_bpm);
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 600 s at a steady 5 m/s on the flat: P_m is well inside the battery's
    /// range, so any P_g from 0 to 250 W is admissible.
    fn steady_track() -> Track {
        Track {
            dt_s: 1.0,
            speed_mps: alloc::vec![5.0; 600],
            slope_rad: alloc::vec![0.0; 600],
            route_slope_rad: alloc::vec![0.0; 31],
            route_step_m: 100.0,
        }
    }

    /// A ride on which the cyclist never pedals (the battery carries it all)
    /// costs nothing: the cost is the exertion above rest (module doc). The
    /// smooth l's floor at HR₀ (≈ 11.9 per second) made it cost 7 000 here.
    #[test]
    fn a_ride_at_rest_costs_nothing_and_effort_costs_more() {
        let p = SeriesParams::default();
        let t = steady_track();
        let soc0 = 0.7;
        let rest = simulate(
            &p,
            &t,
            soc0,
            &|_| soc0,
            &mut Replay::new(alloc::vec![0.0; 600]),
        );
        assert_eq!(rest.hr_peak_bpm, p.hr_base_bpm);
        assert!(rest.cost.abs() < 1e-9, "{}", rest.cost);
        let work = simulate(
            &p,
            &t,
            soc0,
            &|_| soc0,
            &mut Replay::new(alloc::vec![100.0; 600]),
        );
        assert!(work.cost > 1.0, "{}", work.cost);
    }

    #[test]
    fn the_tail_lasts_six_slow_time_constants() {
        let p = SeriesParams::default();
        assert_eq!(tail_steps(&p, 1.0), 330);
        assert_eq!(tail_steps(&p, 0.7), 472); // ⌈330/0.7⌉
        assert_eq!(tail_steps(&p, 0.0), 0);
        assert_eq!(tail_steps(&p, f64::NAN), 0);
    }

    #[test]
    fn a_ride_ending_in_a_hard_effort_pays_for_the_heart_rate_it_leaves() {
        let p = SeriesParams::default();
        let t = steady_track();
        let n = t.len();
        let soc0 = 0.75;
        // The same 250 W effort for one minute, at the start or at the very
        // end (the last step, where the track brakes to a stop, excepted).
        let burst = |from: usize| {
            let mut u = alloc::vec![0.0; n];
            for v in &mut u[from..from + 60] {
                *v = 250.0;
            }
            Replay::new(u)
        };
        let early = simulate(&p, &t, soc0, &|_| soc0, &mut burst(0));
        let late = simulate(&p, &t, soc0, &|_| soc0, &mut burst(n - 61));
        let cost_fn = SmoothCost::new(&p);
        let before_t = |r: &SimResult| -> f64 {
            r.hr_bpm[1..]
                .iter()
                .map(|&h| t.dt_s * (cost_fn.value(h) - cost_fn.value(p.hr_base_bpm)))
                .sum()
        };
        // J = the ride's sum + the tail; the tail has 330 samples.
        for r in [&early, &late] {
            assert_eq!(r.hr_tail_bpm.len(), 330);
            assert!((r.cost - r.tail_cost - before_t(r)).abs() < 1e-6 * r.cost);
        }
        // The late effort's heart rate peaks after T, and is charged there.
        let last = *late.hr_bpm.last().unwrap();
        assert!(late.hr_peak_bpm > last + 2.0, "{} {last}", late.hr_peak_bpm);
        assert!(late.tail_cost > 0.5 * (late.cost - early.cost).abs().max(1.0));
        // Charged with the tail, the same effort costs the same wherever it
        // falls (to the tail's truncation); without the tail the late one
        // looked far cheaper.
        let (je, jl) = (early.cost, late.cost);
        let (re, rl) = (before_t(&early), before_t(&late));
        std::println!("with tail {je:.0} vs {jl:.0}; ride only {re:.0} vs {rl:.0}");
        assert_eq!(early.gen_w, burst(0).gen_w, "the box must not bind");
        assert_eq!(late.gen_w, burst(n - 61).gen_w, "the box must not bind");
        assert!((je - jl).abs() < 1e-3 * je, "{je} {jl}");
        assert!(re - rl > 0.1 * re, "{re} {rl}");
        // A ride that never asks for power ends at rest: no tail cost.
        let idle = simulate(
            &p,
            &t,
            soc0,
            &|_| soc0,
            &mut Replay::new(alloc::vec![0.0; n]),
        );
        assert_eq!(idle.tail_cost, 0.0);
        // SoC is frozen in the tail, so Γ_SoC uses SoC at T.
        assert_eq!(late.soc.len(), n + 1);
    }

    #[test]
    fn the_terminal_cost_gradient_matches_finite_differences() {
        let p = SeriesParams::default();
        let heart = HeartModel::new(&p, 1.0);
        let cost = SmoothCost::new(&p);
        for x in [[40.0, 0.5], [10.0, -0.2], [80.0, 0.0]] {
            let v = free_response(&heart, &cost, x, 330, |_| {});
            assert!(v.cost > 0.0);
            for i in 0..2 {
                let h = 1e-4;
                let (mut xp, mut xm) = (x, x);
                xp[i] += h;
                xm[i] -= h;
                let fd = (free_response(&heart, &cost, xp, 330, |_| {}).cost
                    - free_response(&heart, &cost, xm, 330, |_| {}).cost)
                    / (2.0 * h);
                assert!(
                    (fd - v.grad[i]).abs() < 1e-5 * (1.0 + fd.abs()),
                    "x {x:?} i {i}: {fd} vs {}",
                    v.grad[i]
                );
            }
        }
    }
}
