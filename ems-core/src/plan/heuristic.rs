//! Admissible heuristics for the A* planner: the paper's Eq. (28) and a tighter
//! bound, a Lagrangian relaxation of the time budget solved by a coarse backward
//! dynamic programme over the remaining route.
//!
//! Both start from an identity that holds for every control (see [`super::model`]):
//! `P_e = (k_v/k_i)·T_em·x2 + R_c·i²`, and from the energy balance of Eq. (2):
//! `∫T_em·x2 dt = ΔT_kin + m·g·Δz + |T_0|·Δx1 + |α|·∫x2³ dt + β·∫x2² dt`.
//! With `c = k_v/k_i` the cost-to-go from (t, s, x2) is therefore
//! `E = c·(½J(x2_f² − x2²) + m·g·(z_f − z) + |T_0|·(x1_f − x1) + drag + viscous) + copper + aux·τ`
//! exactly, with τ = T − t and every term but `−c·½J·x2²` and the potential term
//! non-negative.
//!
//! **Eq. (28)** keeps `c·(−½J·x2² + m·g·Δz + |T_0|·Δx1)` and bounds the drag by
//! Eq. (23), `|α|·Δx1³/τ²` (Jensen), dropping the copper loss. Two details the paper
//! leaves open: the final position is free in `[D, L]` (route end L), so the
//! potential and friction terms take their minimum over `s_f ∈ [max(s, D), L]`;
//! and the final kinetic energy, ≥ 0, is dropped (a lower bound).
//!
//! **The Lagrangian chunk bound.** Eq. (28) misses the copper loss `R_c·i²`, which is
//! about a third of the energy on a climb, and it treats the route as one stretch. Cut
//! the rest of the route `[s, D]` into chunks of length Δs (boundaries `b_j`). On a chunk
//! crossed in moving time τ_j with speeds x2_a → x2_b at its ends (Δv = x2_b − x2_a),
//! Jensen and Cauchy–Schwarz give
//! `drag + viscous ≥ c·(|α|X³/τ_j² + β·X²/τ_j)` (X = chunk length in rad) and
//! `copper ≥ (R_c/k_i²)·max(0, A)²/τ_j` with
//! `A = J·Δv + (|T_0| − T_g,max)·τ_j + |α|X²/τ_j + β·X ≤ ∫T_em dt`
//! (T_g,max the largest slope torque on the chunk). The chunk times must satisfy
//! `Σ τ_j ≤ τ`; for any λ ≥ 0, weak duality gives
//! `E_rest ≥ min over speeds and times of Σ_j [chunk_j(Δv_j, τ_j) + λ·τ_j] − λ·τ`,
//! which no longer couples the chunks through time. The inner minimum is a backward
//! DP over boundary speed cells (width δv): from cell a to cell b the speed change is
//! at least `(b − a − 1)·δv`, and the chunk bound is non-decreasing in Δv, so the DP
//! value is a lower bound for every speed inside the cells. The minimum over τ_j is
//! taken over geometric τ intervals, each bounded below by its worst corner, so it is
//! a lower bound too (never a sampled minimum, which could overshoot). The DP is run for
//! a few λ (multiples of the flat-route dual value) and the heuristic takes the best.
//! The partial chunk between s and the next boundary keeps only the copper needed to
//! speed up from the current speed to the boundary speed (a closed form, see
//! `continue_from`); its other terms are ≥ 0 and dropped. Beyond D the DP goes on to the
//! farthest reachable point, with at each boundary the option to stop inside the next
//! chunk (the final position is free in [D, L]).
//!
//! Both bounds are admissible for the continuous model (every step above is an
//! inequality); the test `heuristics_never_exceed_the_cost_to_go_of_the_exact_optimum`
//! checks them against the exact optimum's cost-to-go along the optimum, and
//! `priced_heuristic_is_admissible_on_random_states` checks the priced form
//! ([`Heuristic::priced`]) on random states against a fine DP's cost-to-go.
//!
//! A second bound caps what a chunk can return: with `u ≥ 0` the battery takes at most
//! `(k_v·x2)²/(4R_c)` (Eq. 5 minimised over u), so a chunk's energy is at least
//! `−k_v²/(4R_c)·x2_max·X`; the DP takes the larger of the two bounds per chunk (this is
//! what limits the credit for the potential energy of a descent that the identity-based
//! bound hands out almost in full), and the same cap bounds the final kinetic energy.
//!
//! Known looseness (measured in docs/VALIDATION.md: 40–60 % of the optimum on hills,
//! negative on descents): the final kinetic energy is dropped (as if it could be
//! regenerated for free), the copper bound on braking assumes the drag of the top speed,
//! and each chunk gets one speed cell of slack.

use alloc::vec;
use alloc::vec::Vec;

use super::model::BikeModel;
use super::profile::Profile;

/// Margin on the top speed inside an edge (nodes are pruned at `x2_max`, the speed
/// between two nodes may overshoot it a little).
const SPEED_MARGIN: f64 = 1.1;

/// One chunk of the route as the bound sees it.
#[derive(Debug, Clone, Copy)]
struct ChunkGeometry {
    /// Length X, rad.
    x_rad: f64,
    /// Largest slope torque on the chunk, N·m.
    tg_max: f64,
    /// Smallest slope torque on the chunk, N·m.
    tg_min: f64,
}

/// Settings of the chunk bound.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundSettings {
    /// Chunk length Δs, m.
    pub chunk_m: f64,
    /// Speed cell width δv of the backward DP, rad/s.
    pub speed_cell_rad_s: f64,
    /// Ratio between successive τ interval ends (> 1).
    pub tau_ratio: f64,
    /// Multiples of the flat-route dual value λ₀ for which the DP is solved.
    pub lambda_multiples: [f64; 10],
}

impl Default for BoundSettings {
    fn default() -> Self {
        Self {
            chunk_m: 20.0,
            speed_cell_rad_s: 0.25,
            tau_ratio: 1.04,
            lambda_multiples: [0.0, 0.15, 0.3, 0.45, 0.6, 0.8, 1.0, 1.3, 1.8, 2.5],
        }
    }
}

/// The precomputed heuristic for one planning problem (route, time budget, distance).
#[derive(Debug, Clone)]
pub struct Heuristic {
    c: f64,
    half_j: f64,
    t0_abs: f64,
    alpha_abs: f64,
    beta: f64,
    mg: f64,
    rw: f64,
    aux_w: f64,
    duration_s: f64,
    target_m: f64,
    route_m: f64,
    /// Profile abscissae, m.
    point_s_m: Vec<f64>,
    /// Suffix minimum of Φ(s) = m·g·z(s) + |T_0|·s/R_w over `[s_i, L]` (exact per segment).
    phi_suffix_min: Vec<f64>,
    /// Chunk boundaries (a boundary at D), m.
    boundaries_m: Vec<f64>,
    lambdas: Vec<f64>,
    /// `v_table[(l * nb + j) * ns + a]` = DP value at boundary j, speed cell a, for λ_l.
    v_table: Vec<f64>,
    /// Prefix minimum over cells 0..=a of `v_table`.
    v_prefix_min: Vec<f64>,
    /// Per row (λ_l, boundary j): the speed-up price `2·(√(k(λ + k·a²)) + k·a)·J` of
    /// [`Heuristic::continue_from`] per rad/s, or NaN when `a < 0` (no speed-up bound).
    speedup_rate: Vec<f64>,
    /// Suffix minimum over cells b..ns of `speedup_rate·b·δv + v_table[b]`: with it
    /// [`Heuristic::continue_from`] is two look-ups instead of a loop over the cells.
    v_speedup_suffix_min: Vec<f64>,
    /// Number of speed cells ns.
    n_cells: usize,
    /// Speed cell width, rad/s.
    cell_rad_s: f64,
    /// Largest slope torque on the chunk that ends at boundary j (j ≥ 1), N·m.
    chunk_tg_max: Vec<f64>,
    inertia: f64,
    /// k_v²/(4·R_c): the most power regeneration can return per unit x2², W·s²/rad².
    regen_w_per_rad2_s2: f64,
    /// Top speed with margin, rad/s.
    regen_speed_rad_s: f64,
    use_chunks: bool,
}

/// Φ(s) = m·g·z(s) + |T_0|·s/R_w: the potential and friction work from 0 to s, J.
#[inline]
fn phi(profile: &Profile, mg: f64, t0_over_rw: f64, s_m: f64) -> f64 {
    mg * profile.z(s_m) + t0_over_rw * s_m
}

/// Exact minimum of Φ over `[a, b]`: Φ is quadratic on each profile segment (the slope
/// is linear), so its minimum is at an end or where Φ' = m·g·σ(s) + |T_0|/R_w = 0.
fn phi_min(profile: &Profile, mg: f64, t0_over_rw: f64, a: f64, b: f64) -> f64 {
    let f = |s: f64| phi(profile, mg, t0_over_rw, s);
    let mut best = f(a).min(f(b));
    let pts = profile.s_points_m();
    let sl = profile.slope_points();
    let i0 = pts.partition_point(|&p| p <= a).saturating_sub(1);
    let mut i = i0;
    while i + 1 < pts.len() && pts[i] < b {
        let (sa, sb) = (pts[i].max(a), pts[i + 1].min(b));
        best = best.min(f(sa)).min(f(sb));
        // Root of the linear Φ' on this segment.
        let (d0, d1) = (mg * sl[i] + t0_over_rw, mg * sl[i + 1] + t0_over_rw);
        if d0 < 0.0 && d1 > 0.0 {
            let r = pts[i] + (pts[i + 1] - pts[i]) * d0 / (d0 - d1);
            if r > sa && r < sb {
                best = best.min(f(r));
            }
        }
        i += 1;
    }
    best
}

impl Heuristic {
    /// Precompute the heuristic for a ride of `duration_s` that must reach `target_m`
    /// (≤ the route length) with speeds up to `max_speed_rad_s`.
    /// `with_chunk_bound = false` gives the paper's Eq. (28) alone.
    pub fn new(
        model: &BikeModel,
        profile: &Profile,
        duration_s: f64,
        target_m: f64,
        max_speed_rad_s: f64,
        settings: &BoundSettings,
        with_chunk_bound: bool,
    ) -> Self {
        let rw = model.wheel_radius_m;
        let t0_abs = -model.friction_total_nm();
        let mg = model.mass_kg * crate::math::G_MPS2;
        let route_m = profile.length_m();
        let point_s_m: Vec<f64> = profile.s_points_m().to_vec();
        let n = point_s_m.len();
        let mut phi_suffix_min = vec![0.0; n];
        phi_suffix_min[n - 1] = phi(profile, mg, t0_abs / rw, route_m);
        for i in (0..n - 1).rev() {
            let seg = phi_min(profile, mg, t0_abs / rw, point_s_m[i], point_s_m[i + 1]);
            phi_suffix_min[i] = seg.min(phi_suffix_min[i + 1]);
        }
        let mut h = Self {
            c: model.kv_over_ki(),
            half_j: 0.5 * model.inertia_kg_m2,
            t0_abs,
            alpha_abs: -model.drag_coeff_nm_s2_per_rad2,
            beta: model.viscous_nm_s_per_rad,
            mg,
            rw,
            aux_w: model.aux_power_w,
            duration_s,
            target_m,
            route_m,
            point_s_m,
            phi_suffix_min,
            boundaries_m: Vec::new(),
            lambdas: Vec::new(),
            v_table: Vec::new(),
            v_prefix_min: Vec::new(),
            speedup_rate: Vec::new(),
            v_speedup_suffix_min: Vec::new(),
            n_cells: 0,
            cell_rad_s: 1.0,
            chunk_tg_max: Vec::new(),
            inertia: model.inertia_kg_m2,
            regen_w_per_rad2_s2: 0.0,
            regen_speed_rad_s: 0.0,
            use_chunks: with_chunk_bound,
        };
        if with_chunk_bound {
            h.build_chunks(model, profile, max_speed_rad_s, settings, None);
        }
        h
    }

    /// The chunk bound of a *priced* problem, for the distance-indexed search of
    /// [`super::astar`]: a lower bound of the cost-to-go `E + p·τ` from a state
    /// `(s, x2)` to a stop anywhere in `[D, L]` (`D = target_m`), for a fixed price of time
    /// `p = price_w` (W; the search's Lagrange multiplier λ plus the auxiliary load).
    ///
    /// It is the backward DP of the module docs with a single multiplier `p` and the
    /// route cut at D: once time is priced there is no time budget left to dualise, so
    /// the weak-duality step is an equality and the bound is tight up to the per-chunk
    /// relaxations (Jensen on the drag, Cauchy–Schwarz on the copper loss, one speed
    /// cell of slack, the largest slope torque of the chunk). `duration_s` only bounds
    /// the τ intervals that are resolved (and the farthest boundary beyond D); beyond
    /// them the bound falls back to `p·τ` (still a lower bound).
    pub fn priced(
        model: &BikeModel,
        profile: &Profile,
        duration_s: f64,
        target_m: f64,
        max_speed_rad_s: f64,
        settings: &BoundSettings,
        price_w: f64,
    ) -> Self {
        let mut h = Self::new(
            model,
            profile,
            duration_s,
            target_m,
            max_speed_rad_s,
            settings,
            false,
        );
        h.aux_w = 0.0;
        h.use_chunks = true;
        h.build_chunks(
            model,
            profile,
            max_speed_rad_s,
            settings,
            Some(price_w.max(0.0)),
        );
        h
    }

    /// The priced lower bound of [`Heuristic::priced`] at angle `x1_rad` and speed
    /// `x2_rad_s`, J: [`Heuristic::value_j`] without the dualised budget (no `−λ·τ`):
    /// `−c·½J·x2²` plus `c·(Φ(b) − Φ(s))` to the next chunk boundary `b` and the DP
    /// value from there, or, at or beyond D, the smaller of that and stopping before
    /// `b` (which is ≤ 0: stopping here costs nothing more).
    pub fn priced_value_j(&self, profile: &Profile, x1_rad: f64, x2_rad_s: f64) -> f64 {
        let common = -self.c * self.half_j * x2_rad_s * x2_rad_s;
        common
            + self.chunk_part(profile, x1_rad * self.rw, x2_rad_s, |next| {
                self.continue_from(0, next, x2_rad_s)
            })
    }

    /// The chunk bound's part from position `s_m` at speed `x2_rad_s`, J, shared by the
    /// priced and the budgeted forms: `c·(Φ(b) − Φ(s))` to the next chunk boundary `b`
    /// plus `cont(index of b)` (the DP value from there), or, at or beyond D, the smaller
    /// of that and stopping before `b`; beyond the last boundary, stopping anywhere up to
    /// the route end.
    fn chunk_part(
        &self,
        profile: &Profile,
        s_m: f64,
        x2_rad_s: f64,
        cont: impl Fn(usize) -> f64,
    ) -> f64 {
        let b = &self.boundaries_m;
        let next = b.partition_point(|&p| p <= s_m);
        let here = self.phi_at(profile, s_m);
        if next >= b.len() {
            let x = (self.route_m - s_m).max(0.0) / self.rw;
            return self.stop_value(
                self.c * (self.phi_min_from(profile, s_m) - here),
                x2_rad_s,
                x,
            );
        }
        let pass = self.c * (self.phi_at(profile, b[next]) - here) + cont(next);
        if s_m >= self.target_m {
            let k = self.t0_abs / self.rw;
            let x = (b[next] - s_m).max(0.0) / self.rw;
            let stop_here = self.c * (phi_min(profile, self.mg, k, s_m, b[next]) - here);
            pass.min(self.stop_value(stop_here, x2_rad_s, x))
        } else {
            pass
        }
    }

    /// Φ(s), J.
    fn phi_at(&self, profile: &Profile, s_m: f64) -> f64 {
        phi(profile, self.mg, self.t0_abs / self.rw, s_m)
    }

    /// min over s_f ∈ [max(s, D), L] of Φ(s_f).
    fn phi_min_from(&self, profile: &Profile, s_m: f64) -> f64 {
        let from = s_m.max(self.target_m);
        if from >= self.route_m {
            return self.phi_at(profile, self.route_m);
        }
        let i = self.point_s_m.partition_point(|&p| p <= from);
        let k = self.t0_abs / self.rw;
        let head = if i < self.point_s_m.len() {
            phi_min(profile, self.mg, k, from, self.point_s_m[i])
        } else {
            self.phi_at(profile, from)
        };
        if i < self.phi_suffix_min.len() {
            head.min(self.phi_suffix_min[i])
        } else {
            head
        }
    }

    fn build_chunks(
        &mut self,
        model: &BikeModel,
        profile: &Profile,
        max_speed_rad_s: f64,
        st: &BoundSettings,
        fixed_lambda: Option<f64>,
    ) {
        let d = self.target_m;
        let step = st.chunk_m.max(1.0);
        // Boundaries every Δs up to D, one at D, then on to the farthest reachable point
        // (top speed with a 10 % margin over the whole budget) or the route end.
        let s_end = self
            .route_m
            .min(d.max(1.1 * max_speed_rad_s * self.rw * self.duration_s));
        let mut b = Vec::new();
        let mut s = 0.0;
        while s < d - 1e-9 {
            b.push(s);
            s += step;
        }
        b.push(d);
        let mut s = d + step;
        while s < s_end - 1e-9 {
            b.push(s);
            s += step;
        }
        if s_end > d + 1e-9 {
            b.push(s_end);
        }
        let nb = b.len();
        let dv = st.speed_cell_rad_s;
        let nv = libm::ceil(max_speed_rad_s / dv) as usize + 3;
        let jj = 2.0 * self.half_j;
        let k_cu = model.coil_resistance_ohm
            / (model.current_const_nm_per_a * model.current_const_nm_per_a);
        let kphi = self.t0_abs / self.rw;
        // Flat-route dual value λ₀: minus the derivative of the one-chunk flat bound
        // with respect to the time, at the full budget.
        let x_all = d / self.rw;
        let flat = |tau: f64| {
            let bb = self.t0_abs * tau + self.alpha_abs * x_all * x_all / tau + self.beta * x_all;
            self.c
                * (self.alpha_abs * x_all * x_all * x_all / (tau * tau)
                    + self.beta * x_all * x_all / tau)
                + k_cu * bb * bb / tau
        };
        let t = self.duration_s;
        let lambda0 = ((flat(0.99 * t) - flat(1.01 * t)) / (0.02 * t)).max(1.0);
        self.lambdas = match fixed_lambda {
            Some(l) => vec![l],
            None => st.lambda_multiples.iter().map(|m| m * lambda0).collect(),
        };
        let nl = self.lambdas.len();
        let ns = nv + 1;
        self.n_cells = ns;
        self.cell_rad_s = dv;
        self.v_table = vec![0.0; nl * nb * ns];
        self.chunk_tg_max = vec![0.0; nb];
        // Chunk geometry: length (rad), largest slope torque, exact Φ change, and for
        // boundaries at or beyond D the value of stopping inside the next chunk.
        let mut chunks = Vec::with_capacity(nb);
        let mut stop = vec![f64::INFINITY; nb];
        // Length (rad) of the piece in which a stop at boundary j may end.
        let mut stop_x = vec![0.0; nb];
        for j in 0..nb - 1 {
            let (a, e) = (b[j], b[j + 1]);
            let (slope_min, slope_max) = profile.slope_range(a, e);
            let tg_max = model.slope_torque_nm(slope_min);
            let tg_min = model.slope_torque_nm(slope_max);
            let dphi = self.c * (self.phi_at(profile, e) - self.phi_at(profile, a));
            chunks.push(((e - a) / self.rw, tg_max, tg_min, dphi));
            self.chunk_tg_max[j + 1] = tg_max;
            if a >= d - 1e-9 {
                stop[j] =
                    self.c * (phi_min(profile, self.mg, kphi, a, e) - self.phi_at(profile, a));
                stop_x[j] = (e - a) / self.rw;
            }
        }
        stop[nb - 1] =
            self.c * (self.phi_min_from(profile, b[nb - 1]) - self.phi_at(profile, b[nb - 1]));
        stop_x[nb - 1] = (self.route_m - b[nb - 1]).max(0.0) / self.rw;
        self.regen_w_per_rad2_s2 = model.speed_const_v_s_per_rad * model.speed_const_v_s_per_rad
            / (4.0 * model.coil_resistance_ohm);
        self.regen_speed_rad_s = SPEED_MARGIN * max_speed_rad_s;
        // Value of stopping after boundary j with a speed in cell a (see `stop_value`).
        let stop_at =
            |h: &Self, j: usize, a: usize| h.stop_value(stop[j], a as f64 * dv, stop_x[j]);
        let n_dv = 2 * nv + 1; // index n + nv for n = b − a in −nv..=nv
        let mut psi = vec![0.0; n_dv];
        // Per n: the kinetic parts `J·(n ∓ 1)·δv` of the bounds A_lb and A_ub of
        // [`Heuristic::chunk_psi`] (one speed cell of slack each way).
        let offsets: Vec<(f64, f64)> = (0..n_dv)
            .map(|idx| {
                let n = idx as f64 - nv as f64;
                (jj * (n - 1.0) * dv, jj * (n + 1.0) * dv)
            })
            .collect();
        // (b + 1)² per cell b of the DP's kinetic cap.
        let hi_sq: Vec<f64> = (0..=nv)
            .map(|b| ((b + 1) as f64) * ((b + 1) as f64))
            .collect();
        let mut v_next = vec![0.0; nv + 1];
        let mut v_cur = vec![0.0; nv + 1];
        let ratio = st.tau_ratio.max(1.001);
        for (l, &lambda) in self.lambdas.iter().enumerate() {
            for (a, v) in v_next.iter_mut().enumerate() {
                *v = stop_at(self, nb - 1, a);
            }
            let last = (l * nb + nb - 1) * ns;
            self.v_table[last..last + ns].copy_from_slice(&v_next);
            for j in (0..nb - 1).rev() {
                let (x, tg_max, tg_min, dphi) = chunks[j];
                // Second bound of the chunk (see the module docs): the battery takes at
                // most k_v²/(4R_c)·x2_max·X whatever the control, minus the box's largest
                // kinetic-energy gain that the telescoped term will add back.
                let regen_floor = -self.regen_w_per_rad2_s2 * self.regen_speed_rad_s * x
                    + lambda * x / self.regen_speed_rad_s;
                let ck = self.c * self.half_j * dv * dv;
                let geo = ChunkGeometry {
                    x_rad: x,
                    tg_max,
                    tg_min,
                };
                self.chunk_psi(
                    &geo,
                    lambda,
                    k_cu,
                    &offsets,
                    max_speed_rad_s,
                    ratio,
                    &mut psi,
                );
                for a in 0..=nv {
                    let mut best = if stop[j].is_finite() {
                        stop_at(self, j, a)
                    } else {
                        f64::INFINITY
                    };
                    let lo = a as f64;
                    let lo_sq = lo * lo;
                    let row = &psi[nv - a..=2 * nv - a];
                    for ((&p, &h2), &vn) in row.iter().zip(&hi_sq).zip(&v_next) {
                        let alt = regen_floor - ck * (h2 - lo_sq);
                        let bound = p + dphi;
                        let v = if bound > alt { bound } else { alt } + vn;
                        if v < best {
                            best = v;
                        }
                    }
                    v_cur[a] = best;
                }
                let at = (l * nb + j) * ns;
                self.v_table[at..at + ns].copy_from_slice(&v_cur);
                core::mem::swap(&mut v_cur, &mut v_next);
            }
        }
        self.boundaries_m = b;
        self.v_prefix_min = self.v_table.clone();
        for row in self.v_prefix_min.chunks_mut(ns) {
            for a in 1..ns {
                row[a] = row[a].min(row[a - 1]);
            }
        }
        self.speedup_rate = (0..nl * nb)
            .map(|r| {
                let (l, j) = (r / nb, r % nb);
                let a = self.t0_abs - self.chunk_tg_max[j];
                if a < 0.0 {
                    return f64::NAN;
                }
                let root = libm::sqrt(k_cu * (self.lambdas[l] + k_cu * a * a)) + k_cu * a;
                2.0 * root * self.inertia
            })
            .collect();
        self.v_speedup_suffix_min = vec![f64::INFINITY; nl * nb * ns];
        for r in 0..nl * nb {
            let rate = self.speedup_rate[r];
            if rate.is_nan() {
                continue;
            }
            let row = r * ns;
            let mut best = f64::INFINITY;
            for b in (0..ns).rev() {
                best = best.min(rate * (b as f64 * dv) + self.v_table[row + b]);
                self.v_speedup_suffix_min[row + b] = best;
            }
        }
    }

    /// Value of ending the ride in a piece of length `x_rad` entered at speed ≥ `v_rad_s`,
    /// measured like the DP (the kinetic energy at entry already credited through the
    /// telescoped `−c·½J·x2²`): the larger of two lower bounds of the piece's cost,
    /// `phi_part` (the energy identity with the final kinetic energy, drag and copper
    /// dropped) and `c·½J·v² − k_v²/(4R_c)·x2_max·X`: with `u ≥ 0` the battery can take at
    /// most `(k_v·x2)²/(4R_c)` (Eq. 5 minimised over u), and `∫x2² dt ≤ x2_max·X`. The
    /// second says that kinetic energy left at the end of the route cannot all be
    /// regenerated in the last metres.
    fn stop_value(&self, phi_part: f64, v_rad_s: f64, x_rad: f64) -> f64 {
        let regen = self.regen_w_per_rad2_s2 * self.regen_speed_rad_s * x_rad;
        phi_part.max(self.c * self.half_j * v_rad_s * v_rad_s - regen)
    }

    /// Lower bound of the DP value from the exact speed `x2_rad_s` short of boundary
    /// `next`, for λ index `l`: the partial chunk up to the boundary costs at least
    /// `min_τ [λ·τ + (R_c/k_i²)·max(0, q + a·τ)²/τ] = 2q·(√(k(λ + k·a²)) + k·a)` for a
    /// speed-up `q = J·(v_b − x2) > 0` and `a = |T_0| − T_g,max ≥ 0` (else 0): one cannot
    /// reach a high speed at the boundary for free.
    ///
    /// For the cells `b > a0` above the current one the speed-up `q` is positive, and
    /// `2q·root + V_b = (rate·b·δv + V_b) − rate·x2` with `rate = 2·root·J`: the minimum
    /// over those b is a suffix minimum precomputed at the build.
    fn continue_from(&self, l: usize, next: usize, x2_rad_s: f64) -> f64 {
        let nb = self.boundaries_m.len();
        let ns = self.n_cells;
        let r = l * nb + next;
        let row = r * ns;
        let a0 = ((x2_rad_s / self.cell_rad_s) as usize).min(ns - 1);
        let rate = self.speedup_rate[r];
        if rate.is_nan() {
            return self.v_prefix_min[row + ns - 1];
        }
        let here = self.v_prefix_min[row + a0];
        if a0 + 1 < ns {
            here.min(self.v_speedup_suffix_min[row + a0 + 1] - rate * x2_rad_s)
        } else {
            here
        }
    }

    /// Lower bound of one chunk's cost plus λ·τ, for every cell difference n = b − a,
    /// written to `psi[n + nv]`.
    ///
    /// The copper term uses both sides of `∫T_em dt`: the lower bound `A_lb` (a climb
    /// needs motoring current) and the upper bound
    /// `A_ub = J·Δv_max + (|T_0| − T_g,min)·τ + (|α|·x2_max + β)·X` (a descent that
    /// does not speed the bike up needs braking current, since `∫x2² dt ≤ x2_max·X`).
    #[allow(clippy::too_many_arguments)]
    fn chunk_psi(
        &self,
        geo: &ChunkGeometry,
        lambda: f64,
        k_cu: f64,
        offsets: &[(f64, f64)],
        max_speed_rad_s: f64,
        ratio: f64,
        psi: &mut [f64],
    ) {
        let x_rad = geo.x_rad;
        let a_coef = self.t0_abs - geo.tg_max;
        let b_coef = self.alpha_abs * x_rad * x_rad;
        let c_lin = self.beta * x_rad;
        let vmax = SPEED_MARGIN * max_speed_rad_s.max(1e-3);
        let ub_coef = self.t0_abs - geo.tg_min;
        let ub_const = (self.alpha_abs * vmax + self.beta) * x_rad;
        let phi = |tau: f64| {
            self.c
                * (self.alpha_abs * x_rad * x_rad * x_rad / (tau * tau)
                    + self.beta * x_rad * x_rad / tau)
        };
        // Smallest A-offset B(τ) = a·τ + b/τ + βX over [lo, hi].
        let b_min = |lo: f64, hi: f64| {
            let tau = if a_coef > 0.0 && b_coef > 0.0 {
                crate::math::clamp(libm::sqrt(b_coef / a_coef), lo, hi)
            } else if a_coef > 0.0 {
                lo
            } else {
                hi
            };
            a_coef * tau + b_coef / tau + c_lin
        };
        psi.iter_mut().for_each(|p| *p = f64::INFINITY);
        let tau0 = x_rad / vmax;
        let tau_end = self.duration_s.max(tau0 * 2.0);
        let mut lo = 0.0;
        let mut hi = tau0;
        loop {
            let base = phi(hi) + lambda * lo;
            let bmin = b_min(lo.max(1e-9), hi);
            // Largest A_ub offset over [lo, hi] (linear in τ).
            let ub_max = ub_coef * if ub_coef > 0.0 { hi } else { lo } + ub_const;
            let mut worst_best = f64::NEG_INFINITY;
            // The hottest loop of the build: plain comparisons instead of the NaN-aware
            // f64::max (every operand here is a number), offsets from the table.
            for (p, &(lb_off, ub_off)) in psi.iter_mut().zip(offsets) {
                let a_lb = lb_off + bmin;
                let neg_a_ub = -(ub_off + ub_max);
                let mag = if a_lb > neg_a_ub { a_lb } else { neg_a_ub };
                let cu = if mag > 0.0 {
                    k_cu * mag * mag / hi
                } else {
                    0.0
                };
                let v = base + cu;
                if v < *p {
                    *p = v;
                }
                if *p > worst_best {
                    worst_best = *p;
                }
            }
            if hi >= tau_end || (lambda > 0.0 && lambda * hi >= worst_best) {
                break;
            }
            lo = hi;
            hi *= ratio;
        }
        // τ beyond the last interval: every term but λ·τ is ≥ 0.
        let tail = lambda * hi;
        for p in psi.iter_mut() {
            if tail < *p {
                *p = tail;
            }
        }
    }

    /// The paper's Eq. (28) heuristic (generalised to a free final position in [D, L]
    /// and to the auxiliary load), J, at time `t_s`, angle `x1_rad`, speed `x2_rad_s`.
    pub fn eq28_j(&self, profile: &Profile, t_s: f64, x1_rad: f64, x2_rad_s: f64) -> f64 {
        let tau = self.duration_s - t_s;
        if tau <= 0.0 {
            return 0.0;
        }
        self.base_j(profile, tau, x1_rad, x2_rad_s) + self.drag_jensen_j(tau, x1_rad)
    }

    fn base_j(&self, profile: &Profile, tau: f64, x1_rad: f64, x2_rad_s: f64) -> f64 {
        let s = x1_rad * self.rw;
        let phi_here = self.mg * profile.z(s) + self.t0_abs * x1_rad;
        self.aux_w * tau
            + self.c
                * (-self.half_j * x2_rad_s * x2_rad_s + self.phi_min_from(profile, s) - phi_here)
    }

    fn drag_jensen_j(&self, tau: f64, x1_rad: f64) -> f64 {
        let x = (self.target_m / self.rw - x1_rad).max(0.0);
        self.c * (self.alpha_abs * x * x * x / (tau * tau) + self.beta * x * x / tau)
    }

    /// Diagnostics: (λ, bound from the start at rest) for every λ of the chunk bound.
    pub fn dual_values_at_start(&self) -> Vec<(f64, f64)> {
        let nb = self.boundaries_m.len();
        (0..self.lambdas.len())
            .map(|l| {
                let lam = self.lambdas[l];
                let next = if nb > 1 { 1 } else { 0 };
                (
                    lam,
                    self.continue_from(l, next, 0.0) - lam * self.duration_s,
                )
            })
            .collect()
    }

    /// The planner's heuristic, J: the larger of Eq. (28) and the chunk bound.
    pub fn value_j(&self, profile: &Profile, t_s: f64, x1_rad: f64, x2_rad_s: f64) -> f64 {
        let tau = self.duration_s - t_s;
        if tau <= 0.0 {
            return 0.0;
        }
        let eq28 = self.base_j(profile, tau, x1_rad, x2_rad_s) + self.drag_jensen_j(tau, x1_rad);
        if !self.use_chunks {
            return eq28;
        }
        let common = self.aux_w * tau - self.c * self.half_j * x2_rad_s * x2_rad_s;
        // The dualised budget: the best of the λ_l, each paying −λ_l·τ.
        let chunk = self.chunk_part(profile, x1_rad * self.rw, x2_rad_s, |next| {
            let mut cont = f64::NEG_INFINITY;
            for (l, &lambda) in self.lambdas.iter().enumerate() {
                cont = cont.max(self.continue_from(l, next, x2_rad_s) - lambda * tau);
            }
            cont
        });
        eq28.max(common + chunk)
    }
}
