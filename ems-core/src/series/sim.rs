//! Closed-loop simulation of a series-bike policy along a [`Track`], and the
//! paper's indices (series paper, Eqs. (17)–(19)).
//!
//! The plant is the model of Section 3 on the track's 1 s grid: P_m(t) from
//! the track (exogenous), the commanded P_g put in the admissible box of
//! [`admissible_split`] (the cyclist is taken to produce exactly that, within
//! [P_g, P̄_g]), P_b = P_m − P_g, SoC by explicit Euler of Eq. (4) with the
//! exact circuit current (SoC moves by < 10⁻⁵ per step, so Euler's error is
//! negligible), HR by the exact ZOH of [`HeartModel`], and the cost
//! J = Σ l(HR_{k+1})·dt with the smooth l of Eq. (6). [`super::optimal`]
//! optimises exactly this discrete model, so costs compare like for like.

use super::baseline::BaselinePolicy;
use super::causal::CausalPolicy;
use super::cost::SmoothCost;
use super::hamiltonian::HamiltonianPolicy;
use super::heart::HeartModel;
use super::params::{SeriesParams, admissible_split, battery_current_a};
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
    /// Cumulated cost ∫ l(HR) dt (Eq. (6)).
    pub cost: f64,
    /// ‖HR‖∞, bpm (Eq. (18)).
    pub hr_peak_bpm: f64,
    /// ∫ P_m dt of the served motor power, J.
    pub motor_energy_j: f64,
    /// Traction energy not served, J.
    pub shortfall_j: f64,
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

/// Φ of Eq. (17), %: 100·J(π)/J(π_b).
pub fn phi_pct(cost: f64, baseline_cost: f64) -> f64 {
    100.0 * cost / baseline_cost
}

/// Simulate `policy` along `track` from SoC `soc0` and HR at rest. `soc_ref`
/// gives SoC°(d) for the sensors (π_s reads it).
pub fn simulate<P: SeriesPolicy + ?Sized>(
    p: &SeriesParams,
    track: &Track,
    soc0: f64,
    soc_ref: &dyn Fn(f64) -> f64,
    policy: &mut P,
) -> SimResult {
    let pm = track.motor_power_w(p);
    let dt = track.dt_s;
    let heart = HeartModel::new(p, dt);
    let cost_fn = SmoothCost::new(p);
    let n = track.len();
    let dist = track.distance_m();
    let mut r = SimResult {
        soc: Vec::with_capacity(n + 1),
        hr_bpm: Vec::with_capacity(n + 1),
        gen_w: Vec::with_capacity(n),
        battery_w: Vec::with_capacity(n),
        motor_w: Vec::with_capacity(n),
        cost: 0.0,
        hr_peak_bpm: p.hr_base_bpm,
        motor_energy_j: 0.0,
        shortfall_j: 0.0,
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
        r.cost += dt * cost_fn.value(hr);
        r.hr_peak_bpm = r.hr_peak_bpm.max(hr);
        r.motor_energy_j += dt * split.motor_w;
        r.shortfall_j += dt * split.shortfall_w;
        r.soc.push(soc);
        r.hr_bpm.push(hr);
        r.gen_w.push(u);
        r.battery_w.push(pb);
        r.motor_w.push(split.motor_w);
    }
    r
}
