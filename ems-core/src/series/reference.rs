//! The SoC reference SoC°, generated at trip start from the route (series
//! paper, Section 5.3 and Eq. (16)).
//!
//! Steps, as the paper lists them:
//! 1. Speed heuristic: the route is cut in cells of `step_m`; on each the
//!    steady speed is the one at which a constant wheel power P_w* holds
//!    F_f(v, ϑ)·v = P_w* (Eq. (2)), saturated at 25 km/h (downhill, where the
//!    equation may have no root below it, the speed is 25 km/h and P_w
//!    follows). Transients are at constant acceleration (0.5 m/s²) and
//!    deceleration (1 m/s²), from rest to rest (a forward and a backward pass
//!    on v²). P_w* is bisected so the route takes the expected duration T̂.
//!    Each cell's steady speed is the root of a cubic (`Cell`), found by
//!    Newton's method inside a kept bracket, started from that cell's root
//!    at the previous P_w*; a run of equal grades is solved once. This gives
//!    the plan of the first implementation (60 bisections per cell and per
//!    P_w*, with the grade's sine and cosine at every evaluation) to within
//!    rounding, 4.4e-16 in SoC° on the tested routes, at 1/20–1/50 of the
//!    instructions.
//! 2. Motor power per cell from Eqs. (1)–(3).
//! 3. A constant cyclist load P̄_g is bisected so that the battery power
//!    P_b = P_m − P̄_g, saturated to the battery's limits (250 W), delivers the
//!    requested ΔSoC; where P_b saturates the cyclist takes the excess, and
//!    the constant P̄_g is correspondingly lower elsewhere.
//! 4. SoC°(t) = SoC(0) − ∫P_b dτ/(Q_b·v_oc) (Eq. (16)), with v_oc at the mean
//!    of start and target SoC.
//!
//! Choice where the paper is silent: the reference is stored against
//! distance, not time (Fig. 5 feeds the elapsed distance d to the reference
//! block). A rider slower or faster than the heuristic then meets the hills
//! where the reference expects them. Without elevation data the same
//! procedure runs on a flat route, which gives (nearly) the distance ramp of
//! the baseline.

use super::params::{SeriesParams, motor_power_w};
use crate::error::{ParamError, check_range};
use crate::math;
use crate::vehicle::{Grade, Vehicle};
use alloc::vec::Vec;

/// A route plan: SoC° against distance and the trip estimates of Eq. (15).
#[derive(Debug, Clone, PartialEq)]
pub struct RoutePlan {
    /// Spacing of `soc_ref`, m.
    pub step_m: f64,
    /// SoC° at distance i·step_m (cells + 1 values), fraction.
    pub soc_ref: Vec<f64>,
    /// Heuristic speed per cell, m/s.
    pub speed_mps: Vec<f64>,
    /// Estimated motor power per cell, W.
    pub motor_power_w: Vec<f64>,
    /// Time spent in each cell, s.
    pub cell_time_s: Vec<f64>,
    /// P̂_m, the time-averaged motor power of the estimate, W.
    pub motor_power_avg_w: f64,
    /// The constant cyclist load P̄_g of step 3, W.
    pub gen_power_w: f64,
    /// The constant wheel power P_w* of the heuristic, W.
    pub wheel_power_w: f64,
    /// Duration of the estimate, s.
    pub duration_s: f64,
    /// False when ΔSoC cannot be met within the power limits (the nearest
    /// feasible plan is returned).
    pub target_reachable: bool,
}

impl RoutePlan {
    /// SoC°(d), linear between cells, held after the end.
    pub fn soc_at(&self, distance_m: f64) -> f64 {
        let n = self.soc_ref.len();
        if n == 0 {
            return 0.0;
        }
        let x = if distance_m.is_finite() {
            distance_m.max(0.0) / self.step_m
        } else {
            0.0
        };
        let i = x as usize;
        if i + 1 >= n {
            return self.soc_ref[n - 1];
        }
        let t = x - i as f64;
        self.soc_ref[i] + t * (self.soc_ref[i + 1] - self.soc_ref[i])
    }

    /// Route length, m.
    pub fn distance_m(&self) -> f64 {
        self.step_m * self.speed_mps.len() as f64
    }
}

/// Inputs of [`plan_route`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RouteInput<'a> {
    /// Grade every `step_m`, rad (all zeros, or `elevation_known = false`, for a flat estimate).
    pub slope_rad: &'a [f64],
    /// Cell length, m.
    pub step_m: f64,
    /// Expected trip duration T̂, s.
    pub duration_s: f64,
    /// SoC(0), fraction.
    pub soc_start: f64,
    /// SoC°(T̂), fraction.
    pub soc_target: f64,
    /// Use the grades; false runs the flat-route variant.
    pub elevation_known: bool,
}

const ACCEL_MPS2: f64 = 0.5;
const DECEL_MPS2: f64 = 1.0;
const VMAX_MPS: f64 = 25.0 / 3.6;
const VMIN_MPS: f64 = 0.5;

/// Most Newton steps [`Cell::steady_speed`] takes before it stops. Newton on
/// this cubic converges quadratically from any start in the bracket (it is
/// convex and increasing there), in 3–6 steps from a warm start; the cap
/// only bounds the bisection fallback, which needs about 45 halvings of the
/// 0–7 m/s bracket to reach [`SPEED_TOL_MPS`].
const NEWTON_MAX_STEPS: usize = 100;

/// Newton stops when its step is below this, m/s. The error after a step
/// that small is of order its square over the curvature scale, far below
/// one ulp of a speed, so the speed is the root to rounding: what the 60
/// bisections of the first implementation gave (tests compare the two).
const SPEED_TOL_MPS: f64 = 1e-12;

/// One cell of the route, with everything its steady speed needs that does
/// not depend on the wheel power P_w* the heuristic tries: computed once per
/// route rather than once per evaluation of the road load (the sine and
/// cosine of the grade were most of the planner's time, 60 bisection steps on
/// P_w* × 60 on the speed × every cell).
///
/// On v > 0 the road load of Eq. (2) (no bearing friction, as
/// [`SeriesParams::vehicle`] sets it) is F_f(v, ϑ) = a + k·v², with
/// a = M·g·(sin ϑ + C_r·cos ϑ) and k = ½·ρ·C_x·A, so the steady-state
/// condition F_f·v = P_w* is the cubic f(v) = k·v³ + a·v − P_w* = 0.
#[derive(Debug, Clone, Copy)]
struct Cell {
    grade: Grade,
    /// a, the part of F_f constant in v, N (from the vehicle model: F_f(1) − k).
    road_load_const_n: f64,
    /// k, the drag coefficient of F_f, N/(m/s)².
    drag_n_per_mps2: f64,
    /// The lower end of the bracket: where f has its minimum on a descent
    /// (a < 0: v = √(−a/(3k))), else 0, m/s; f increases from there on.
    lo_mps: f64,
    /// F_f·v at `lo_mps`, W.
    lo_power_w: f64,
    /// F_f·v at [`VMAX_MPS`], W: at or above this wheel power the speed saturates.
    vmax_power_w: f64,
}

impl Cell {
    fn new(veh: &Vehicle, drag_n_per_mps2: f64, slope_rad: f64) -> Self {
        let grade = Grade::new(slope_rad);
        let k = drag_n_per_mps2;
        let a = veh.road_load_on(1.0, &grade) - k;
        let lo_mps = if a < 0.0 {
            math::sqrt(-a / (3.0 * k)).min(VMAX_MPS)
        } else {
            0.0
        };
        Self {
            grade,
            road_load_const_n: a,
            drag_n_per_mps2: k,
            lo_mps,
            lo_power_w: veh.road_load_on(lo_mps, &grade) * lo_mps,
            vmax_power_w: veh.road_load_on(VMAX_MPS, &grade) * VMAX_MPS,
        }
    }

    /// The steady speed at wheel power `wheel_w`: the root of f in
    /// [`lo_mps`, VMAX], saturated at 25 km/h (downhill, where f may have no
    /// root below it) and floored at [`VMIN_MPS`].
    ///
    /// Newton's method from `guess` (the root of a nearby cell or of the
    /// previous P_w*; anything outside the bracket starts at its top), with
    /// the bracket kept: every evaluation moves one of its ends, and a step
    /// that would leave it is replaced by a bisection, so the iteration
    /// cannot diverge whatever the guess. f is evaluated on the vehicle
    /// model ([`Vehicle::road_load_on`]); f' = 3k·v² + a only steers the steps.
    fn steady_speed(&self, veh: &Vehicle, wheel_w: f64, guess: f64) -> f64 {
        if self.vmax_power_w - wheel_w <= 0.0 {
            return VMAX_MPS;
        }
        if self.lo_power_w - wheel_w >= 0.0 {
            return self.lo_mps.max(VMIN_MPS);
        }
        let f = |v: f64| veh.road_load_on(v, &self.grade) * v - wheel_w;
        let (mut lo, mut hi) = (self.lo_mps, VMAX_MPS);
        let mut v = if guess > lo && guess < hi { guess } else { hi };
        for _ in 0..NEWTON_MAX_STEPS {
            let fv = f(v);
            if fv > 0.0 {
                hi = v;
            } else if fv < 0.0 {
                lo = v;
            } else {
                break;
            }
            let slope = 3.0 * self.drag_n_per_mps2 * v * v + self.road_load_const_n;
            let mut next = v - fv / slope;
            if !(next > lo && next < hi) {
                next = 0.5 * (lo + hi);
            }
            let step = math::abs(next - v);
            v = next;
            if step <= SPEED_TOL_MPS {
                break;
            }
        }
        v.max(VMIN_MPS)
    }
}

/// The steady speed on a grade at a wheel power (see [`Cell::steady_speed`]).
#[cfg(test)]
fn steady_speed(p: &SeriesParams, slope_rad: f64, wheel_w: f64) -> f64 {
    let veh = p.vehicle();
    Cell::new(&veh, drag_n_per_mps2(p), slope_rad).steady_speed(&veh, wheel_w, VMAX_MPS)
}

/// k = ½·ρ·C_x·A of Eq. (2), N/(m/s)².
fn drag_n_per_mps2(p: &SeriesParams) -> f64 {
    0.5 * p.air_density_kg_per_m3 * p.drag_coeff * p.frontal_area_m2
}

/// The route's cells and the speed heuristic over them (step 1 of the module doc).
struct Route {
    veh: Vehicle,
    cells: Vec<Cell>,
    /// Cell length, m.
    ds: f64,
    /// The steady speed of each cell at the last P_w* tried, m/s: the next
    /// P_w*'s Newton starts there (the bisection on P_w* moves it little).
    steady: Vec<f64>,
}

impl Route {
    fn new(p: &SeriesParams, slopes: &[f64], ds: f64) -> Self {
        let veh = p.vehicle();
        let k = drag_n_per_mps2(p);
        let mut cells: Vec<Cell> = Vec::with_capacity(slopes.len());
        for &th in slopes {
            // A run of equal grades (a flat route is one) shares its cell.
            let cell = match cells.last() {
                Some(c) if c.grade.slope_rad.to_bits() == th.to_bits() => *c,
                _ => Cell::new(&veh, k, th),
            };
            cells.push(cell);
        }
        Self {
            veh,
            cells,
            ds,
            steady: alloc::vec![VMAX_MPS; slopes.len()],
        }
    }

    /// The heuristic speed of every cell at wheel power `wheel_w` into `v`:
    /// the steady speeds, then the transients (a forward pass accelerating
    /// from rest, a backward pass stopping at the end, on v²).
    fn speeds(&mut self, wheel_w: f64, v: &mut Vec<f64>) {
        v.clear();
        let mut prev: Option<(u64, f64)> = None;
        for (cell, steady) in self.cells.iter().zip(self.steady.iter_mut()) {
            // The same grade as the cell before: the same speed.
            let bits = cell.grade.slope_rad.to_bits();
            *steady = match prev {
                Some((b, s)) if b == bits => s,
                _ => cell.steady_speed(&self.veh, wheel_w, *steady),
            };
            prev = Some((bits, *steady));
            v.push(*steady);
        }
        let ds = self.ds;
        let mut prev = 0.0f64;
        for vi in v.iter_mut() {
            *vi = vi
                .min(math::sqrt(prev * prev + 2.0 * ACCEL_MPS2 * ds))
                .max(VMIN_MPS);
            prev = *vi;
        }
        let mut next = 0.0f64;
        for vi in v.iter_mut().rev() {
            *vi = vi
                .min(math::sqrt(next * next + 2.0 * DECEL_MPS2 * ds))
                .max(VMIN_MPS);
            next = *vi;
        }
    }
}

struct Profile {
    speed: Vec<f64>,
    time: Vec<f64>,
    motor: Vec<f64>,
}

/// The speeds, cell times and motor powers (Eqs. (1)–(3)) at wheel power `wheel_w`.
fn profile(p: &SeriesParams, route: &mut Route, wheel_w: f64) -> Profile {
    let mut v = Vec::with_capacity(route.cells.len());
    route.speeds(wheel_w, &mut v);
    let n = v.len();
    let ds = route.ds;
    let mut time = Vec::with_capacity(n);
    let mut motor = Vec::with_capacity(n);
    let mut prev = 0.0f64;
    for (vi, cell) in v.iter().zip(&route.cells) {
        let a = (vi * vi - prev * prev) / (2.0 * ds);
        let pw = (p.mass_kg * a + route.veh.road_load_on(*vi, &cell.grade)) * vi;
        time.push(ds / vi);
        motor.push(motor_power_w(p, pw));
        prev = *vi;
    }
    Profile {
        speed: v,
        time,
        motor,
    }
}

fn battery_energy_j(p: &SeriesParams, prof: &Profile, gen_w: f64) -> f64 {
    prof.motor
        .iter()
        .zip(&prof.time)
        .map(|(&pm, &dt)| {
            let pb = math::clamp(pm - gen_w, p.battery_power_min_w, p.battery_power_max_w);
            pb.min(pm.max(p.battery_power_min_w)) * dt
        })
        .sum()
}

/// Build the route plan (see the module doc).
pub fn plan_route(p: &SeriesParams, input: &RouteInput<'_>) -> Result<RoutePlan, ParamError> {
    check_range("reference.step_m", input.step_m, 0.1, 1e4)?;
    check_range("reference.duration_s", input.duration_s, 1.0, 1e6)?;
    check_range("reference.soc_start", input.soc_start, 0.0, 1.0)?;
    check_range("reference.soc_target", input.soc_target, 0.0, 1.0)?;
    if input.slope_rad.is_empty() {
        return Err(ParamError::Inconsistent {
            field: "reference.slope_rad",
            reason: "the route has no cells",
        });
    }
    if input.slope_rad.iter().any(|s| !s.is_finite()) {
        return Err(ParamError::Inconsistent {
            field: "reference.slope_rad",
            reason: "a grade is not finite",
        });
    }
    let slopes: Vec<f64> = if input.elevation_known {
        input.slope_rad.to_vec()
    } else {
        alloc::vec![0.0; input.slope_rad.len()]
    };
    let ds = input.step_m;
    let mut route = Route::new(p, &slopes, ds);
    let mut speeds = Vec::with_capacity(slopes.len());
    let mut total_time = |w: f64| {
        route.speeds(w, &mut speeds);
        speeds.iter().map(|v| ds / v).sum::<f64>()
    };
    let (mut lo, mut hi) = (0.1f64, 3000.0f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if total_time(mid) > input.duration_s {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let wheel_w = 0.5 * (lo + hi);
    let prof = profile(p, &mut route, wheel_w);
    let duration_s: f64 = prof.time.iter().sum();
    let motor_avg = prof
        .motor
        .iter()
        .zip(&prof.time)
        .map(|(a, b)| a * b)
        .sum::<f64>()
        / duration_s;
    let v_oc = p.ocv_v(0.5 * (input.soc_start + input.soc_target));
    let qv = p.capacity_c() * v_oc;
    let needed_j = (input.soc_start - input.soc_target) * qv;
    let (mut glo, mut ghi) = (p.gen_power_min_w, p.gen_power_max_w);
    let reachable =
        battery_energy_j(p, &prof, ghi) <= needed_j && battery_energy_j(p, &prof, glo) >= needed_j;
    for _ in 0..60 {
        let mid = 0.5 * (glo + ghi);
        if battery_energy_j(p, &prof, mid) > needed_j {
            glo = mid;
        } else {
            ghi = mid;
        }
    }
    let gen_w = 0.5 * (glo + ghi);
    let mut soc_ref = Vec::with_capacity(slopes.len() + 1);
    let mut soc = input.soc_start;
    soc_ref.push(soc);
    for (&pm, &dt) in prof.motor.iter().zip(&prof.time) {
        let pb = math::clamp(pm - gen_w, p.battery_power_min_w, p.battery_power_max_w)
            .min(pm.max(p.battery_power_min_w));
        soc -= pb * dt / qv;
        soc_ref.push(math::clamp(soc, p.soc_min, p.soc_max));
    }
    Ok(RoutePlan {
        step_m: ds,
        soc_ref,
        speed_mps: prof.speed,
        motor_power_w: prof.motor,
        cell_time_s: prof.time,
        motor_power_avg_w: motor_avg,
        gen_power_w: gen_w,
        wheel_power_w: wheel_w,
        duration_s,
        target_reachable: reachable,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::series::track::{TrackId, synthetic};

    /// The first implementation of the speed heuristic and of [`plan_route`]
    /// (commit 5219e20), kept verbatim as the yardstick of the faster one:
    /// 60 bisections on the steady speed of every cell, with the grade's sine
    /// and cosine at each evaluation, for each of 60 bisections on P_w*.
    mod first {
        use super::super::{
            ACCEL_MPS2, DECEL_MPS2, Profile, RouteInput, RoutePlan, VMAX_MPS, VMIN_MPS,
            battery_energy_j,
        };
        use crate::error::{ParamError, check_range};
        use crate::math;
        use crate::series::params::{SeriesParams, motor_power_w};
        use alloc::vec::Vec;

        fn steady_speed(p: &SeriesParams, slope_rad: f64, wheel_w: f64) -> f64 {
            let veh = p.vehicle();
            let f = |v: f64| veh.road_load_n(v, slope_rad) * v - wheel_w;
            if f(VMAX_MPS) <= 0.0 {
                return VMAX_MPS;
            }
            // f is increasing beyond its minimum; bisect between the minimum and vmax.
            let k = 0.5 * p.air_density_kg_per_m3 * p.drag_coeff * p.frontal_area_m2;
            let a = veh.road_load_n(1.0, slope_rad) - k; // the part linear in v
            let mut lo = if a < 0.0 {
                math::sqrt(-a / (3.0 * k)).min(VMAX_MPS)
            } else {
                0.0
            };
            let mut hi = VMAX_MPS;
            if f(lo) >= 0.0 {
                return lo.max(VMIN_MPS);
            }
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if f(mid) > 0.0 {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            (0.5 * (lo + hi)).max(VMIN_MPS)
        }

        fn profile(p: &SeriesParams, slopes: &[f64], ds: f64, wheel_w: f64) -> Profile {
            let n = slopes.len();
            let mut v: Vec<f64> = slopes
                .iter()
                .map(|&th| steady_speed(p, th, wheel_w))
                .collect();
            // Forward pass (acceleration from rest), backward pass (stop at the end).
            let mut prev = 0.0f64;
            for vi in v.iter_mut() {
                *vi = vi
                    .min(math::sqrt(prev * prev + 2.0 * ACCEL_MPS2 * ds))
                    .max(VMIN_MPS);
                prev = *vi;
            }
            let mut next = 0.0f64;
            for vi in v.iter_mut().rev() {
                *vi = vi
                    .min(math::sqrt(next * next + 2.0 * DECEL_MPS2 * ds))
                    .max(VMIN_MPS);
                next = *vi;
            }
            let mut time = Vec::with_capacity(n);
            let mut motor = Vec::with_capacity(n);
            let veh = p.vehicle();
            let mut prev = 0.0f64;
            for i in 0..n {
                let a = (v[i] * v[i] - prev * prev) / (2.0 * ds);
                let pw = (p.mass_kg * a + veh.road_load_n(v[i], slopes[i])) * v[i];
                time.push(ds / v[i]);
                motor.push(motor_power_w(p, pw));
                prev = v[i];
            }
            Profile {
                speed: v,
                time,
                motor,
            }
        }

        /// `plan_route` as first written (commit 5219e20).
        pub fn plan_route(
            p: &SeriesParams,
            input: &RouteInput<'_>,
        ) -> Result<RoutePlan, ParamError> {
            check_range("reference.step_m", input.step_m, 0.1, 1e4)?;
            check_range("reference.duration_s", input.duration_s, 1.0, 1e6)?;
            check_range("reference.soc_start", input.soc_start, 0.0, 1.0)?;
            check_range("reference.soc_target", input.soc_target, 0.0, 1.0)?;
            if input.slope_rad.is_empty() {
                return Err(ParamError::Inconsistent {
                    field: "reference.slope_rad",
                    reason: "the route has no cells",
                });
            }
            if input.slope_rad.iter().any(|s| !s.is_finite()) {
                return Err(ParamError::Inconsistent {
                    field: "reference.slope_rad",
                    reason: "a grade is not finite",
                });
            }
            let slopes: Vec<f64> = if input.elevation_known {
                input.slope_rad.to_vec()
            } else {
                alloc::vec![0.0; input.slope_rad.len()]
            };
            let ds = input.step_m;
            let total_time = |w: f64| profile(p, &slopes, ds, w).time.iter().sum::<f64>();
            let (mut lo, mut hi) = (0.1f64, 3000.0f64);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if total_time(mid) > input.duration_s {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            let wheel_w = 0.5 * (lo + hi);
            let prof = profile(p, &slopes, ds, wheel_w);
            let duration_s: f64 = prof.time.iter().sum();
            let motor_avg = prof
                .motor
                .iter()
                .zip(&prof.time)
                .map(|(a, b)| a * b)
                .sum::<f64>()
                / duration_s;
            let v_oc = p.ocv_v(0.5 * (input.soc_start + input.soc_target));
            let qv = p.capacity_c() * v_oc;
            let needed_j = (input.soc_start - input.soc_target) * qv;
            let (mut glo, mut ghi) = (p.gen_power_min_w, p.gen_power_max_w);
            let reachable = battery_energy_j(p, &prof, ghi) <= needed_j
                && battery_energy_j(p, &prof, glo) >= needed_j;
            for _ in 0..60 {
                let mid = 0.5 * (glo + ghi);
                if battery_energy_j(p, &prof, mid) > needed_j {
                    glo = mid;
                } else {
                    ghi = mid;
                }
            }
            let gen_w = 0.5 * (glo + ghi);
            let mut soc_ref = Vec::with_capacity(slopes.len() + 1);
            let mut soc = input.soc_start;
            soc_ref.push(soc);
            for (&pm, &dt) in prof.motor.iter().zip(&prof.time) {
                let pb = math::clamp(pm - gen_w, p.battery_power_min_w, p.battery_power_max_w)
                    .min(pm.max(p.battery_power_min_w));
                soc -= pb * dt / qv;
                soc_ref.push(math::clamp(soc, p.soc_min, p.soc_max));
            }
            Ok(RoutePlan {
                step_m: ds,
                soc_ref,
                speed_mps: prof.speed,
                motor_power_w: prof.motor,
                cell_time_s: prof.time,
                motor_power_avg_w: motor_avg,
                gen_power_w: gen_w,
                wheel_power_w: wheel_w,
                duration_s,
                target_reachable: reachable,
            })
        }
    }

    /// How far the Newton heuristic may move the plan from the first
    /// implementation's: SoC° by 1e-9 (a millionth of the smallest ΔSoC a
    /// ride asks, about 1e-3; the bike reads SoC to 1e-4 at best), speeds by
    /// 1e-9 m/s, powers by 1e-6 W, the duration by 1e-6 s. Both solve the
    /// same equations to rounding (60 bisections, Newton to 1e-12 m/s), so
    /// what is left is the order in which rounding falls; measured, the
    /// largest SoC° difference over the cases below is 4.4e-16 (2 ulps).
    const SOC_TOL: f64 = 1e-9;
    const SPEED_TOL: f64 = 1e-9;
    const POWER_TOL_W: f64 = 1e-6;
    const TIME_TOL_S: f64 = 1e-6;

    fn max_diff(a: &[f64], b: &[f64]) -> f64 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    /// Plan `input` both ways and check every output against its tolerance.
    fn agrees_with_first(name: &str, input: &RouteInput<'_>) {
        let p = SeriesParams::default();
        let new = plan_route(&p, input).unwrap();
        let old = first::plan_route(&p, input).unwrap();
        let soc = max_diff(&new.soc_ref, &old.soc_ref);
        assert!(soc <= SOC_TOL, "{name}: SoC° differs by {soc}");
        let v = max_diff(&new.speed_mps, &old.speed_mps);
        assert!(v <= SPEED_TOL, "{name}: speed differs by {v} m/s");
        let t = max_diff(&new.cell_time_s, &old.cell_time_s);
        assert!(t <= TIME_TOL_S, "{name}: a cell's time differs by {t} s");
        let pm = max_diff(&new.motor_power_w, &old.motor_power_w);
        assert!(pm <= POWER_TOL_W, "{name}: motor power differs by {pm} W");
        for (what, a, b, tol) in [
            (
                "P̂_m",
                new.motor_power_avg_w,
                old.motor_power_avg_w,
                POWER_TOL_W,
            ),
            ("P̄_g", new.gen_power_w, old.gen_power_w, POWER_TOL_W),
            ("P_w*", new.wheel_power_w, old.wheel_power_w, POWER_TOL_W),
            ("duration", new.duration_s, old.duration_s, TIME_TOL_S),
        ] {
            assert!((a - b).abs() <= tol, "{name}: {what} {a} vs {b}");
        }
        assert_eq!(new.step_m, old.step_m);
        assert_eq!(new.target_reachable, old.target_reachable, "{name}");
    }

    #[test]
    fn the_newton_heuristic_plans_what_the_first_implementation_planned() {
        let check = |name: &str, input: RouteInput<'_>| {
            agrees_with_first(name, &input);
            // The flat variant of the same route, as a route without elevations runs.
            let flat = RouteInput {
                elevation_known: false,
                ..input
            };
            agrees_with_first(name, &flat);
        };
        // Table 2's tracks T1–T4 (18.2, 6.6, 13.7 and 3.3 km, climbs of up to
        // 18 %), two seeds each, with the charge they are ridden with and a
        // target out of reach (the nearest feasible plan).
        for id in [TrackId::T1, TrackId::T2, TrackId::T3, TrackId::T4] {
            for seed in [7, 11] {
                let t = synthetic(id, seed);
                let input = RouteInput {
                    slope_rad: &t.route_slope_rad,
                    step_m: t.route_step_m,
                    duration_s: t.duration_s(),
                    soc_start: 0.75,
                    soc_target: 0.71,
                    elevation_known: true,
                };
                check(&alloc::format!("{id:?}/{seed}"), input);
                check(
                    &alloc::format!("{id:?}/{seed} unreachable"),
                    RouteInput {
                        soc_target: 0.2,
                        ..input
                    },
                );
            }
        }
        // What fleetd plans: a 6 km ride without a route (60 cells of 100 m)
        // and a 5 km route with grades every 50 m (the set-point benchmarks).
        let flat = [0.0; 60];
        check(
            "flat 6 km",
            RouteInput {
                slope_rad: &flat,
                step_m: 100.0,
                duration_s: 1200.0,
                soc_start: 0.6,
                soc_target: 0.61,
                elevation_known: false,
            },
        );
        let hills: Vec<f64> = (0..100).map(|i| 0.04 * (i as f64 / 8.0).sin()).collect();
        check(
            "route 5 km",
            RouteInput {
                slope_rad: &hills,
                step_m: 50.0,
                duration_s: 1200.0,
                soc_start: 0.6,
                soc_target: 0.61,
                elevation_known: true,
            },
        );
        // Long: 200 km without elevations in 10 h (fleetd's longest flat plan),
        // and 100 km of rolling hills (±6 %, 2 000 cells of 50 m) in 5 h.
        let long_flat = [0.0; 2000];
        check(
            "flat 200 km",
            RouteInput {
                slope_rad: &long_flat,
                step_m: 100.0,
                duration_s: 36_000.0,
                soc_start: 0.8,
                soc_target: 0.3,
                elevation_known: false,
            },
        );
        let long_hills: Vec<f64> = (0..2000)
            .map(|i| 0.06 * (i as f64 / 13.0).sin() * (i as f64 / 97.0).cos())
            .collect();
        check(
            "hills 100 km",
            RouteInput {
                slope_rad: &long_hills,
                step_m: 50.0,
                duration_s: 18_000.0,
                soc_start: 0.8,
                soc_target: 0.5,
                elevation_known: true,
            },
        );
        // T̂ out of reach both ways: too short for 3 000 W (P_w* at the top of
        // its bracket, 25 km/h wherever the transients allow), and so long
        // that 0.1 W is too fast (the floor speed everywhere).
        let t = synthetic(TrackId::T2, 7);
        for (name, duration_s) in [("T2 in 60 s", 60.0), ("T2 in 10 days", 864_000.0)] {
            check(
                name,
                RouteInput {
                    slope_rad: &t.route_slope_rad,
                    step_m: t.route_step_m,
                    duration_s,
                    soc_start: 0.75,
                    soc_target: 0.71,
                    elevation_known: true,
                },
            );
        }
    }

    #[test]
    fn plan_takes_the_expected_time_and_ends_on_the_target() {
        let p = SeriesParams::default();
        let t = synthetic(TrackId::T2, 7);
        let input = RouteInput {
            slope_rad: &t.route_slope_rad,
            step_m: t.route_step_m,
            duration_s: t.duration_s(),
            soc_start: 0.75,
            soc_target: 0.71,
            elevation_known: true,
        };
        let plan = plan_route(&p, &input).unwrap();
        assert!(
            (plan.duration_s - t.duration_s()).abs() < 1.0,
            "{}",
            plan.duration_s
        );
        assert!(plan.target_reachable);
        assert!(
            (plan.soc_at(1e9) - 0.71).abs() < 1e-6,
            "{}",
            plan.soc_at(1e9)
        );
        assert!(plan.speed_mps.iter().all(|&v| v <= VMAX_MPS + 1e-9));
        // Known elevation: the reference falls on the climb and rises on the descents,
        // the flat variant is monotone.
        let soc = &plan.soc_ref;
        assert!(soc.windows(2).any(|w| w[1] > w[0] + 1e-7));
        let flat = plan_route(
            &p,
            &RouteInput {
                elevation_known: false,
                ..input
            },
        )
        .unwrap();
        assert!(flat.soc_ref.windows(2).all(|w| w[1] <= w[0] + 1e-12));
        assert!((flat.soc_at(1e9) - 0.71).abs() < 1e-6);
        // On a flat route the constant speed is uniform except for the transients.
        let mid = flat.speed_mps[flat.speed_mps.len() / 2];
        assert!((mid - 6_600.0 / t.duration_s()).abs() < 0.2, "{mid}");
    }

    #[test]
    fn steady_speed_inverts_the_road_load() {
        let p = SeriesParams::default();
        for &(th, w) in &[(0.0, 60.0), (0.08, 200.0), (-0.02, 40.0)] {
            let v = steady_speed(&p, th, w);
            if v < VMAX_MPS {
                let got = p.vehicle().road_load_n(v, th) * v;
                assert!((got - w).abs() < 1e-6, "{th} {w}: {got}");
            }
        }
        assert_eq!(steady_speed(&p, -0.1, 50.0), VMAX_MPS);
    }
}
