//! Cycling tracks for the series bike (series paper, Table 2, Fig. 11) and the
//! motor power along them.
//!
//! The paper's tracks T1–T4 are recorded and not published (DESIGN.md), so
//! [`synthetic`] builds tracks with Table 2's statistics:
//! - the road is a distance-indexed grade profile, piecewise linear between
//!   knots, made of flats and climbs/descents whose plateau lengths are solved
//!   so that each hill has exactly the wanted height, and whose short peaks
//!   give exactly the table's steepest grades;
//! - the rider follows a slope-dependent speed law (slower uphill, faster
//!   downhill, saturated at 25 km/h, a seeded ±8 % slow wobble), with
//!   acceleration limits 0.5 m/s² up and 1 m/s² down, from rest to rest;
//!   its cruise speed is bisected so the duration matches the table;
//! - T4 (flat, urban stop-and-go) comes from the trip generator
//!   [`crate::trip`] (seeded), its speeds reshaped by v ↦ v_max·(v/v_pk)^γ
//!   with γ bisected to give the 3.3 km in 15 min of Section 7.
//!
//! Table 2's rows are not all self-consistent (T3: 42 km at 16 km/h is
//! 157.5 min, not 150; T4: 3.3 km at 11 km/h is 18 min, not 15); we match
//! length and duration and test the average speed with a wider tolerance.
//! All tracks are sampled at 1 s: the slowest dynamics that matter are the
//! heart rate's 22 s and 55 s and the SoC, and every policy holds its
//! command over a step, so 1 s is ample (and keeps π_1's problem small).

use super::params::{SeriesParams, motor_power_w, wheel_power_w};
use crate::math;
use alloc::vec::Vec;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// A track: the speed and slope the bike follows, sampled every `dt_s`.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// Sample period, s.
    pub dt_s: f64,
    /// Speed at each sample, m/s (≥ 0).
    pub speed_mps: Vec<f64>,
    /// Road slope at each sample, rad (positive uphill).
    pub slope_rad: Vec<f64>,
    /// The road as a navigation system gives it: grade every `route_step_m`
    /// metres from the start (what the SoC reference generator may know).
    pub route_slope_rad: Vec<f64>,
    /// Spacing of `route_slope_rad`, m.
    pub route_step_m: f64,
}

/// Table 2's statistics of a track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackStats {
    /// Length, km.
    pub length_km: f64,
    /// Max speed, km/h.
    pub max_speed_kmh: f64,
    /// Average speed (length / duration), km/h.
    pub avg_speed_kmh: f64,
    /// Duration, min.
    pub duration_min: f64,
    /// Steepest uphill grade, %.
    pub max_uphill_pct: f64,
    /// Steepest downhill grade as a positive number, % (Table 2's "min downhill slope").
    pub max_downhill_pct: f64,
    /// Altitude variation max − min, m.
    pub altitude_variation_m: f64,
}

impl Track {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.speed_mps.len()
    }

    /// True when the track has no samples.
    pub fn is_empty(&self) -> bool {
        self.speed_mps.is_empty()
    }

    /// Duration, s.
    pub fn duration_s(&self) -> f64 {
        self.dt_s * self.len() as f64
    }

    /// Distance travelled at the start of each step plus the final one, m
    /// (`len() + 1` values; the speed is linear over each step).
    pub fn distance_m(&self) -> Vec<f64> {
        let mut d = Vec::with_capacity(self.len() + 1);
        let mut s = 0.0;
        d.push(0.0);
        for k in 0..self.len() {
            s += self.step_speed(k) * self.dt_s;
            d.push(s);
        }
        d
    }

    fn step_speed(&self, k: usize) -> f64 {
        let v1 = self.speed_mps.get(k + 1).copied().unwrap_or(0.0);
        0.5 * (self.speed_mps[k] + v1)
    }

    /// Elevation above the start at the start of each step plus the final
    /// one, m (`len() + 1` values): the slope integrated along the distance.
    pub fn elevation_m(&self) -> Vec<f64> {
        let mut z = Vec::with_capacity(self.len() + 1);
        let mut h = 0.0;
        z.push(h);
        for k in 0..self.len() {
            h += self.step_speed(k) * self.dt_s * math::sin(self.slope_rad[k]);
            z.push(h);
        }
        z
    }

    /// The statistics of Table 2.
    pub fn stats(&self) -> TrackStats {
        let d = self.distance_m();
        let length = *d.last().unwrap_or(&0.0);
        let z = self.elevation_m();
        let lo = z.iter().copied().fold(0.0f64, f64::min);
        let hi = z.iter().copied().fold(0.0f64, f64::max);
        // Grades only where the bike moves (a stop on a slope is not a road feature).
        let grade = |k: usize| libm::tan(self.slope_rad[k]) * 100.0;
        let (mut up, mut down) = (0.0f64, 0.0f64);
        for k in 0..self.len() {
            if self.speed_mps[k] > 0.1 {
                up = up.max(grade(k));
                down = down.max(-grade(k));
            }
        }
        let vmax = self.speed_mps.iter().copied().fold(0.0, f64::max);
        TrackStats {
            length_km: length / 1000.0,
            max_speed_kmh: vmax * 3.6,
            avg_speed_kmh: length / self.duration_s() * 3.6,
            duration_min: self.duration_s() / 60.0,
            max_uphill_pct: up,
            max_downhill_pct: down,
            altitude_variation_m: hi - lo,
        }
    }

    /// Wheel power P_w the track asks for, one value per step, W: Eqs. (1)–(2)
    /// with the step's mean speed and its acceleration (so the kinetic energy
    /// balance is exact over each step).
    pub fn wheel_power_w(&self, p: &SeriesParams) -> Vec<f64> {
        (0..self.len())
            .map(|k| {
                let v1 = self.speed_mps.get(k + 1).copied().unwrap_or(0.0);
                let a = (v1 - self.speed_mps[k]) / self.dt_s;
                wheel_power_w(p, self.step_speed(k), a, self.slope_rad[k])
            })
            .collect()
    }

    /// Motor power P_m along the track, one value per step, W: the wheel
    /// power of [`Self::wheel_power_w`] through Eq. (3).
    pub fn motor_power_w(&self, p: &SeriesParams) -> Vec<f64> {
        self.wheel_power_w(p)
            .into_iter()
            .map(|pw| motor_power_w(p, pw))
            .collect()
    }
}

/// Which of the paper's tracks to synthesise.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackId {
    /// T1: 18.2 km, 109 min, +18 % / −14 %, 210 m (descent, long climb, descent, short climb).
    T1,
    /// T2: 6.6 km, 25 min, +15 % / −11 %, 70 m.
    T2,
    /// T3: 42 km, 150 min, five downhill–uphill repetitions and a flat end.
    T3,
    /// T4: 3.3 km, 15 min, flat urban stop-and-go (trip generator).
    T4,
}

/// Table 2's row for `id`.
pub fn table2(id: TrackId) -> TrackStats {
    let row = |l, vm, va, d, up, down, alt| TrackStats {
        length_km: l,
        max_speed_kmh: vm,
        avg_speed_kmh: va,
        duration_min: d,
        max_uphill_pct: up,
        max_downhill_pct: down,
        altitude_variation_m: alt,
    };
    match id {
        TrackId::T1 => row(18.2, 25.0, 10.0, 109.0, 18.0, 14.0, 210.0),
        TrackId::T2 => row(6.6, 25.0, 16.0, 25.0, 15.0, 11.0, 70.0),
        TrackId::T3 => row(42.0, 25.0, 16.0, 150.0, 15.0, 11.0, 70.0),
        TrackId::T4 => row(3.3, 22.0, 11.0, 15.0, 0.0, 0.0, 0.0),
    }
}

/// A grade profile: knots (distance m, grade as a fraction), linear between.
#[derive(Debug, Clone, Default)]
struct Road {
    knots: Vec<(f64, f64)>,
}

impl Road {
    fn end(&self) -> f64 {
        self.knots.last().map_or(0.0, |k| k.0)
    }
    fn to(&mut self, len_m: f64, grade: f64) {
        if self.knots.is_empty() {
            self.knots.push((0.0, 0.0));
        }
        let e = self.end();
        self.knots.push((e + len_m, grade));
    }
    fn flat(&mut self, len_m: f64) {
        self.to(40.0, 0.0);
        self.to(len_m - 40.0, 0.0);
    }
    /// A hill of height `h_m` (negative: a descent) on plateau grade `g` with a
    /// short peak of grade `peak` (same sign). Ramps 150 m, peak ramps 80 m,
    /// 30 m at the peak grade (so a 1 s sample sees it even at 25 km/h).
    fn hill(&mut self, h_m: f64, g: f64, peak: f64) {
        let (r, q, top) = (150.0, 80.0, 30.0);
        let plateau = (h_m - g * r - (g + peak) * q - peak * top) / g;
        assert!(plateau > 0.0, "hill too short for its peak");
        self.to(r, g);
        self.to(0.6 * plateau, g);
        self.to(q, peak);
        self.to(top, peak);
        self.to(q, g);
        self.to(0.4 * plateau, g);
        self.to(r, 0.0);
    }
    fn grade_at(&self, s_m: f64) -> f64 {
        let n = self.knots.len();
        if n < 2 || s_m >= self.knots[n - 1].0 {
            return 0.0;
        }
        let xs: Vec<f64> = self.knots.iter().map(|k| k.0).collect();
        let ys: Vec<f64> = self.knots.iter().map(|k| k.1).collect();
        math::interp(&xs, &ys, s_m)
    }
}

struct SpeedLaw {
    up_gain: f64,
    down_gain: f64,
    min_frac: f64,
    max_mps: f64,
}

fn ride(road: &Road, law: &SpeedLaw, cruise_mps: f64, seed: u64) -> Track {
    let dt = 1.0;
    let len = road.end();
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    // A slow wobble of the rider's pace: three sines, random phases.
    let phases: [f64; 3] = [
        rng.random::<f64>() * core::f64::consts::TAU,
        rng.random::<f64>() * core::f64::consts::TAU,
        rng.random::<f64>() * core::f64::consts::TAU,
    ];
    let wobble = |t: f64| {
        1.0 + 0.08
            * (0.5 * math::sin(t / 97.0 + phases[0])
                + 0.3 * math::sin(t / 41.0 + phases[1])
                + 0.2 * math::sin(t / 233.0 + phases[2]))
    };
    let (mut s, mut v, mut t) = (0.0f64, 0.0f64, 0.0f64);
    let (mut speed, mut slope) = (Vec::new(), Vec::new());
    // Small grid of the lookahead for braking before the end.
    while s < len && t < 86_400.0 {
        let g = road.grade_at(s);
        let f = if g >= 0.0 {
            1.0 - law.up_gain * g
        } else {
            1.0 - law.down_gain * g
        };
        let mut target = cruise_mps * f.max(law.min_frac) * wobble(t);
        target = target.min(law.max_mps);
        // Brake to reach the end at rest (1 m/s²).
        let remaining = len - s;
        target = target.min(math::sqrt(2.0 * 0.9 * remaining.max(0.0)));
        let dv = math::clamp(target - v, -dt, 0.5 * dt);
        speed.push(v);
        slope.push(math::atan(g));
        let v1 = (v + dv).max(0.0);
        s += 0.5 * (v + v1) * dt;
        v = v1;
        t += dt;
        if v < 0.05 && remaining < 1.0 {
            break;
        }
    }
    // Finish at rest.
    while v > 0.0 {
        speed.push(v);
        slope.push(math::atan(road.grade_at(s)));
        let v1 = (v - 1.0 * dt).max(0.0);
        s += 0.5 * (v + v1) * dt;
        v = v1;
    }
    let route_step_m = 10.0;
    let n = (len / route_step_m) as usize + 1;
    let route_slope_rad = (0..n)
        .map(|i| math::atan(road.grade_at(i as f64 * route_step_m)))
        .collect();
    Track {
        dt_s: dt,
        speed_mps: speed,
        slope_rad: slope,
        route_slope_rad,
        route_step_m,
    }
}

fn fit_duration(road: &Road, law: &SpeedLaw, duration_s: f64, seed: u64) -> Track {
    let (mut lo, mut hi) = (0.5f64, 12.0f64);
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if ride(road, law, mid, seed).duration_s() > duration_s {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    ride(road, law, 0.5 * (lo + hi), seed)
}

/// The synthetic track `id`, reproducible for a given `seed`.
pub fn synthetic(id: TrackId, seed: u64) -> Track {
    let vmax = 25.0 / 3.6;
    match id {
        TrackId::T1 => {
            let mut r = Road::default();
            // 0 → −120 m (steepest descent) → +90 m (the long climb, 210 m,
            // steepest 18 %) → −20 m → 0 m (a last climb) → flat.
            r.flat(1000.0);
            r.hill(-120.0, -0.04, -0.14);
            r.flat(1500.0);
            r.hill(210.0, 0.05, 0.18);
            r.flat(700.0);
            r.hill(-110.0, -0.035, -0.09);
            r.flat(1200.0);
            r.hill(20.0, 0.03, 0.05);
            let rest = 18_200.0 - r.end();
            r.flat(rest);
            let law = SpeedLaw {
                up_gain: 4.0,
                down_gain: 14.0,
                min_frac: 0.3,
                max_mps: vmax,
            };
            fit_duration(&r, &law, 109.0 * 60.0, seed)
        }
        TrackId::T2 => {
            let mut r = Road::default();
            r.flat(300.0);
            r.hill(-30.0, -0.025, -0.07);
            r.flat(300.0);
            r.hill(70.0, 0.06, 0.15);
            r.flat(200.0);
            r.hill(-50.0, -0.035, -0.11);
            r.hill(15.0, 0.03, 0.06);
            let rest = 6_600.0 - r.end();
            r.flat(rest);
            let law = SpeedLaw {
                up_gain: 3.0,
                down_gain: 10.0,
                min_frac: 0.35,
                max_mps: vmax,
            };
            fit_duration(&r, &law, 25.0 * 60.0, seed)
        }
        TrackId::T3 => {
            let mut r = Road::default();
            for _ in 0..5 {
                r.flat(400.0);
                r.hill(-70.0, -0.025, -0.11);
                r.flat(600.0);
                r.hill(70.0, 0.03, 0.15);
                r.flat(1500.0);
            }
            let rest = 42_000.0 - r.end();
            r.flat(rest);
            let law = SpeedLaw {
                up_gain: 3.0,
                down_gain: 10.0,
                min_frac: 0.35,
                max_mps: vmax,
            };
            fit_duration(&r, &law, 150.0 * 60.0, seed)
        }
        TrackId::T4 => urban(seed),
    }
}

fn urban(seed: u64) -> Track {
    use crate::rider::RiderType;
    use crate::trip::{GENERATOR_DT_S, TripConfig, TripSampler};
    let cfg = TripConfig::new(RiderType::Fit, 880.0, seed);
    let mut sampler = TripSampler::new(&cfg).expect("valid trip config");
    let per_s = libm::round(1.0 / GENERATOR_DT_S) as usize;
    let mut raw = Vec::new();
    'outer: loop {
        let mut last = 0.0;
        for _ in 0..per_s {
            let smp = sampler.advance(GENERATOR_DT_S);
            last = smp.profile_mps.max(0.0);
            if smp.finished {
                raw.push(last);
                break 'outer;
            }
        }
        raw.push(last);
        if raw.len() > 3600 {
            break;
        }
    }
    raw.push(0.0);
    // Wait at the start (a red light) to fill the 15 minutes of Section 7.
    while raw.len() < 900 {
        raw.insert(0, 0.0);
    }
    let peak = raw.iter().copied().fold(0.0, f64::max).max(1e-6);
    let vmax = 22.0 / 3.6;
    let target_m = 3_300.0;
    let shape = |gamma: f64| -> Vec<f64> {
        raw.iter()
            .map(|&v| vmax * libm::pow(v / peak, gamma))
            .collect()
    };
    let dist = |v: &[f64]| v.iter().sum::<f64>();
    let (mut lo, mut hi) = (0.05f64, 5.0f64);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if dist(&shape(mid)) > target_m {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let speed = shape(0.5 * (lo + hi));
    let n = speed.len();
    Track {
        dt_s: 1.0,
        speed_mps: speed,
        slope_rad: alloc::vec![0.0; n],
        route_slope_rad: alloc::vec![0.0; 331],
        route_step_m: 10.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(id: TrackId, avg_tol: f64) {
        let t = synthetic(id, 7);
        let s = t.stats();
        let r = table2(id);
        std::println!("{id:?}: {s:?}");
        let rel = |a: f64, b: f64| (a - b).abs() / b.max(1e-9);
        assert!(rel(s.length_km, r.length_km) < 0.01, "{id:?} length {s:?}");
        assert!(
            rel(s.duration_min, r.duration_min) < 0.01,
            "{id:?} duration {s:?}"
        );
        assert!(
            rel(s.max_speed_kmh, r.max_speed_kmh) < 0.02,
            "{id:?} vmax {s:?}"
        );
        assert!(
            rel(s.avg_speed_kmh, r.avg_speed_kmh) < avg_tol,
            "{id:?} avg {s:?}"
        );
        assert!(
            (s.max_uphill_pct - r.max_uphill_pct).abs() < 0.3,
            "{id:?} up {s:?}"
        );
        assert!(
            (s.max_downhill_pct - r.max_downhill_pct).abs() < 0.3,
            "{id:?} down {s:?}"
        );
        assert!(
            (s.altitude_variation_m - r.altitude_variation_m).abs() < 3.0,
            "{id:?} alt {s:?}"
        );
    }

    #[test]
    fn t1_matches_table_two() {
        check(TrackId::T1, 0.02);
    }
    #[test]
    fn t2_matches_table_two() {
        check(TrackId::T2, 0.02);
    }
    #[test]
    fn t3_matches_table_two_within_its_own_inconsistency() {
        // 42 km in 150 min is 16.8 km/h: Table 2 says 16.
        check(TrackId::T3, 0.06);
    }
    #[test]
    fn t4_matches_table_two_within_its_own_inconsistency() {
        // 3.3 km in 15 min is 13.2 km/h: Table 2 says 11.
        check(TrackId::T4, 0.21);
        let t = synthetic(TrackId::T4, 7);
        let stops = t
            .speed_mps
            .windows(2)
            .filter(|w| w[0] > 0.3 && w[1] <= 0.3)
            .count();
        assert!(stops >= 2, "stop-and-go: {stops} stops");
    }

    #[test]
    fn t3_has_five_downhill_uphill_repetitions() {
        let t = synthetic(TrackId::T3, 7);
        // Count climbs of the route: entries into grade > 5 %.
        let climbs = t
            .route_slope_rad
            .windows(2)
            .filter(|w| w[0] <= 0.05 && w[1] > 0.05)
            .count();
        assert_eq!(climbs, 5);
    }

    #[test]
    fn tracks_are_reproducible_and_motor_power_is_sane() {
        let p = SeriesParams::default();
        let a = synthetic(TrackId::T2, 3);
        assert_eq!(a, synthetic(TrackId::T2, 3));
        let pm = a.motor_power_w(&p);
        assert_eq!(pm.len(), a.len());
        assert!(pm.iter().all(|x| x.is_finite()));
        // Energy: the motor demand exceeds the climb's potential energy.
        let e_pos: f64 = pm.iter().filter(|&&x| x > 0.0).sum();
        assert!(e_pos > 100.0 * 9.81 * 80.0, "{e_pos}");
    }
}
