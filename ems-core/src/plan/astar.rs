//! The A* search of the planner: a distance-indexed graph with the time budget priced
//! by a Lagrange multiplier.
//!
//! **Why not the paper's time grid.** Section 4 samples time (Eq. 17), state (Eq. 18)
//! and voltage (Eqs. 19–20) and runs A* with the bound of Eq. (28). Every time layer
//! then holds a wide band of positions whose costs differ by less than the heuristic's
//! error, and the search grows exponentially with the distance (the previous version
//! of this module: 2.8 M nodes for 250 m, the 1 km ride out of reach).
//!
//! **Priced time.** Minimise `E + λ·T` instead of `E` subject to `T = T_budget`
//! (Lagrangian relaxation of the average-speed constraint, Eq. 10). For a fixed
//! price λ (W) the time is no longer part of the state: a state is the position and
//! speed, and two states at the same position with about the same speed can be merged
//! keeping the cheaper one (dominance), so the graph is polynomial: position layers ×
//! speed cells × voltage levels. The arrival time `T(λ)` is non-increasing in λ (the
//! usual monotonicity of a parametric optimum: for `λ₁ < λ₂`, optimality of each plan
//! at its own price gives `(λ₂ − λ₁)·(T₁ − T₂) ≥ 0`). [`Search::run`] finds the price
//! coarse-to-fine: a safeguarded secant on `T(λ) − T_budget` against `ln λ` (Illinois
//! regula falsi once bracketed) first on a graph [`AstarSettings::coarse_factor`] times
//! coarser (Δs, Δx2, Δu), then on this graph starting from the interpolated coarse
//! price, in a speed band of ±[`AstarSettings::band_rad_s`] around the coarse plans,
//! until the plan arrives within [`AstarSettings::time_tol_s`] (or
//! [`AstarSettings::time_tol_frac`] of T) of the budget. The graph is discrete, so
//! `T(λ)` has plateaus and jumps (and with merged cells is only roughly monotone): the
//! secant before a bracket is the chord from the first point of the pass, and the
//! coarse chord seeds the fine pass. Both ends of the final bracket are corrected to
//! the exact distance and re-simulated (a plan that rolls past the route end is shifted
//! to end at L), and the cheaper is returned. The band is a restriction of the graph, not a bound: its
//! effect on the energy is measured in docs/VALIDATION.md (Table 4).
//!
//! **The graph.** Layers are the positions `s_j = j·Δs` (`Δs` =
//! [`AstarSettings::ds_m`], the last one at D exactly). A node is the state on crossing
//! `s_j` and the voltage knot in force there (Eq. 19: `u ∈ {0, Δu, …, u_max}`). An edge
//! chooses the next knot `u_{j+1}` and holds the piecewise-affine voltage of Eq. (20):
//! linear *in time* from `u_j` towards `u_{j+1}` over the time `τ_r` the bike is
//! predicted to need to reach `s_{j+1}` (from the acceleration at the mean voltage), and
//! held at `u_{j+1}` if the crossing comes later; the crossing is found inside the last
//! RK4 step ([`Search::edge`]), and the voltage in force there (`u_{j+1}`, or the ramp's
//! value if the bike crossed early) is the next edge's start. So each edge is one or two
//! exact segments of a continuous piecewise-affine control, found in one pass of RK4
//! steps (the first version iterated Newton on a ramp that depends on its own end time:
//! 4× the instructions), and the returned knots re-simulate the path the search costed
//! (`an_edge_is_what_its_knots_cost_on_a_fine_simulation`). Nodes keep their exact
//! continuous state (the "hybrid A*" of
//! Dolgov et al. 2008); the cells (layer, speed cell Δx2, knot) only merge nodes: per
//! cell the node of smallest `f = g + h` is kept, with `g = E + λ·t`.
//!
//! **Heuristic.** [`Heuristic::priced`]: the Lagrangian chunk bound of
//! [`super::heuristic`] with the single multiplier λ (no duality gap left to pay for)
//! and the route cut at D, evaluated at the node's exact state. It is admissible by
//! construction (every step is an inequality on the continuous model) and checked on
//! random states against the priced cost-to-go of a fine search
//! (`priced_heuristic_is_admissible_on_random_states`). A* is run with `f = g + w·h`;
//! `w = 1` is A* proper.
//!
//! **Free final position.** The ride may end anywhere in `[D, L]` (Section 3.1; on a
//! descent the optimum rides on past D and regenerates), so the layers go on beyond D
//! to the route end, and every node generated at or beyond D also enters the open list
//! as a *stop* (a goal with `h = 0`). A stop is popped only when no open node's
//! `f` is lower, so with an admissible heuristic the first stop popped is optimal on the
//! (merged) graph even though regeneration makes edge costs negative.
//!
//! **Defaults and what they cost** (docs/VALIDATION.md, Table 4): Δs = 10 m, growing
//! from 1 m at the start; Δu = 4 V; speed cells of 0.25 rad/s; voltage cells of 16 V
//! (nodes whose voltages in force differ by less are merged: the fully merged cell was
//! 0.3–0.6 % dearer on hills, one cell per knot 4× the nodes); RK4 steps ≤ 1.5 s inside
//! an edge; the coarse pass at 3× (Δs 30 m, 0.75 rad/s, Δu 4 V, voltage merged, RK4
//! steps ≤ 4.5 s; less coarse on rides shorter than 45 coarse steps, none below 1.1×;
//! 2× with a ±3 rad/s band expanded 0.9–3.6× the nodes for energies within 0.007 Wh or
//! 0.15 %), stopping within 1 % of T or at a 5 % bracket; a band of ±2 rad/s; the fine
//! pass stops within max(0.5 s, 0.25 % of T) of the budget, after 6 searches, or when
//! its bracket is 2.5 % wide in λ (the discrete `T(λ)` jumps, and the distance
//! correction absorbs the rest at about λ·ΔT). [`Search::run_priced_dp`] solves the same graph by a
//! forward DP as a reference. Inside the band the priced chunk bound prunes little (it
//! credits potential energy on descents and is built at 0.7 λ to be shared between
//! prices), so the search cost is about the band's cells × layers × price searches.
//!
//! Storage is a node arena, a binary heap and an open-addressing cell table (no `std`
//! hash map, so this runs under `alloc` alone).

use alloc::collections::BinaryHeap;
use alloc::vec;
use alloc::vec::Vec;
use core::cmp::Ordering;

use super::exact::{DISTANCE_TOL_M, end_exactly_at, meet_distance};
use super::heuristic::{BoundSettings, Heuristic};
use super::model::{BikeModel, Control, Dynamics, SimResult, SimState};
use super::profile::Profile;
use super::{CANCEL_CHECK_NODES, Cancel};

/// Which heuristic the search uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeuristicKind {
    /// `h = 0`: Dijkstra's algorithm on the same graph (a reference, and the fine
    /// cost-to-go of the admissibility test).
    Zero,
    /// The priced Lagrangian chunk bound ([`Heuristic::priced`]).
    ChunkBound,
}

/// Discretisation and search settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AstarSettings {
    /// Position step Δs between layers, m.
    pub ds_m: f64,
    /// First position step from the start, m; the steps grow by this much per layer
    /// up to `ds_m`.
    pub start_step_m: f64,
    /// Voltage quantum Δu, V (paper: 4 V).
    pub du_v: f64,
    /// Speed cell Δx2 of the merge, rad/s.
    pub dx2_rad_s: f64,
    /// Largest RK4 step inside an edge, s.
    pub max_step_s: f64,
    /// Top speed x2_max, rad/s (paper: 25 rad/s).
    pub max_speed_rad_s: f64,
    /// Heuristic weight w (1 = A*).
    pub weight: f64,
    /// Which heuristic.
    pub heuristic: HeuristicKind,
    /// Settings of the chunk bound.
    pub bound: BoundSettings,
    /// Node budget of one priced search: it gives up after generating this many nodes.
    pub max_nodes: usize,
    /// Width of the voltage part of the merge cell, V: nodes whose voltages in force
    /// fall in the same `voltage_cell_v` interval (and the same layer and speed cell)
    /// are merged. `∞` merges the voltage away (one node per speed cell); `du_v` keeps
    /// one node per voltage knot.
    pub voltage_cell_v: f64,
    /// Most priced searches of a price search (of the coarse pass when there is one).
    pub max_price_iterations: usize,
    /// Most priced searches of the fine pass after a coarse one.
    pub fine_price_iterations: usize,
    /// Stop the bisection when the plan arrives within this of the budget, s...
    pub time_tol_s: f64,
    /// ... or within this fraction of the budget, if that is more. A plan `ΔT` off is
    /// corrected to the budget by a voltage shift whose cost is about `λ·ΔT`, a
    /// fraction `ΔT/T` of `λ·T` (≈ 0.3 of the energy at 15 km/h), so 0.25 % of T
    /// costs under 0.1 % of the energy, while the discrete `T(λ)` jumps by 1–2 % of T.
    pub time_tol_frac: f64,
    /// Coarse-to-fine: the price λ is first searched on a graph this many times coarser
    /// (Δs, Δx2 and Δu), which is several times cheaper, and the fine search then starts
    /// from that price and keeps to a speed band around the coarse plan. 1 turns the
    /// coarse pass off.
    pub coarse_factor: f64,
    /// Half-width of the speed band of the fine search around the coarse plan, rad/s
    /// (infinite: no band, the fine search sees every cell).
    pub band_rad_s: f64,
}

impl Default for AstarSettings {
    fn default() -> Self {
        Self {
            ds_m: 10.0,
            start_step_m: 1.0,
            du_v: 4.0,
            dx2_rad_s: 0.25,
            max_step_s: 1.5,
            max_speed_rad_s: 25.0,
            weight: 1.0,
            heuristic: HeuristicKind::ChunkBound,
            bound: BoundSettings::default(),
            max_nodes: 2_000_000,
            voltage_cell_v: 16.0,
            max_price_iterations: 30,
            fine_price_iterations: 6,
            time_tol_s: 0.5,
            time_tol_frac: 0.0025,
            coarse_factor: 3.0,
            band_rad_s: 2.0,
        }
    }
}

impl AstarSettings {
    /// Check that the settings describe a graph the search can build and finish.
    ///
    /// Why: nothing bounded them before [`crate::plan::plan_profile`] used them. A NaN
    /// layer step fell back to 1 mm (`NaN.max(1e-3)`) and a 1 mm step gave 10⁵ layers
    /// per 100 m before any node budget applied; an infinite top speed made the chunk
    /// bound's speed grid `usize::MAX` cells (an overflow in a debug build, minutes of
    /// search in a release one); a zero voltage quantum or RK4 step was reported as "the
    /// bike cannot average that speed", a NaN speed cell as an exhausted node budget.
    /// Every field must be finite and in a range a ride can use; `voltage_cell_v` and
    /// `band_rad_s` may be `∞` (documented: no merge, no band). The message names the
    /// field.
    pub fn validate(&self) -> Result<(), &'static str> {
        let within = |v: f64, lo: f64, hi: f64| v.is_finite() && (lo..=hi).contains(&v);
        let checks = [
            (
                within(self.ds_m, 0.5, 1000.0),
                "ds_m must be in 0.5..=1000 m",
            ),
            (
                within(self.start_step_m, 0.01, 1000.0),
                "start_step_m must be in 0.01..=1000 m",
            ),
            (
                self.du_v.is_finite() && self.du_v > 0.0,
                "du_v must be finite and > 0",
            ),
            (
                within(self.dx2_rad_s, 1e-3, 10.0),
                "dx2_rad_s must be in 0.001..=10 rad/s",
            ),
            (
                within(self.max_step_s, 1e-3, 60.0),
                "max_step_s must be in 0.001..=60 s",
            ),
            (
                self.max_speed_rad_s.is_finite()
                    && self.max_speed_rad_s > 0.0
                    && self.max_speed_rad_s <= 200.0,
                "max_speed_rad_s must be finite, > 0 and <= 200 rad/s",
            ),
            (within(self.weight, 1.0, 100.0), "weight must be in 1..=100"),
            (self.max_nodes > 0, "max_nodes must be > 0"),
            (
                self.voltage_cell_v > 0.0,
                "voltage_cell_v must be > 0 (or infinite)",
            ),
            (
                self.max_price_iterations > 0,
                "max_price_iterations must be > 0",
            ),
            (
                within(self.time_tol_s, 0.0, 3600.0),
                "time_tol_s must be in 0..=3600 s",
            ),
            (
                within(self.time_tol_frac, 0.0, 1.0),
                "time_tol_frac must be in 0..=1",
            ),
            (
                within(self.coarse_factor, 1.0, 100.0),
                "coarse_factor must be in 1..=100",
            ),
            (
                self.band_rad_s > 0.0,
                "band_rad_s must be > 0 (or infinite)",
            ),
            (
                within(self.bound.chunk_m, 0.5, 10_000.0),
                "bound.chunk_m must be in 0.5..=10000 m",
            ),
            (
                within(self.bound.speed_cell_rad_s, 1e-3, 10.0),
                "bound.speed_cell_rad_s must be in 0.001..=10 rad/s",
            ),
            (
                within(self.bound.tau_ratio, 1.0001, 10.0),
                "bound.tau_ratio must be in 1.0001..=10",
            ),
            (
                self.bound
                    .lambda_multiples
                    .iter()
                    .all(|m| within(*m, 0.0, 1e3)),
                "bound.lambda_multiples must each be in 0..=1000",
            ),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, msg)) => Err(msg),
            None => Ok(()),
        }
    }
}

/// Outcome of a search.
#[derive(Debug, Clone, PartialEq)]
pub struct AstarResult {
    /// The planned voltage knots after the exact distance correction.
    pub control: Control,
    /// Its fine re-simulation (the energy every report uses).
    pub sim: SimResult,
    /// The chosen path's energy as the search integrated it, J.
    pub graph_energy_j: f64,
    /// The price of time of the chosen path, W.
    pub price_w: f64,
    /// Arrival time at D of the chosen path on the graph, s.
    pub graph_time_s: f64,
    /// Nodes taken from the open list and expanded, summed over the priced searches.
    pub nodes_expanded: usize,
    /// Nodes created (pushed), summed over the priced searches.
    pub nodes_generated: usize,
    /// Priced searches run.
    pub price_iterations: usize,
    /// Lower bound of the optimum from the heuristic, `max_λ h_λ(start) − λ·T`, J
    /// (weak duality; valid when the optimum reaches D at the end of the budget).
    pub heuristic_start_j: f64,
}

/// Why the search found no path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SearchFailure {
    /// No control reaches the distance in time.
    NoPath,
    /// The node budget ran out.
    Budget,
    /// The [`Cancel`] flag was raised.
    Cancelled,
}

/// One priced search's path.
#[derive(Debug, Clone, PartialEq)]
pub struct PricedPath {
    /// Knots `(t_j, u_j)` at the layer crossings, up to the arrival at D.
    pub control: Control,
    /// Energy to D, J.
    pub energy_j: f64,
    /// Arrival time at D, s.
    pub time_s: f64,
    /// Nodes expanded.
    pub nodes_expanded: usize,
    /// Nodes generated.
    pub nodes_generated: usize,
    /// Heuristic at the start, J (priced: `E + λ·T` units).
    pub heuristic_start_j: f64,
    /// Position of each knot, m.
    pub knot_s_m: Vec<f64>,
    /// Speed at each knot, rad/s.
    pub knot_speed_rad_s: Vec<f64>,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    x1: f64,
    x2: f64,
    t: f64,
    e: f64,
    /// Voltage in force at the node (the incoming ramp's value at the crossing), V.
    u: f64,
    /// Time at which the incoming ramp reached its level, when that is before `t`
    /// (an extra knot of the control), else NaN.
    t_ramp: f64,
    parent: u32,
    layer: u32,
    iu: u16,
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    f: f64,
    layer: u32,
    idx: u32,
    /// A stop at the node (a goal, at or beyond D) rather than its expansion.
    stop: bool,
}

impl PartialEq for Entry {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Entry {}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Entry {
    /// Min-heap on f; ties go to the deeper node.
    fn cmp(&self, o: &Self) -> Ordering {
        o.f.total_cmp(&self.f).then(self.layer.cmp(&o.layer))
    }
}

/// The voltage levels and merge cells of one graph (Eq. 19 and the merge of the module
/// docs), shared by [`Search::search_from`] and [`Search::run_priced_dp`].
#[derive(Debug, Clone, Copy)]
struct Grid {
    /// Number of voltage levels `u ∈ {0, Δu, …, u_max}`.
    n_levels: u16,
    du_v: f64,
    max_voltage_v: f64,
    dx2_rad_s: f64,
    /// Width of the voltage part of a cell, V (∞ or ≤ 0: no voltage part).
    voltage_cell_v: f64,
}

impl Grid {
    fn new(st: &AstarSettings, m: &BikeModel) -> Self {
        let nu = (libm::floor(m.max_voltage_v / st.du_v + 1e-9) as usize + 1).min(1024);
        Self {
            n_levels: nu as u16,
            du_v: st.du_v,
            max_voltage_v: m.max_voltage_v,
            dx2_rad_s: st.dx2_rad_s.max(1e-6),
            voltage_cell_v: st.voltage_cell_v,
        }
    }

    /// Voltage of level `iu`, V.
    #[inline]
    fn volts(&self, iu: u16) -> f64 {
        (iu as f64 * self.du_v).min(self.max_voltage_v)
    }

    /// Merge cell of a node at speed `x2` with voltage `u` in force, within its layer
    /// (speed cell in bits 11.., voltage cell in bits 0..11).
    #[inline]
    fn cell(&self, x2: f64, u: f64) -> u64 {
        let c2 = (x2 / self.dx2_rad_s) as u64 & 0xF_FFFF;
        let cu = if self.voltage_cell_v.is_finite() && self.voltage_cell_v > 0.0 {
            ((u / self.voltage_cell_v + 1e-9) as u64).min(0x7FF)
        } else {
            0
        };
        (c2 << 11) | cu
    }

    /// The start nodes at layer `j0`: the state `(x1, x2)` with every voltage level.
    fn start_nodes(&self, j0: usize, x1: f64, x2: f64) -> impl Iterator<Item = Node> {
        let g = *self;
        (0..self.n_levels).map(move |iu| Node {
            x1,
            x2,
            t: 0.0,
            e: 0.0,
            u: g.volts(iu),
            t_ramp: f64::NAN,
            parent: u32::MAX,
            layer: j0 as u32,
            iu,
        })
    }
}

/// Open-addressing map from packed cell keys to node indices.
#[derive(Debug)]
struct CellTable {
    keys: Vec<u64>,
    vals: Vec<u32>,
    len: usize,
}

const EMPTY: u64 = u64::MAX;

impl CellTable {
    fn new() -> Self {
        Self {
            keys: vec![EMPTY; 1 << 12],
            vals: vec![0; 1 << 12],
            len: 0,
        }
    }
    #[inline]
    fn slot(&self, key: u64) -> usize {
        let mask = self.keys.len() - 1;
        let mut i = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 20) as usize & mask;
        loop {
            let k = self.keys[i];
            if k == key || k == EMPTY {
                return i;
            }
            i = (i + 1) & mask;
        }
    }
    fn get(&self, key: u64) -> Option<u32> {
        let i = self.slot(key);
        (self.keys[i] == key).then(|| self.vals[i])
    }
    fn insert(&mut self, key: u64, val: u32) {
        if 2 * (self.len + 1) > self.keys.len() {
            let cap = 2 * self.keys.len();
            let old_k = core::mem::replace(&mut self.keys, vec![EMPTY; cap]);
            let old_v = core::mem::take(&mut self.vals);
            self.vals = vec![0; self.keys.len()];
            for (k, v) in old_k.into_iter().zip(old_v) {
                if k != EMPTY {
                    let i = self.slot(k);
                    self.keys[i] = k;
                    self.vals[i] = v;
                }
            }
        }
        let i = self.slot(key);
        if self.keys[i] == EMPTY {
            self.len += 1;
            self.keys[i] = key;
        }
        self.vals[i] = val;
    }
}

/// The heuristic of a price search is built at this fraction of the price and reused
/// for every higher price ([`Search::search_price`]).
const HEURISTIC_PRICE_FRACTION: f64 = 0.7;

/// The fine price search stops when its bracket is narrower than this in `ln λ`
/// (2.5 %): the arrival time of the discrete graph jumps between neighbouring prices
/// (two strategies of nearly equal priced cost), and a narrower bracket only re-finds
/// the jump (500 m: two more searches for the same plan at 1 %).
const FINE_BRACKET: f64 = 0.025;

/// The coarse pass stops within this fraction of the budget (its `T(λ)` jumps by
/// 2 % of T between neighbouring prices; it only seeds the fine pass).
const COARSE_TIME_TOL_FRAC: f64 = 0.01;

/// ln 4: the largest price step before the budget is bracketed.
const LN_4: f64 = 2.0 * core::f64::consts::LN_2;

/// What a price search on one graph found ([`Search::search_price`]).
#[derive(Debug)]
struct PriceSearch {
    /// Price and plan of the latest-arriving plan still late (closest to the budget).
    late: Option<(f64, PricedPath)>,
    /// Price and plan of the earliest-arriving plan on time (closest to the budget).
    early: Option<(f64, PricedPath)>,
    expanded: usize,
    generated: usize,
    iterations: usize,
    /// Best weak-duality bound `h_λ(start) − λ·T`, J.
    h_start: f64,
    err: Option<SearchFailure>,
    /// First and last evaluated points `(ln λ, T − T_budget)`: their chord is the
    /// slope `dT/d ln λ` the next pass starts from when this one found no bracket.
    first: Option<(f64, f64)>,
    last: Option<(f64, f64)>,
}

impl Default for PriceSearch {
    fn default() -> Self {
        Self {
            late: None,
            early: None,
            expanded: 0,
            generated: 0,
            iterations: 0,
            h_start: f64::NEG_INFINITY,
            err: None,
            first: None,
            last: None,
        }
    }
}

impl PriceSearch {
    /// The chord slope `dT/d ln λ` between the first and the last point, s, when it is
    /// negative (T falls as the price rises).
    fn chord_slope(&self) -> Option<f64> {
        let ((x0, d0), (x1, d1)) = (self.first?, self.last?);
        let s = (d1 - d0) / (x1 - x0);
        ((x1 - x0).abs() > 1e-9 && s < 0.0).then_some(s)
    }

    fn absorb_stats(&mut self, o: &PriceSearch) {
        self.expanded += o.expanded;
        self.generated += o.generated;
        self.iterations += o.iterations;
        self.h_start = self.h_start.max(o.h_start);
    }
}

/// The end of one edge ([`Search::edge`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeEnd {
    /// State at the crossing: `t_s` = the edge's duration, `energy_j` = its energy.
    pub state: SimState,
    /// Voltage in force at the crossing, V.
    pub voltage_v: f64,
    /// Time from the edge's start at which the ramp reached its level, s, when that
    /// is before the crossing (the voltage is then held for the rest of the edge).
    pub ramp_s: Option<f64>,
}

/// Longest edge, s: a segment that takes longer is a stall, not a ride.
const MAX_EDGE_S: f64 = 120.0;
/// Position tolerance of the edge's Newton iteration on the partial step, m; the rest
/// is closed by a Taylor step ([`Search::edge`]).
const EDGE_TOL_M: f64 = 1e-2;

/// The search problem: a bike, a route, a time budget and a distance to reach.
#[derive(Debug)]
pub struct Search<'a> {
    model: &'a BikeModel,
    profile: &'a Profile,
    duration_s: f64,
    target_m: f64,
    settings: AstarSettings,
    /// The model's right-hand side with its constants folded, built once.
    dynamics: Dynamics,
    /// Layer positions, m (0 first, then D, then on to the route end).
    layers_m: Vec<f64>,
    /// Index of the layer at D.
    goal_layer: usize,
    /// Raised by whoever asked for the plan to stop it ([`Search::with_cancel`]).
    cancel: Cancel<'a>,
}

impl<'a> Search<'a> {
    /// Prepare a search. `target_m ≤ profile.length_m()`.
    pub fn new(
        model: &'a BikeModel,
        profile: &'a Profile,
        duration_s: f64,
        target_m: f64,
        settings: AstarSettings,
    ) -> Self {
        // Layers every Δs, but shorter from the start (steps of 1 m, 2 m, … up to Δs):
        // from rest the bike covers the first metres slowly, and a 10 m first edge would
        // hold one voltage ramp for ~5 s, too coarse for the launch the optimum makes.
        let ds = settings.ds_m.max(1e-3);
        let mut layers_m = vec![0.0];
        let mut s = 0.0;
        let mut k = 1.0;
        while s + 1e-9 < target_m {
            let step = (settings.start_step_m.max(1e-3) * k).min(ds);
            s = (s + step).min(target_m);
            if target_m - s < 0.25 * ds {
                s = target_m;
            }
            layers_m.push(s);
            k += 1.0;
        }
        // The final position is free in [D, L] (Section 3.1): layers go on beyond D to
        // the route end, or as far as the top speed could carry the bike in T.
        let goal_layer = layers_m.len() - 1;
        let s_end = profile
            .length_m()
            .min(target_m.max(settings.max_speed_rad_s * model.wheel_radius_m * duration_s));
        while s + 1e-9 < s_end {
            s = (s + ds).min(s_end);
            layers_m.push(s);
        }
        Self {
            model,
            profile,
            duration_s,
            target_m,
            settings,
            dynamics: model.dynamics(),
            layers_m,
            goal_layer,
            cancel: Cancel::NEVER,
        }
    }

    /// Stop the search when `cancel` is raised: [`Search::run`] and the priced
    /// searches then end with [`SearchFailure::Cancelled`].
    pub fn with_cancel(mut self, cancel: Cancel<'a>) -> Self {
        self.cancel = cancel;
        self
    }

    /// Number of position layers after the start (the last at D).
    pub fn n_layers(&self) -> usize {
        self.layers_m.len() - 1
    }

    /// Position of layer j, m.
    pub fn layer_m(&self, j: usize) -> f64 {
        self.layers_m[j.min(self.layers_m.len() - 1)]
    }

    /// The layer at (or just below) position `s_m`.
    pub fn layer_at(&self, s_m: f64) -> usize {
        self.layers_m
            .partition_point(|&p| p <= s_m + 1e-9)
            .saturating_sub(1)
    }

    /// The heuristic of a priced search at price `price_w` (λ plus the auxiliary load).
    pub fn priced_heuristic(&self, price_w: f64) -> Heuristic {
        Heuristic::priced(
            self.model,
            self.profile,
            self.duration_s,
            self.target_m,
            self.settings.max_speed_rad_s,
            &self.settings.bound,
            price_w,
        )
    }

    /// Integrate one edge from `(x1, x2)` until the bike reaches `target_x1_rad`, with
    /// the voltage ramping linearly in time from `u_a_v` to `u_b_v` over a nominal
    /// duration `τ_r` (the crossing time predicted from the acceleration at the mean
    /// voltage) and held at `u_b_v` after it. The crossing is found inside the last
    /// RK4 step by cubic Hermite interpolation of the position, a re-integrated
    /// partial step (repeated only while it misses the layer by more than
    /// [`EDGE_TOL_M`]) and a second-order Taylor step onto the layer, so an edge costs
    /// one pass of RK4 steps plus about one (no Newton iteration on a ramp that
    /// depends on its own end time). Returns the end state (`t_s` = the
    /// edge's duration, `energy_j` = its energy) with the voltage in force at the
    /// crossing, or `None` when the bike stalls or the edge takes longer than
    /// [`MAX_EDGE_S`].
    pub fn edge(
        &self,
        x1_rad: f64,
        x2_rad_s: f64,
        u_a_v: f64,
        u_b_v: f64,
        target_x1_rad: f64,
    ) -> Option<EdgeEnd> {
        let m = &self.dynamics;
        let rw = self.model.wheel_radius_m;
        let dist = target_x1_rad - x1_rad;
        let start = SimState {
            t_s: 0.0,
            x1_rad,
            x2_rad_s,
            energy_j: 0.0,
        };
        if dist <= 0.0 {
            return Some(EdgeEnd {
                state: start,
                voltage_v: u_a_v,
                ramp_s: None,
            });
        }
        // Nominal duration from the acceleration at the mean voltage: dist = v·τ + ½a·τ².
        let um = 0.5 * (u_a_v + u_b_v);
        let a = m.accel_rad_s2(
            m.current_a(um, x2_rad_s),
            x2_rad_s,
            self.profile.slope(x1_rad * rw),
        );
        let disc = x2_rad_s * x2_rad_s + 2.0 * a * dist;
        let tau_r = if disc > 0.0 && x2_rad_s + libm::sqrt(disc) > 1e-9 {
            2.0 * dist / (x2_rad_s + libm::sqrt(disc))
        } else if x2_rad_s > 1e-6 {
            dist / x2_rad_s
        } else {
            return None;
        };
        if !(tau_r > 0.0 && tau_r <= MAX_EDGE_S) {
            return None;
        }
        let n_r = libm::ceil(tau_r / self.settings.max_step_s).max(1.0);
        let h = tau_r / n_r;
        let rate = (u_b_v - u_a_v) / tau_r;
        let volt = |t: f64| {
            if t < tau_r { u_a_v + rate * t } else { u_b_v }
        };
        let mut st = start;
        let mut t = 0.0;
        loop {
            let prev = st;
            let (ua, ub) = (volt(t), volt(t + h));
            m.rk4_step(self.profile, &mut st, ua, ub, h);
            if st.x1_rad >= target_x1_rad {
                // Cubic Hermite position on [t, t + h] from the end positions and speeds.
                let (p0, p1) = (prev.x1_rad, st.x1_rad);
                let (v0, v1) = (prev.x2_rad_s * h, st.x2_rad_s * h);
                let pos = |s: f64| {
                    let (s2, s3) = (s * s, s * s * s);
                    (2.0 * s3 - 3.0 * s2 + 1.0) * p0
                        + (s3 - 2.0 * s2 + s) * v0
                        + (-2.0 * s3 + 3.0 * s2) * p1
                        + (s3 - s2) * v1
                };
                let mut th = ((target_x1_rad - p0) / (p1 - p0).max(1e-12)).clamp(0.0, 1.0);
                for _ in 0..4 {
                    let d = {
                        let s = th;
                        (6.0 * s * s - 6.0 * s) * p0
                            + (3.0 * s * s - 4.0 * s + 1.0) * v0
                            + (-6.0 * s * s + 6.0 * s) * p1
                            + (3.0 * s * s - 2.0 * s) * v1
                    };
                    if d <= 1e-12 {
                        break;
                    }
                    th = (th - (pos(th) - target_x1_rad) / d).clamp(0.0, 1.0);
                }
                let mut hh = th * h;
                let mut end = prev;
                for _ in 0..3 {
                    end = prev;
                    m.rk4_step(self.profile, &mut end, ua, volt(t + hh), hh);
                    let err = target_x1_rad - end.x1_rad;
                    if libm::fabs(err) * rw < EDGE_TOL_M || end.x2_rad_s < 1e-6 {
                        break;
                    }
                    hh += err / end.x2_rad_s;
                }
                let err = target_x1_rad - end.x1_rad;
                if libm::fabs(err) * rw >= 0.05 {
                    return None;
                }
                if end.x2_rad_s > 1e-3 {
                    // The last millimetres by a second-order Taylor step along the
                    // dynamics (x2·dt + ½·a·dt² = err): its error, O(a'·dt³) with dt of
                    // a few ms, is far below the partial RK4 step's, and it saves the
                    // second and third re-integrations the Newton loop needed to get
                    // within 1 mm (the node then lies exactly on its layer).
                    let (_, acc, p_w) =
                        m.rhs(self.profile, end.x1_rad, end.x2_rad_s, volt(end.t_s));
                    let dt0 = err / end.x2_rad_s;
                    let den = end.x2_rad_s + 0.5 * acc * dt0;
                    let dt = if den > 0.5 * end.x2_rad_s {
                        err / den
                    } else {
                        dt0
                    };
                    end.x1_rad = target_x1_rad;
                    end.t_s += dt;
                    end.x2_rad_s = (end.x2_rad_s + acc * dt).max(0.0);
                    end.energy_j += p_w * dt;
                }
                let tau = end.t_s;
                return Some(EdgeEnd {
                    state: end,
                    voltage_v: volt(tau),
                    ramp_s: (tau_r < tau - 1e-9).then_some(tau_r),
                });
            }
            t += h;
            if st.x2_rad_s < 1e-3 || t > MAX_EDGE_S {
                return None; // stalled short of the boundary
            }
        }
    }

    /// The children of node `n` (index `parent`) on the next layer: one edge per
    /// voltage level of `grid`, those that reach the layer without exceeding the top
    /// speed. Shared by the A* search and the DP reference, so both solve one graph.
    fn children<'s>(
        &'s self,
        grid: &'s Grid,
        n: &Node,
        parent: u32,
    ) -> impl Iterator<Item = Node> + 's {
        let n = *n;
        let layer = n.layer + 1;
        let target_x1 = self.layer_m(layer as usize) / self.model.wheel_radius_m;
        let max_speed = self.settings.max_speed_rad_s;
        (0..grid.n_levels).filter_map(move |iu| {
            let end = self.edge(n.x1, n.x2, n.u, grid.volts(iu), target_x1)?;
            let s = end.state;
            (s.x2_rad_s <= max_speed).then(|| Node {
                x1: s.x1_rad,
                x2: s.x2_rad_s,
                t: n.t + s.t_s,
                e: n.e + s.energy_j,
                u: end.voltage_v,
                t_ramp: end.ramp_s.map_or(f64::NAN, |r| n.t + r),
                parent,
                layer,
                iu,
            })
        })
    }

    /// One A* search of the graph with time priced at `lambda_w` (W).
    pub fn run_priced(&self, lambda_w: f64) -> Result<PricedPath, SearchFailure> {
        self.run_priced_banded(lambda_w, None)
    }

    /// [`Search::run_priced`] restricted to a speed band: `band[j] = (lo, hi)` rad/s
    /// allowed at layer j (nodes outside are not generated). The heuristic stays
    /// admissible for the restricted graph (it bounds the unrestricted one).
    pub fn run_priced_banded(
        &self,
        lambda_w: f64,
        band: Option<&[(f64, f64)]>,
    ) -> Result<PricedPath, SearchFailure> {
        let h = match self.settings.heuristic {
            HeuristicKind::Zero => None,
            HeuristicKind::ChunkBound => {
                Some(self.priced_heuristic(lambda_w + self.model.aux_power_w))
            }
        };
        self.search_from(lambda_w, h.as_ref(), 0.0, 0.0, band)
    }

    /// A priced search from position `s0_m` (which must be a layer position) at speed
    /// `x2_0_rad_s`, with heuristic `h` (`None`: h = 0). The admissibility test uses it
    /// for the cost-to-go of random states.
    pub fn run_priced_from(
        &self,
        lambda_w: f64,
        h: Option<&Heuristic>,
        s0_m: f64,
        x2_0_rad_s: f64,
    ) -> Result<PricedPath, SearchFailure> {
        self.search_from(lambda_w, h, s0_m, x2_0_rad_s, None)
    }

    fn search_from(
        &self,
        lambda_w: f64,
        h: Option<&Heuristic>,
        s0_m: f64,
        x2_0_rad_s: f64,
        band: Option<&[(f64, f64)]>,
    ) -> Result<PricedPath, SearchFailure> {
        let st = &self.settings;
        let nl = self.n_layers();
        let grid = Grid::new(st, self.model);
        let rw = self.model.wheel_radius_m;
        let in_band = |layer: usize, x2: f64| {
            band.is_none_or(|b| b.get(layer).is_none_or(|&(lo, hi)| x2 >= lo && x2 <= hi))
        };
        let key =
            |layer: u32, x2: f64, u: f64| -> u64 { ((layer as u64) << 32) | grid.cell(x2, u) };
        let hval = |x1: f64, x2: f64| h.map_or(0.0, |h| h.priced_value_j(self.profile, x1, x2));
        let w = st.weight.max(1.0);
        let j0 = self.layer_at(s0_m);
        let x1_0 = s0_m / rw;
        let mut nodes: Vec<Node> = Vec::with_capacity(1 << 14);
        let mut fvals: Vec<f64> = Vec::with_capacity(1 << 14);
        let mut open = BinaryHeap::with_capacity(1 << 14);
        let mut cells = CellTable::new();
        let h0 = hval(x1_0, x2_0_rad_s);
        for n in grid.start_nodes(j0, x1_0, x2_0_rad_s) {
            let idx = nodes.len() as u32;
            nodes.push(n);
            cells.insert(key(j0 as u32, x2_0_rad_s, n.u), idx);
            fvals.push(w * h0);
            open.push(Entry {
                f: w * h0,
                layer: j0 as u32,
                idx,
                stop: false,
            });
        }
        let mut expanded = 0usize;
        while let Some(e) = open.pop() {
            if expanded % CANCEL_CHECK_NODES == 0 && self.cancel.is_set() {
                return Err(SearchFailure::Cancelled);
            }
            let n = nodes[e.idx as usize];
            if cells.get(key(n.layer, n.x2, n.u)) != Some(e.idx)
                || (!e.stop && fvals[e.idx as usize] < e.f)
            {
                continue; // replaced in its cell, or a stale entry
            }
            let j = n.layer as usize;
            if e.stop {
                return Ok(self.reconstruct(&nodes, e.idx, expanded, h0));
            }
            if j >= nl {
                continue;
            }
            expanded += 1;
            for c in self.children(&grid, &n, e.idx) {
                if !in_band(j + 1, c.x2) {
                    continue;
                }
                let g = c.e + lambda_w * c.t;
                let layer = c.layer;
                let kk = key(layer, c.x2, c.u);
                let f = g + w * hval(c.x1, c.x2);
                if let Some(old) = cells.get(kk)
                    && fvals[old as usize] <= f
                {
                    continue;
                }
                if nodes.len() >= st.max_nodes {
                    return Err(SearchFailure::Budget);
                }
                let idx = nodes.len() as u32;
                nodes.push(c);
                cells.insert(kk, idx);
                fvals.push(f);
                open.push(Entry {
                    f,
                    layer,
                    idx,
                    stop: false,
                });
                if j + 1 >= self.goal_layer {
                    open.push(Entry {
                        f: g,
                        layer,
                        idx,
                        stop: true,
                    });
                }
            }
        }
        Err(SearchFailure::NoPath)
    }

    /// The same priced graph solved by a forward dynamic programme, layer by layer
    /// (every edge goes from layer j to j + 1, so the graph is a DAG and negative edge
    /// costs, regeneration, need no special care). Cells keep the node of smallest
    /// `g = E + λ·t`. This is the reference the A* result and the heuristic are checked
    /// against; it expands every reachable cell.
    pub fn run_priced_dp(
        &self,
        lambda_w: f64,
        s0_m: f64,
        x2_0_rad_s: f64,
    ) -> Result<PricedPath, SearchFailure> {
        let st = &self.settings;
        let nl = self.n_layers();
        let grid = Grid::new(st, self.model);
        let j0 = self.layer_at(s0_m);
        let mut nodes: Vec<Node> = Vec::new();
        let mut layer: Vec<u32> = Vec::new();
        for n in grid.start_nodes(j0, s0_m / self.model.wheel_radius_m, x2_0_rad_s) {
            layer.push(nodes.len() as u32);
            nodes.push(n);
        }
        let mut expanded = 0usize;
        let g_of = |n: &Node| n.e + lambda_w * n.t;
        let mut goal: Option<(f64, u32)> = None;
        for j in j0..nl {
            if self.cancel.is_set() {
                return Err(SearchFailure::Cancelled);
            }
            let mut cells = CellTable::new();
            let mut next: Vec<u32> = Vec::new();
            for &i in &layer {
                let n = nodes[i as usize];
                expanded += 1;
                for node in self.children(&grid, &n, i) {
                    let g = g_of(&node);
                    let kk = grid.cell(node.x2, node.u);
                    match cells.get(kk) {
                        Some(old) => {
                            if g_of(&nodes[old as usize]) > g {
                                nodes[old as usize] = node;
                            }
                        }
                        None => {
                            if nodes.len() >= st.max_nodes {
                                return Err(SearchFailure::Budget);
                            }
                            cells.insert(kk, nodes.len() as u32);
                            next.push(nodes.len() as u32);
                            nodes.push(node);
                        }
                    }
                }
            }
            if j + 1 >= self.goal_layer {
                for &i in &next {
                    let g = g_of(&nodes[i as usize]);
                    if goal.is_none_or(|(best, _)| g < best) {
                        goal = Some((g, i));
                    }
                }
            }
            if next.is_empty() {
                break;
            }
            layer = next;
        }
        let (_, goal) = goal.ok_or(SearchFailure::NoPath)?;
        Ok(self.reconstruct(&nodes, goal, expanded, 0.0))
    }

    fn reconstruct(&self, nodes: &[Node], goal: u32, expanded: usize, h0: f64) -> PricedPath {
        let mut path = Vec::new();
        let mut i = goal;
        while i != u32::MAX {
            path.push(nodes[i as usize]);
            i = nodes[i as usize].parent;
        }
        path.reverse();
        let du = self.settings.du_v;
        let umax = self.model.max_voltage_v;
        let last = nodes[goal as usize];
        let rw = self.model.wheel_radius_m;
        let mut control = Control::default();
        for (k, n) in path.iter().enumerate() {
            if k > 0 && n.t_ramp.is_finite() {
                // The incoming ramp reached its level before the crossing.
                control.t_s.push(n.t_ramp);
                control.voltage_v.push((n.iu as f64 * du).min(umax));
            }
            control.t_s.push(n.t);
            control.voltage_v.push(n.u);
        }
        PricedPath {
            knot_s_m: path.iter().map(|n| n.x1 * rw).collect(),
            knot_speed_rad_s: path.iter().map(|n| n.x2).collect(),
            control,
            energy_j: last.e,
            time_s: last.t,
            nodes_expanded: expanded,
            nodes_generated: nodes.len(),
            heuristic_start_j: h0,
        }
    }

    /// First price of the bisection, W: the dual value of a steady cruise on the flat
    /// at the mean speed `v̄ = D/T`. Minimising `(P(v) + λ)/v` per metre gives
    /// `λ = v·P'(v) − P(v)` (the time price at which cruising at v̄ is optimal).
    fn initial_price_w(&self) -> f64 {
        let m = self.model;
        let x2 = self.target_m / self.duration_s / m.wheel_radius_m;
        let h = 0.01 * x2.max(0.1);
        match (
            m.cruise_power_w(x2 - h),
            m.cruise_power_w(x2 + h),
            m.cruise_power_w(x2),
        ) {
            (Some(a), Some(b), Some(p)) => (x2 * (b - a) / (2.0 * h) - p).max(1.0),
            _ => 100.0,
        }
    }

    /// Search the price λ on this graph until the priced A* arrives at D within
    /// `tol_s` of the budget: a safeguarded secant on `T(λ) − T_budget` against `ln λ`
    /// (T is non-increasing in λ, see the module docs), Illinois regula falsi once the
    /// budget is bracketed. `slope0` is a first guess of `dT/d ln λ` (s), e.g. from the
    /// coarse pass. Keeps the closest late and the closest early plan.
    #[allow(clippy::too_many_arguments)]
    fn search_price(
        &self,
        lambda0_w: f64,
        slope0: Option<f64>,
        band: Option<&[(f64, f64)]>,
        tol_s: f64,
        min_bracket: f64,
        cache: &mut Option<(f64, Heuristic)>,
        max_iterations: usize,
    ) -> PriceSearch {
        let big_t = self.duration_s;
        let mut out = PriceSearch::default();
        let mut x = libm::log(lambda0_w.max(1e-3));
        // The first evaluated point (ln λ, T − T_budget): the secant before a bracket
        // is the chord from it, not from the previous point, because the discrete T(λ)
        // has plateaus and jumps, and a secant over two close points on a plateau
        // (a slope near 0) throws the price ×4 away.
        let mut prev: Option<(f64, f64)> = None;
        // Illinois bookkeeping: which end moved last, and the (possibly halved) values.
        let mut side = 0i32;
        let (mut f_late, mut f_early) = (0.0f64, 0.0f64);
        let (mut late_x, mut early_x): (Option<f64>, Option<f64>) = (None, None);
        while out.iterations < max_iterations.max(1) {
            out.iterations += 1;
            let lambda = libm::exp(x);
            let h = match self.settings.heuristic {
                HeuristicKind::Zero => None,
                HeuristicKind::ChunkBound => {
                    // The priced cost-to-go grows with the price (every path takes time
                    // ≥ 0), so a bound built at a lower price is admissible at this one:
                    // build it at 0.7 λ and rebuild only when the price falls below.
                    if cache.as_ref().is_none_or(|(l, _)| *l > lambda) {
                        let lb = HEURISTIC_PRICE_FRACTION * lambda;
                        *cache = Some((lb, self.priced_heuristic(lb + self.model.aux_power_w)));
                    }
                    cache.as_ref().map(|(_, h)| h)
                }
            };
            let p = match self.search_from(lambda, h, 0.0, 0.0, band) {
                Ok(p) => p,
                Err(SearchFailure::Cancelled) => {
                    out.err = Some(SearchFailure::Cancelled);
                    break;
                }
                Err(f) => {
                    // A failure at a high price (too fast to be feasible) is not the end
                    // of the search; at a low price it is.
                    out.err = Some(f);
                    if out.late.is_none() && out.early.is_none() {
                        break;
                    }
                    x = match &out.late {
                        Some((l, _)) => 0.5 * (x + libm::log(*l)),
                        None => x - core::f64::consts::LN_2,
                    };
                    continue;
                }
            };
            out.expanded += p.nodes_expanded;
            out.generated += p.nodes_generated;
            out.h_start = out.h_start.max(p.heuristic_start_j - lambda * big_t);
            let dt = p.time_s - big_t;
            let done = libm::fabs(dt) <= tol_s;
            out.first.get_or_insert((x, dt));
            out.last = Some((x, dt));
            // The bracket in ln λ (on the discrete graph T(λ) is only roughly monotone:
            // a point inside the bracket replaces the end on its side either way).
            if dt > 0.0 {
                if side == 1 {
                    f_early *= 0.5;
                }
                side = 1;
                late_x = Some(x);
                f_late = dt;
            } else {
                if side == -1 {
                    f_late *= 0.5;
                }
                side = -1;
                early_x = Some(x);
                f_early = dt;
            }
            // The plans kept: the closest to the budget on each side.
            if dt > 0.0 {
                if out.late.as_ref().is_none_or(|(_, q)| q.time_s >= p.time_s) {
                    out.late = Some((lambda, p));
                }
            } else if out.early.as_ref().is_none_or(|(_, q)| q.time_s <= p.time_s) {
                out.early = Some((lambda, p));
            }
            if done {
                break;
            }
            let next = match (late_x, early_x) {
                (Some(xl), Some(xe)) => {
                    if (xe - xl).abs() < min_bracket {
                        break;
                    }
                    // Regula falsi (Illinois), kept inside the bracket.
                    let w = xe - xl;
                    let r = xl + w * f_late / (f_late - f_early);
                    let (a, b) = if w > 0.0 { (xl, xe) } else { (xe, xl) };
                    r.clamp(a + 0.05 * w.abs(), b - 0.05 * w.abs())
                }
                _ => {
                    if dt < 0.0 && lambda < 1e-3 {
                        break; // early even when time is free: a descent
                    }
                    let slope = match prev {
                        Some((xp, dp)) if (x - xp).abs() > 1e-9 && (dt - dp) / (x - xp) < 0.0 => {
                            Some((dt - dp) / (x - xp))
                        }
                        _ => slope0.filter(|s| *s < 0.0),
                    };
                    // Late: raise the price; early: lower it. At most ×4 per step.
                    let step = match slope {
                        Some(s) => (-dt / s).clamp(-LN_4, LN_4),
                        None => core::f64::consts::LN_2 * dt.signum(),
                    };
                    // Never less than 1/8 of a doubling before the bracket.
                    x + if step.abs() < 0.125 * core::f64::consts::LN_2 {
                        0.125 * core::f64::consts::LN_2 * dt.signum()
                    } else {
                        step
                    }
                }
            };
            prev.get_or_insert((x, dt));
            x = next;
        }
        out
    }

    /// Plan: find the price λ on a coarse graph ([`AstarSettings::coarse_factor`]),
    /// then on this graph from that price, in a speed band around the coarse plans
    /// ([`AstarSettings::band_rad_s`]); correct both ends of the final bracket to end
    /// exactly at D at `T` ([`meet_distance`]: a constant voltage shift, re-simulated at
    /// 100 Hz) and keep the cheaper re-simulated one.
    pub fn run(&self) -> Result<AstarResult, SearchFailure> {
        let st = &self.settings;
        let big_t = self.duration_s;
        let mut lambda0 = self.initial_price_w();
        let mut slope0 = None;
        let mut band: Option<Vec<(f64, f64)>> = None;
        let mut coarse_stats = PriceSearch::default();
        // The heuristic depends on the price, not on the graph: shared by both passes.
        let mut cache: Option<(f64, Heuristic)> = None;
        // A coarse graph needs enough layers to say something about the speed profile:
        // the factor shrinks on short rides (≥ 15 coarse layers to D) and the pass is
        // skipped below 1.1 (on a 60 m ride a 30 m grid misplaces the launch).
        let factor = st
            .coarse_factor
            .min(self.target_m / (15.0 * st.ds_m.max(1e-3)));
        if factor >= 1.1 {
            let f = factor;
            let nu = libm::floor(self.model.max_voltage_v / st.du_v + 1e-9);
            let coarse = AstarSettings {
                ds_m: st.ds_m * f,
                dx2_rad_s: st.dx2_rad_s * f,
                // Keep at least 5 voltage levels.
                du_v: if nu / f >= 4.0 { st.du_v * f } else { st.du_v },
                voltage_cell_v: f64::INFINITY,
                // RK4 steps f× longer too: a coarse edge is f× longer, and at 1.5 s it
                // took 5 steps where a fine one takes 2 (the coarse pass was 80 % of
                // the edge integration of a 1 km plan); it only guides the fine pass.
                max_step_s: st.max_step_s * f,
                coarse_factor: 1.0,
                ..*st
            };
            let cs = Search::new(
                self.model,
                self.profile,
                self.duration_s,
                self.target_m,
                coarse,
            )
            .with_cancel(self.cancel);
            let c = cs.search_price(
                lambda0,
                None,
                None,
                st.time_tol_s.max(COARSE_TIME_TOL_FRAC * big_t),
                0.05,
                &mut cache,
                st.max_price_iterations,
            );
            match (&c.late, &c.early) {
                (Some((ll, pl)), Some((le, pe))) => {
                    let (xl, xe) = (libm::log(*ll), libm::log(*le));
                    let (dl, de) = (pl.time_s - big_t, pe.time_s - big_t);
                    lambda0 = libm::exp(xl + (xe - xl) * dl / (dl - de));
                    if xe > xl {
                        slope0 = Some((de - dl) / (xe - xl));
                    }
                }
                (Some((l, _)), None) | (None, Some((l, _))) => {
                    lambda0 = *l;
                    slope0 = c.chord_slope();
                }
                (None, None) => {}
            }
            if st.band_rad_s.is_finite() {
                let paths: Vec<&PricedPath> = [&c.late, &c.early]
                    .into_iter()
                    .flatten()
                    .map(|(_, p)| p)
                    .collect();
                if !paths.is_empty() {
                    band = Some(self.band_around(&paths, st.band_rad_s));
                }
            }
            coarse_stats = c;
        }
        // Started from the coarse price, the fine pass needs a few searches; past
        // [`AstarSettings::fine_price_iterations`] it keeps the best bracket it has.
        let fine_iterations = if factor >= 1.1 {
            st.fine_price_iterations
        } else {
            st.max_price_iterations
        };
        let fine_tol_s = st.time_tol_s.max(st.time_tol_frac * big_t);
        let mut fine = self.search_price(
            lambda0,
            slope0,
            band.as_deref(),
            fine_tol_s,
            FINE_BRACKET,
            &mut cache,
            fine_iterations,
        );
        if band.is_some() && fine.late.is_none() && fine.early.is_none() {
            // The band shut out every path: search the whole graph.
            let again = self.search_price(
                lambda0,
                slope0,
                None,
                fine_tol_s,
                FINE_BRACKET,
                &mut cache,
                fine_iterations,
            );
            fine.absorb_stats(&again);
            fine.late = again.late;
            fine.early = again.early;
            fine.err = again.err;
        }
        fine.absorb_stats(&coarse_stats);
        // A cancelled pass may have kept plans from before the stop: return none.
        if self.cancel.is_set() {
            return Err(SearchFailure::Cancelled);
        }
        if fine.late.is_none() && fine.early.is_none() {
            return Err(fine.err.unwrap_or(SearchFailure::NoPath));
        }
        let mut best: Option<AstarResult> = None;
        for (lambda, p) in [fine.late, fine.early].into_iter().flatten() {
            let c = self.fit_to_budget(&p.control);
            let Some((mut control, mut sim)) =
                meet_distance(self.model, self.profile, &c, self.target_m)
            else {
                continue;
            };
            // Prefer a plan that ends on the route (final position ≤ L); among equals,
            // the cheaper.
            let route_m = self.profile.length_m();
            // (Within the correction's tolerance: it aims at L from above.)
            let route_x1 = (route_m + DISTANCE_TOL_M) / self.model.wheel_radius_m + 1e-6;
            let on_route = |r: &SimResult| r.end.x1_rad <= route_x1;
            if !on_route(&sim) {
                // An early plan that stops at the route end rolls past it in the rest
                // of the budget: shift its voltage down to end at L exactly (≥ D).
                if let Some((c_l, s_l)) =
                    end_exactly_at(self.model, self.profile, &control, route_m)
                    && on_route(&s_l)
                {
                    (control, sim) = (c_l, s_l);
                }
            }
            if best.as_ref().is_none_or(|b| {
                (on_route(&sim), -sim.end.energy_j) > (on_route(&b.sim), -b.sim.end.energy_j)
            }) {
                best = Some(AstarResult {
                    control,
                    sim,
                    graph_energy_j: p.energy_j,
                    price_w: lambda,
                    graph_time_s: p.time_s,
                    nodes_expanded: 0,
                    nodes_generated: 0,
                    price_iterations: 0,
                    heuristic_start_j: 0.0,
                });
            }
        }
        let mut r = best.ok_or(SearchFailure::NoPath)?;
        r.nodes_expanded = fine.expanded;
        r.nodes_generated = fine.generated;
        r.price_iterations = fine.iterations;
        r.heuristic_start_j = fine.h_start;
        Ok(r)
    }

    /// The speed band of the fine search: at every layer, the speeds of the coarse
    /// `paths` there (linear between their knots) ± `half_rad_s`, their union.
    fn band_around(&self, paths: &[&PricedPath], half_rad_s: f64) -> Vec<(f64, f64)> {
        (0..self.layers_m.len())
            .map(|j| {
                let s = self.layers_m[j];
                let mut lo = f64::INFINITY;
                let mut hi = f64::NEG_INFINITY;
                for p in paths {
                    let v = crate::math::interp(&p.knot_s_m, &p.knot_speed_rad_s, s);
                    lo = lo.min(v - half_rad_s);
                    hi = hi.max(v + half_rad_s);
                }
                (lo, hi)
            })
            .collect()
    }

    /// The control over exactly `[0, T]`: cut at T (the voltage interpolated there) when
    /// the plan arrives late, or extended to T at 0 V (the bike rolls on past D, which
    /// the free final position allows) when it arrives early.
    fn fit_to_budget(&self, c: &Control) -> Control {
        let big_t = self.duration_s;
        let mut out = Control::default();
        for (k, (&t, &u)) in c.t_s.iter().zip(&c.voltage_v).enumerate() {
            if t < big_t - 1e-9 {
                out.t_s.push(t);
                out.voltage_v.push(u);
            } else {
                let (t0, u0) = (c.t_s[k.saturating_sub(1)], c.voltage_v[k.saturating_sub(1)]);
                let w = if t > t0 { (big_t - t0) / (t - t0) } else { 1.0 };
                out.t_s.push(big_t);
                out.voltage_v.push(u0 + w * (u - u0));
                return out;
            }
        }
        out.t_s.push(big_t);
        out.voltage_v.push(0.0);
        out
    }
}
