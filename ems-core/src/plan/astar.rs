//! The A* search of the paper's Section 4 over the sampled time, state and
//! piecewise-affine voltage.
//!
//! - Time (Eq. 17): `t_k = k·Δt`, `k = 0..k_f = ceil(T/Δt)`, the last step shortened so
//!   that `t_{k_f} = T` exactly.
//! - Control (Eqs. 19–20): at each `t_k` the next knot `u_{k+1}` is chosen in
//!   `{0, Δu, …, u_max}`; the voltage is linear between knots. The knot in force is part
//!   of a node (two nodes with the same state but different `u_k` have different
//!   successors), and `u_0` is free.
//! - State (Eq. 18): cells of `Δx1 × Δx2` with `Δx1 = Δx2·Δt` (paper's coherence rule).
//!   Where the paper rounds the state to the nearest grid point, we keep the exact
//!   continuous state in the node and use the cell only to merge nodes (the "hybrid A*"
//!   of Dolgov et al. 2008): per cell `(k, x1, x2, u_k)` only the cheapest node found is
//!   kept. Every path of the graph is then a true trajectory of the model under its
//!   control, so the graph's cost is the control's real cost (up to the edge integrator)
//!   and rounding cannot drift the position; the price is that the merge makes the
//!   search optimal over representatives rather than over the exact graph. Within a
//!   cell the representative is the node of smallest `f = g + h` (not `g`: a cell spans
//!   positions, and the node behind always spent less). Coarser cells than the paper's
//!   (`dx1_rad`, `merge_voltage`) shrink the search at a measured cost in energy
//!   (docs/VALIDATION.md).
//! - Edges: the model integrated over `[t_k, t_{k+1}]` by RK4 sub-steps; cost = battery
//!   energy (Eq. 8), negative when regenerating.
//! - Goal: `t = T` with `s ≥ D = v̄_min·T` (the average-speed constraint, Eq. 10).
//!   Nodes that can no longer reach D at the top speed, that exceed the top speed
//!   `x2_max` (paper: 25 rad/s) or leave the route are pruned.
//! - Order: `f = g + w·h` with the heuristic of [`super::heuristic`]; `w = 1` is A*
//!   proper; `w > 1` (weighted A*, Pohl 1970) trades optimality for speed.
//!
//! Storage is a node arena, a binary heap and an open-addressing cell table (no
//! `std` hash map, so this runs under `alloc` alone).

use alloc::collections::BinaryHeap;
use alloc::vec;
use alloc::vec::Vec;
use core::cmp::Ordering;

use super::heuristic::{BoundSettings, Heuristic};
use super::model::{BikeModel, Control, SimState};
use super::profile::Profile;

/// Which heuristic the search uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeuristicKind {
    /// The paper's Eq. (28).
    Eq28,
    /// The larger of Eq. (28) and the Lagrangian chunk bound.
    ChunkBound,
}

/// Discretisation and search settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AstarSettings {
    /// Time step Δt, s.
    pub dt_s: f64,
    /// Voltage quantum Δu, V (paper: 4 V).
    pub du_v: f64,
    /// Speed cell Δx2, rad/s (paper: 0.5 rad/s).
    pub dx2_rad_s: f64,
    /// Position cell Δx1, rad; `None` for the paper's `Δx2·Δt`.
    pub dx1_rad: Option<f64>,
    /// RK4 sub-steps per edge.
    pub substeps: usize,
    /// Top speed x2_max, rad/s (paper: 25 rad/s).
    pub max_speed_rad_s: f64,
    /// Heuristic weight w (1 = A*).
    pub weight: f64,
    /// Which heuristic.
    pub heuristic: HeuristicKind,
    /// Settings of the chunk bound.
    pub bound: BoundSettings,
    /// Node budget: the search gives up after generating this many nodes.
    pub max_nodes: usize,
    /// Merge nodes that differ only in the voltage knot in force (the cell key then
    /// omits `u_k`).
    pub merge_voltage: bool,
    /// Most nodes expanded per time layer (`usize::MAX`: none, plain A*). See the
    /// module docs: a cap makes the search a best-first beam, no longer optimal.
    pub max_expansions_per_layer: usize,
}

impl Default for AstarSettings {
    fn default() -> Self {
        Self {
            dt_s: 2.0,
            du_v: 4.0,
            dx2_rad_s: 0.5,
            dx1_rad: None,
            substeps: 4,
            max_speed_rad_s: 25.0,
            weight: 1.0,
            heuristic: HeuristicKind::ChunkBound,
            bound: BoundSettings::default(),
            max_nodes: 20_000_000,
            max_expansions_per_layer: usize::MAX,
            merge_voltage: false,
        }
    }
}

/// Outcome of a search.
#[derive(Debug, Clone, PartialEq)]
pub struct AstarResult {
    /// The voltage knots of the cheapest path found (at `t_k`).
    pub control: Control,
    /// The path's cost as the search integrated it, J.
    pub graph_energy_j: f64,
    /// Final state of the path.
    pub end: SimState,
    /// Nodes taken from the open list and expanded.
    pub nodes_expanded: usize,
    /// Nodes created (pushed).
    pub nodes_generated: usize,
    /// Heuristic at the start state, J.
    pub heuristic_start_j: f64,
}

/// Why the search found no path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SearchFailure {
    /// The open list emptied: no control reaches the distance in time.
    NoPath,
    /// The node budget ran out.
    Budget,
}

#[derive(Debug, Clone, Copy)]
struct Node {
    x1: f64,
    x2: f64,
    g: f64,
    parent: u32,
    layer: u32,
    iu: u16,
}

#[derive(Debug, Clone, Copy)]
struct Entry {
    f: f64,
    layer: u32,
    idx: u32,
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
    /// Min-heap on f; ties go to the deeper node (fewer expansions on plateaus).
    fn cmp(&self, o: &Self) -> Ordering {
        o.f.total_cmp(&self.f).then(self.layer.cmp(&o.layer))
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

/// The search problem: a bike, a route, a time budget and a distance to reach.
#[derive(Debug)]
pub struct Search<'a> {
    model: &'a BikeModel,
    profile: &'a Profile,
    duration_s: f64,
    target_m: f64,
    settings: AstarSettings,
    heuristic: Heuristic,
}

impl<'a> Search<'a> {
    /// Prepare a search (precomputes the heuristic). `target_m ≤ profile.length_m()`.
    pub fn new(
        model: &'a BikeModel,
        profile: &'a Profile,
        duration_s: f64,
        target_m: f64,
        settings: AstarSettings,
    ) -> Self {
        let heuristic = Heuristic::new(
            model,
            profile,
            duration_s,
            target_m,
            settings.max_speed_rad_s,
            &settings.bound,
            settings.heuristic == HeuristicKind::ChunkBound,
        );
        Self {
            model,
            profile,
            duration_s,
            target_m,
            settings,
            heuristic,
        }
    }

    /// The heuristic in use.
    pub fn heuristic(&self) -> &Heuristic {
        &self.heuristic
    }

    /// Number of time steps k_f (Eq. 17).
    pub fn n_steps(&self) -> usize {
        libm::ceil(self.duration_s / self.settings.dt_s - 1e-9).max(1.0) as usize
    }

    /// Time of knot k, s.
    pub fn knot_time_s(&self, k: usize) -> f64 {
        (k as f64 * self.settings.dt_s).min(self.duration_s)
    }

    /// Run A* from rest at s = 0.
    pub fn run(&self) -> Result<AstarResult, SearchFailure> {
        let st = &self.settings;
        let m = self.model;
        let kf = self.n_steps();
        let nu = (libm::floor(m.max_voltage_v / st.du_v + 1e-9) as usize + 1).min(1024);
        let volts = |iu: u16| (iu as f64 * st.du_v).min(m.max_voltage_v);
        let dx1 = st.dx1_rad.unwrap_or(st.dx2_rad_s * st.dt_s).max(1e-6);
        let dx2 = st.dx2_rad_s.max(1e-6);
        let rw = m.wheel_radius_m;
        let target_x1 = self.target_m / rw;
        let route_x1 = self.profile.length_m() / rw;
        let key = |layer: u32, x1: f64, x2: f64, iu: u16| -> u64 {
            let c1 = (x1 / dx1) as u64 & 0xFF_FFFF;
            let c2 = (x2 / dx2) as u64 & 0xFFF;
            let iu = if st.merge_voltage { 0 } else { iu as u64 };
            ((layer as u64) << 46) | (c1 << 22) | (c2 << 10) | iu
        };
        let w = st.weight.max(1.0);
        let mut nodes: Vec<Node> = Vec::with_capacity(1 << 16);
        let mut open = BinaryHeap::with_capacity(1 << 16);
        let mut cells = CellTable::new();
        let mut fvals: Vec<f64> = Vec::with_capacity(1 << 16);
        let h0 = self.heuristic.value_j(self.profile, 0.0, 0.0, 0.0);
        for iu in 0..nu as u16 {
            let idx = nodes.len() as u32;
            nodes.push(Node {
                x1: 0.0,
                x2: 0.0,
                g: 0.0,
                parent: u32::MAX,
                layer: 0,
                iu,
            });
            cells.insert(key(0, 0.0, 0.0, iu), idx);
            fvals.push(w * h0);
            open.push(Entry {
                f: w * h0,
                layer: 0,
                idx,
            });
        }
        let mut expanded = 0usize;
        let mut per_layer = vec![0usize; kf + 1];
        while let Some(e) = open.pop() {
            let n = nodes[e.idx as usize];
            if cells.get(key(n.layer, n.x1, n.x2, n.iu)) != Some(e.idx) {
                continue; // a cheaper node replaced it in its cell
            }
            let k = n.layer as usize;
            if k == kf {
                return Ok(self.reconstruct(&nodes, e.idx, expanded, h0));
            }
            if per_layer[k] >= st.max_expansions_per_layer {
                continue;
            }
            per_layer[k] += 1;
            expanded += 1;
            let t0 = self.knot_time_s(k);
            let t1 = self.knot_time_s(k + 1);
            let u0 = volts(n.iu);
            for iu in 0..nu as u16 {
                let mut s = SimState {
                    t_s: t0,
                    x1_rad: n.x1,
                    x2_rad_s: n.x2,
                    energy_j: n.g,
                };
                m.advance(self.profile, &mut s, u0, volts(iu), t1 - t0, st.substeps);
                if s.x2_rad_s > st.max_speed_rad_s
                    || s.x1_rad > route_x1
                    || s.x1_rad + st.max_speed_rad_s * (self.duration_s - t1) < target_x1
                {
                    continue;
                }
                let layer = (k + 1) as u32;
                let kk = key(layer, s.x1_rad, s.x2_rad_s, iu);
                let h = self
                    .heuristic
                    .value_j(self.profile, t1, s.x1_rad, s.x2_rad_s);
                let f = s.energy_j + w * h;
                if let Some(old) = cells.get(kk)
                    && fvals[old as usize] <= f
                {
                    continue;
                }
                if nodes.len() >= st.max_nodes {
                    return Err(SearchFailure::Budget);
                }
                let idx = nodes.len() as u32;
                nodes.push(Node {
                    x1: s.x1_rad,
                    x2: s.x2_rad_s,
                    g: s.energy_j,
                    parent: e.idx,
                    layer,
                    iu,
                });
                cells.insert(kk, idx);
                fvals.push(f);
                open.push(Entry { f, layer, idx });
            }
        }
        Err(SearchFailure::NoPath)
    }

    fn reconstruct(&self, nodes: &[Node], goal: u32, expanded: usize, h0: f64) -> AstarResult {
        let mut path = Vec::new();
        let mut i = goal;
        while i != u32::MAX {
            path.push(nodes[i as usize]);
            i = nodes[i as usize].parent;
        }
        path.reverse();
        let t_s = (0..path.len()).map(|k| self.knot_time_s(k)).collect();
        let voltage_v = path
            .iter()
            .map(|n| (n.iu as f64 * self.settings.du_v).min(self.model.max_voltage_v))
            .collect();
        let last = nodes[goal as usize];
        AstarResult {
            control: Control { t_s, voltage_v },
            graph_energy_j: last.g,
            end: SimState {
                t_s: self.duration_s,
                x1_rad: last.x1,
                x2_rad_s: last.x2,
                energy_j: last.g,
            },
            nodes_expanded: expanded,
            nodes_generated: nodes.len(),
            heuristic_start_j: h0,
        }
    }
}
