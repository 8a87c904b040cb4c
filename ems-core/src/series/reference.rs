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

struct Profile {
    speed: Vec<f64>,
    time: Vec<f64>,
    motor: Vec<f64>,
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
