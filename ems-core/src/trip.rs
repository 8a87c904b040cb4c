//! The stochastic trip generator (CS paper, Section III-C).
//!
//! A trip is a chain of the paper's 9 primitive manoeuvres, drawn from a
//! Markov chain whose transitions are filtered for feasibility (no braking
//! from a standstill, no start while moving, a stop only at zero speed, a
//! sprint only below the rider's top cruise speed, ...). Each primitive
//! samples its final speed (uniform in its range) and derives its duration
//! from its acceleration, or samples its duration directly when it has no
//! acceleration. When the requested duration is reached, a final soft
//! braking brings the bike to a stop. Slopes are given only to
//! constant-speed segments (urban riders rarely change speed on a slope):
//! mostly flat, some gentle grades and a few overpasses up to 5°.
//!
//! Shapes (the paper gives none numerically, so these are our choices):
//! - starts: a raised-cosine acceleration `a(t) = a_pk·(1 + cos(πt/T))/2`,
//!   which starts at its peak and returns to zero at T = 4 s (the paper's
//!   "peak returning to zero with a settling time of 4 seconds"), so
//!   `v_end = a_pk·T/2`;
//! - coasting: the deceleration of the bike's own resistive forces on flat;
//! - sprints and brakings: constant accelerations per rider type.
//!
//! White noise and the 0.8 Hz low-pass (step 4 of the paper) are defined in
//! continuous time: the piecewise profile passes through a first-order
//! low-pass with a cut-off of 0.8 Hz, and the noise is an Ornstein–Uhlenbeck
//! process with the same time constant (white noise through the same
//! filter), integrated exactly. The generator always runs on its own fixed
//! 100 Hz grid, whatever rate the simulation samples it at, so the same seed
//! gives the same trip at 10 Hz and at 100 Hz, and whatever the bike's
//! controller is.
//!
//! Per rider type ([`TripStyle::for_type`]): athletic riders accelerate and
//! brake harder and cruise faster than fit riders, who do so more than
//! sedentary riders.

use crate::error::{ParamError, check_range};
use crate::math::{clamp, deg_to_rad, exp, kmh_to_mps, sincos, sqrt};
use crate::params::VehicleParams;
use crate::rider::RiderType;
use crate::vehicle::Vehicle;
use core::f64::consts::PI;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

/// Fixed internal step of the generator, s (100 Hz).
pub const GENERATOR_DT_S: f64 = 0.01;
/// Cut-off of the low-pass filter, Hz (CS paper III-C, step 4).
pub const FILTER_CUTOFF_HZ: f64 = 0.8;
/// Duration of the start manoeuvres' acceleration pulse, s.
pub const START_DURATION_S: f64 = 4.0;

/// The 9 primitive manoeuvres of the CS paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Primitive {
    /// Strong start from standstill.
    HardStart,
    /// Gentle start from standstill.
    SoftStart,
    /// Constant speed, possibly on a slope.
    ConstantSpeed,
    /// Coasting: the bike slows under its own resistance.
    CoastDown,
    /// Standing still (traffic light, crossing).
    Stop,
    /// Strong braking.
    HardBraking,
    /// Gentle braking.
    SoftBraking,
    /// Strong acceleration while moving.
    HardSprint,
    /// Gentle acceleration while moving.
    SoftSprint,
}

impl Primitive {
    /// All primitives, in the order used by the transition table.
    pub const ALL: [Primitive; 9] = [
        Primitive::HardStart,
        Primitive::SoftStart,
        Primitive::ConstantSpeed,
        Primitive::CoastDown,
        Primitive::Stop,
        Primitive::HardBraking,
        Primitive::SoftBraking,
        Primitive::HardSprint,
        Primitive::SoftSprint,
    ];

    /// snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            Primitive::HardStart => "hard_start",
            Primitive::SoftStart => "soft_start",
            Primitive::ConstantSpeed => "constant_speed",
            Primitive::CoastDown => "coast_down",
            Primitive::Stop => "stop",
            Primitive::HardBraking => "hard_braking",
            Primitive::SoftBraking => "soft_braking",
            Primitive::HardSprint => "hard_sprint",
            Primitive::SoftSprint => "soft_sprint",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// How a rider type rides: speed ranges, accelerations and durations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TripStyle {
    /// Final speed range of a soft start, m/s.
    pub soft_start_mps: (f64, f64),
    /// Final speed range of a hard start, m/s.
    pub hard_start_mps: (f64, f64),
    /// Cruise speed range (final speeds of sprints), m/s.
    pub cruise_mps: (f64, f64),
    /// Acceleration of a soft sprint, m/s².
    pub soft_sprint_mps2: f64,
    /// Acceleration of a hard sprint, m/s².
    pub hard_sprint_mps2: f64,
    /// Deceleration of a soft braking, m/s² (positive number).
    pub soft_brake_mps2: f64,
    /// Deceleration of a hard braking, m/s² (positive number).
    pub hard_brake_mps2: f64,
    /// Duration range of a constant-speed segment, s.
    pub constant_s: (f64, f64),
    /// Duration range of a stop, s.
    pub stop_s: (f64, f64),
    /// Duration range of a coast-down, s.
    pub coast_s: (f64, f64),
}

impl TripStyle {
    /// Documented defaults per rider type (ours; tuned to urban shared-bike
    /// riding: 12–18 km/h cruising for sedentary riders, 15–22 km/h fit,
    /// 18–27 km/h athletic).
    pub fn for_type(t: RiderType) -> Self {
        let kmh = |a: f64, b: f64| (kmh_to_mps(a), kmh_to_mps(b));
        let common = |soft_start, hard_start, cruise, ss, hs, sb, hb| TripStyle {
            soft_start_mps: soft_start,
            hard_start_mps: hard_start,
            cruise_mps: cruise,
            soft_sprint_mps2: ss,
            hard_sprint_mps2: hs,
            soft_brake_mps2: sb,
            hard_brake_mps2: hb,
            constant_s: (15.0, 60.0),
            stop_s: (5.0, 30.0),
            coast_s: (3.0, 8.0),
        };
        match t {
            RiderType::Sedentary => common(
                kmh(6.0, 9.0),
                kmh(8.0, 11.0),
                kmh(12.0, 18.0),
                0.35,
                0.6,
                0.8,
                1.8,
            ),
            RiderType::Fit => common(
                kmh(7.0, 10.0),
                kmh(9.0, 12.0),
                kmh(15.0, 22.0),
                0.5,
                0.9,
                1.0,
                2.2,
            ),
            RiderType::Athletic => common(
                kmh(8.0, 11.0),
                kmh(10.0, 13.0),
                kmh(18.0, 27.0),
                0.7,
                1.2,
                1.2,
                2.6,
            ),
        }
    }
}

/// Fastest speed a style may ask for, m/s (54 km/h: twice the assistance cut-off,
/// beyond any urban cyclist).
pub const STYLE_MAX_SPEED_MPS: f64 = 15.0;
/// Accelerations and decelerations a style may use, m/s².
pub const STYLE_ACCEL_RANGE_MPS2: (f64, f64) = (0.05, 10.0);
/// Durations a style's segments may last, s (at least ten generator ticks).
pub const STYLE_DURATION_RANGE_S: (f64, f64) = (0.1, 3600.0);

impl TripStyle {
    /// Reject a style the generator cannot draw from.
    ///
    /// Why: every range is drawn with `rand`'s uniform law, which panics on a
    /// non-finite bound, and that draw happens in [`TripSampler::advance`], a
    /// per-step path, long after construction (a cruise range of `(4, ∞)` was
    /// accepted and panicked at the first sprint). A zero or negative braking
    /// deceleration gave a final braking of infinite duration, so the trip never
    /// ended; a zero sprint acceleration, segments of zero length. Each range must
    /// be finite, ordered and physical ([`STYLE_MAX_SPEED_MPS`],
    /// [`STYLE_ACCEL_RANGE_MPS2`], [`STYLE_DURATION_RANGE_S`]).
    pub fn validate(&self) -> Result<(), ParamError> {
        let range = |field: &'static str, r: (f64, f64), min: f64, max: f64| {
            check_range(field, r.0, min, max)?;
            check_range(field, r.1, min, max)?;
            if r.0 > r.1 {
                return Err(ParamError::Inconsistent {
                    field,
                    reason: "range must be ordered (low, high)",
                });
            }
            Ok(())
        };
        let (a_lo, a_hi) = STYLE_ACCEL_RANGE_MPS2;
        let (d_lo, d_hi) = STYLE_DURATION_RANGE_S;
        range(
            "trip.style.soft_start_mps",
            self.soft_start_mps,
            0.1,
            STYLE_MAX_SPEED_MPS,
        )?;
        range(
            "trip.style.hard_start_mps",
            self.hard_start_mps,
            0.1,
            STYLE_MAX_SPEED_MPS,
        )?;
        range(
            "trip.style.cruise_mps",
            self.cruise_mps,
            0.1,
            STYLE_MAX_SPEED_MPS,
        )?;
        check_range(
            "trip.style.soft_sprint_mps2",
            self.soft_sprint_mps2,
            a_lo,
            a_hi,
        )?;
        check_range(
            "trip.style.hard_sprint_mps2",
            self.hard_sprint_mps2,
            a_lo,
            a_hi,
        )?;
        check_range(
            "trip.style.soft_brake_mps2",
            self.soft_brake_mps2,
            a_lo,
            a_hi,
        )?;
        check_range(
            "trip.style.hard_brake_mps2",
            self.hard_brake_mps2,
            a_lo,
            a_hi,
        )?;
        range("trip.style.constant_s", self.constant_s, d_lo, d_hi)?;
        range("trip.style.stop_s", self.stop_s, d_lo, d_hi)?;
        range("trip.style.coast_s", self.coast_s, d_lo, d_hi)
    }
}

/// Configuration of one trip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TripConfig {
    /// Rider type (sets the style).
    pub rider: RiderType,
    /// Requested duration before the final braking, s.
    pub duration_s: f64,
    /// Seed: the same seed gives the same trip.
    pub seed: u64,
    /// Riding style.
    pub style: TripStyle,
    /// Stationary standard deviation of the speed noise, m/s.
    pub noise_std_mps: f64,
    /// Vehicle whose resistance shapes the coast-downs.
    pub vehicle: VehicleParams,
}

impl TripConfig {
    /// A trip for `rider` with the default style, noise 0.1 m/s and the fleet bike.
    ///
    /// The noise is small on purpose: a rider chases every wiggle of the
    /// reference, and 0.2 m/s already costs 15 % more pedal energy in braking
    /// and re-accelerating, which no urban trip log shows.
    pub fn new(rider: RiderType, duration_s: f64, seed: u64) -> Self {
        Self {
            rider,
            duration_s,
            seed,
            style: TripStyle::for_type(rider),
            noise_std_mps: 0.1,
            vehicle: VehicleParams::default(),
        }
    }

    /// Reject non-physical values (the style too: [`TripStyle::validate`]).
    pub fn validate(&self) -> Result<(), ParamError> {
        check_range("trip.duration_s", self.duration_s, 1.0, 86_400.0)?;
        check_range("trip.noise_std_mps", self.noise_std_mps, 0.0, 3.0)?;
        self.style.validate()?;
        self.vehicle.validate()
    }
}

/// One manoeuvre of a trip, before filtering and noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    /// Which primitive.
    pub primitive: Primitive,
    /// Start time in the trip, s.
    pub start_s: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// Speed at the start, m/s.
    pub speed_start_mps: f64,
    /// Speed at the end, m/s.
    pub speed_end_mps: f64,
    /// Constant acceleration (sprints, brakings) or peak acceleration (starts), m/s².
    pub accel_mps2: f64,
    /// Road slope, rad (non-zero only on constant-speed segments).
    pub slope_rad: f64,
    /// The final braking that ends the trip.
    pub is_final: bool,
}

/// Whether a transition `from → to` at `speed_mps` (the speed `from` ended at)
/// is feasible for `style`. The Markov chain only draws feasible ones.
pub fn is_feasible(from: Primitive, to: Primitive, speed_mps: f64, style: &TripStyle) -> bool {
    use Primitive::*;
    let moving = speed_mps > 0.0;
    match to {
        Stop => !moving && from != Stop,
        HardStart | SoftStart => from == Stop && !moving,
        // Nobody cruises for a minute at walking pace: constant speed starts
        // at three quarters of the rider's lowest cruise speed.
        ConstantSpeed => moving && speed_mps >= 0.75 * style.cruise_mps.0,
        CoastDown => moving && speed_mps > 2.5,
        HardBraking | SoftBraking => moving,
        HardSprint | SoftSprint => moving && speed_mps < style.cruise_mps.1 - kmh_to_mps(1.0),
    }
}

/// Transition weights of the Markov chain from `from` (row), before the
/// feasibility filter. Rows are indexed as [`Primitive::ALL`].
fn transition_weights(from: Primitive) -> [f64; 9] {
    use Primitive::*;
    let mut w = [0.0; 9];
    let mut set = |p: Primitive, x: f64| w[p.index()] = x;
    match from {
        Stop => {
            set(SoftStart, 0.65);
            set(HardStart, 0.35);
        }
        HardStart | SoftStart => {
            set(ConstantSpeed, 0.30);
            set(SoftSprint, 0.45);
            set(HardSprint, 0.25);
        }
        ConstantSpeed => {
            set(ConstantSpeed, 0.10);
            set(SoftSprint, 0.15);
            set(HardSprint, 0.05);
            set(CoastDown, 0.25);
            set(SoftBraking, 0.35);
            set(HardBraking, 0.10);
        }
        HardSprint | SoftSprint => {
            set(ConstantSpeed, 0.75);
            set(CoastDown, 0.15);
            set(SoftBraking, 0.10);
        }
        CoastDown => {
            set(ConstantSpeed, 0.35);
            set(SoftSprint, 0.20);
            set(HardSprint, 0.05);
            set(SoftBraking, 0.30);
            set(HardBraking, 0.10);
        }
        HardBraking | SoftBraking => {
            set(Stop, 1.0);
            set(ConstantSpeed, 0.40);
            set(SoftSprint, 0.35);
            set(HardSprint, 0.10);
            set(CoastDown, 0.15);
        }
    }
    w
}

/// Draws the chain of segments (no allocation: one segment at a time).
#[derive(Debug, Clone)]
pub struct SegmentChain {
    rng: Pcg64Mcg,
    style: TripStyle,
    vehicle: Vehicle,
    duration_s: f64,
    last: Segment,
    finished: bool,
}

impl SegmentChain {
    /// A chain for `cfg`; the first segment is a stop of a few seconds.
    pub fn new(cfg: &TripConfig) -> Self {
        let mut rng = Pcg64Mcg::seed_from_u64(cfg.seed);
        let first = Segment {
            primitive: Primitive::Stop,
            start_s: 0.0,
            duration_s: rng.random_range(1.0..3.0),
            speed_start_mps: 0.0,
            speed_end_mps: 0.0,
            accel_mps2: 0.0,
            slope_rad: 0.0,
            is_final: false,
        };
        Self {
            rng,
            style: cfg.style,
            vehicle: Vehicle {
                params: cfg.vehicle,
            },
            duration_s: cfg.duration_s,
            last: first,
            finished: false,
        }
    }

    /// The segment drawn last.
    pub fn current(&self) -> &Segment {
        &self.last
    }

    /// Whether the chain has ended (after its final braking).
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// Draw the next segment; `None` after the final braking.
    pub fn next_segment(&mut self) -> Option<Segment> {
        if self.finished {
            return None;
        }
        let prev = self.last;
        let t0 = prev.start_s + prev.duration_s;
        let v0 = prev.speed_end_mps;
        if prev.is_final {
            self.finished = true;
            return None;
        }
        if t0 >= self.duration_s {
            if v0 <= 0.0 {
                self.finished = true;
                return None;
            }
            let a = self.style.soft_brake_mps2;
            let seg = Segment {
                primitive: Primitive::SoftBraking,
                start_s: t0,
                duration_s: v0 / a,
                speed_start_mps: v0,
                speed_end_mps: 0.0,
                accel_mps2: -a,
                slope_rad: 0.0,
                is_final: true,
            };
            self.last = seg;
            return Some(seg);
        }
        let next = self.draw_primitive(prev.primitive, v0);
        let seg = self.build(next, t0, v0);
        self.last = seg;
        Some(seg)
    }

    fn draw_primitive(&mut self, from: Primitive, v0: f64) -> Primitive {
        let mut w = transition_weights(from);
        for (k, p) in Primitive::ALL.iter().enumerate() {
            if !is_feasible(from, *p, v0, &self.style) {
                w[k] = 0.0;
            }
        }
        let total: f64 = w.iter().sum();
        if total <= 0.0 {
            // Cannot happen with the table above (every state has a feasible
            // successor); brake as the safe fallback.
            return if v0 > 0.0 {
                Primitive::SoftBraking
            } else {
                Primitive::SoftStart
            };
        }
        let mut x = self.rng.random_range(0.0..total);
        for (k, p) in Primitive::ALL.iter().enumerate() {
            if x < w[k] {
                return *p;
            }
            x -= w[k];
        }
        Primitive::ALL[8]
    }

    fn uniform(&mut self, range: (f64, f64)) -> f64 {
        if range.1 > range.0 {
            self.rng.random_range(range.0..range.1)
        } else {
            range.0
        }
    }

    fn build(&mut self, p: Primitive, t0: f64, v0: f64) -> Segment {
        use Primitive::*;
        let s = self.style;
        let mut seg = Segment {
            primitive: p,
            start_s: t0,
            duration_s: 0.0,
            speed_start_mps: v0,
            speed_end_mps: v0,
            accel_mps2: 0.0,
            slope_rad: 0.0,
            is_final: false,
        };
        match p {
            HardStart | SoftStart => {
                let range = if p == HardStart {
                    s.hard_start_mps
                } else {
                    s.soft_start_mps
                };
                let v1 = self.uniform(range);
                seg.duration_s = START_DURATION_S;
                seg.speed_end_mps = v1;
                seg.accel_mps2 = 2.0 * v1 / START_DURATION_S;
            }
            ConstantSpeed => {
                seg.duration_s = self.uniform(s.constant_s);
                seg.slope_rad = self.draw_slope();
            }
            Stop => {
                seg.duration_s = self.uniform(s.stop_s);
            }
            CoastDown => {
                let d = self.uniform(s.coast_s);
                let (v1, t) = coast(&self.vehicle, v0, d);
                seg.duration_s = t;
                seg.speed_end_mps = v1;
            }
            HardSprint | SoftSprint => {
                let a = if p == HardSprint {
                    s.hard_sprint_mps2
                } else {
                    s.soft_sprint_mps2
                };
                let lo = (v0 + kmh_to_mps(1.0)).max(s.cruise_mps.0);
                let v1 = self.uniform((lo, s.cruise_mps.1));
                seg.accel_mps2 = a;
                seg.speed_end_mps = v1;
                seg.duration_s = (v1 - v0) / a;
            }
            HardBraking | SoftBraking => {
                let (a, p_stop) = if p == HardBraking {
                    (s.hard_brake_mps2, 0.8)
                } else {
                    (s.soft_brake_mps2, 0.6)
                };
                let v1 = if self.rng.random_bool(p_stop) {
                    0.0
                } else {
                    self.uniform((0.5 * v0, 0.85 * v0))
                };
                seg.accel_mps2 = -a;
                seg.speed_end_mps = v1;
                seg.duration_s = (v0 - v1) / a;
            }
        }
        seg
    }

    /// Urban slopes: 70 % flat, 22 % gentle (0.5–2.5°), 8 % overpass ramps
    /// (2.5–5°), up or down with equal probability.
    fn draw_slope(&mut self) -> f64 {
        let x: f64 = self.rng.random_range(0.0..1.0);
        let deg = if x < 0.70 {
            0.0
        } else if x < 0.92 {
            self.uniform((0.5, 2.5))
        } else {
            self.uniform((2.5, 5.0))
        };
        let sign = if self.rng.random_bool(0.5) { 1.0 } else { -1.0 };
        sign * deg_to_rad(deg)
    }
}

/// Integrate a coast-down on flat from `v0` for at most `duration_s` on the
/// generator's grid; stops early below 1 m/s. Returns (end speed, duration).
fn coast(vehicle: &Vehicle, v0: f64, duration_s: f64) -> (f64, f64) {
    let mut v = v0;
    let mut t = 0.0;
    while t + 0.5 * GENERATOR_DT_S < duration_s && v > 1.0 {
        v -= vehicle.resistive_force_n(v, 0.0) / vehicle.params.mass_kg * GENERATOR_DT_S;
        t += GENERATOR_DT_S;
    }
    (v.max(0.0), t)
}

/// First-order low-pass filter with exact discretisation:
/// `y ← y + (1 − e^{−dt/τ})·(x − y)`, τ = 1/(2π f_c).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowPass {
    /// Time constant τ, s.
    pub tau_s: f64,
    /// Output.
    pub y: f64,
    dt_s: f64,
    gain: f64,
}

impl LowPass {
    /// A filter with cut-off `cutoff_hz`, starting at `y0`.
    pub fn new(cutoff_hz: f64, y0: f64) -> Self {
        Self {
            tau_s: 1.0 / (2.0 * PI * cutoff_hz),
            y: y0,
            dt_s: 0.0,
            gain: 0.0,
        }
    }
    /// Advance by `dt_s` with input `x` held over the step.
    pub fn step(&mut self, x: f64, dt_s: f64) -> f64 {
        if dt_s != self.dt_s {
            // The gain depends on dt only; callers use a fixed step.
            self.dt_s = dt_s;
            self.gain = 1.0 - exp(-dt_s / self.tau_s);
        }
        self.y = crate::math::approach(self.y, x, self.gain);
        self.y
    }

    /// `n` steps of `dt_s` with the same input `x`, in one: the exact
    /// y ← x + (y − x)·(1 − gain)ⁿ instead of `n` roundings (equal to the
    /// iterated [`LowPass::step`] to a few ulps).
    pub fn step_n(&mut self, x: f64, dt_s: f64, n: u64) -> f64 {
        if n == 1 {
            return self.step(x, dt_s);
        }
        self.step(x, dt_s); // sets the gain; one of the n steps
        let keep = 1.0 - self.gain;
        let mut k = 1.0;
        for _ in 1..n {
            k *= keep;
        }
        // The same snap as `approach`: never decay into subnormal numbers.
        let next = x + k * (self.y - x);
        self.y = if crate::math::abs(next - x) < 1e-30 {
            x
        } else {
            next
        };
        self.y
    }
}

/// One sample of the trip: what the rider aims at.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TripSample {
    /// Trip time, s.
    pub t_s: f64,
    /// Speed reference (filtered profile + noise), m/s (≥ 0).
    pub speed_ref_mps: f64,
    /// Acceleration of the filtered profile (feed-forward), m/s².
    pub accel_ref_mps2: f64,
    /// The filtered profile without noise, m/s (its increments over a step
    /// are the exact feed-forward for a zero-order-hold controller).
    pub profile_mps: f64,
    /// Road slope (filtered), rad.
    pub slope_rad: f64,
    /// Index of the current primitive in [`Primitive::ALL`].
    pub primitive: Option<Primitive>,
    /// The trip is over (final braking done and the reference at rest).
    pub finished: bool,
}

/// Samples a trip in time, on a fixed 100 Hz internal grid. No allocation.
#[derive(Debug, Clone)]
pub struct TripSampler {
    chain: SegmentChain,
    noise_rng: Pcg64Mcg,
    seg: Segment,
    chain_done: bool,
    ticks: u64,
    t_s: f64,
    coast_speed_mps: f64,
    profile: LowPass,
    slope: LowPass,
    noise_mps: f64,
    noise_std_mps: f64,
    noise_decay: f64,
    /// √(1 − decay²), the innovation's share of the deviation (fixed step).
    noise_innovation: f64,
    spare_normal: Option<f64>,
    /// Coefficients of the exact block draw for the last block length.
    block: NoiseBlock,
    /// The raw profile of the last tick (for the acceleration feed-forward).
    raw_mps: f64,
    last: TripSample,
}

impl TripSampler {
    /// A sampler for `cfg` (validated).
    pub fn new(cfg: &TripConfig) -> Result<Self, ParamError> {
        cfg.validate()?;
        let chain = SegmentChain::new(cfg);
        let seg = *chain.current();
        let noise_decay = exp(-GENERATOR_DT_S * 2.0 * PI * FILTER_CUTOFF_HZ);
        Ok(Self {
            chain,
            // A separate stream for the noise, so the manoeuvres do not
            // depend on how many noise samples were drawn.
            noise_rng: Pcg64Mcg::seed_from_u64(cfg.seed ^ 0x9E37_79B9_7F4A_7C15),
            seg,
            chain_done: false,
            ticks: 0,
            t_s: 0.0,
            coast_speed_mps: 0.0,
            profile: LowPass::new(FILTER_CUTOFF_HZ, 0.0),
            slope: LowPass::new(FILTER_CUTOFF_HZ, 0.0),
            noise_mps: 0.0,
            noise_std_mps: cfg.noise_std_mps,
            noise_decay,
            noise_innovation: sqrt(1.0 - noise_decay * noise_decay),
            spare_normal: None,
            block: NoiseBlock::default(),
            raw_mps: 0.0,
            last: TripSample::default(),
        })
    }

    /// The current segment.
    pub fn segment(&self) -> &Segment {
        &self.seg
    }

    /// Advance the trip by `dt_s` and return the sample at the new time.
    pub fn advance(&mut self, dt_s: f64) -> TripSample {
        self.t_s += if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        let target = (self.t_s / GENERATOR_DT_S + 1e-6) as u64;
        let n = target.saturating_sub(self.ticks);
        if n == 0 {
            return self.last;
        }
        let mut left = n;
        while left > 0 {
            let run = self.constant_run(left);
            if run >= 2 {
                self.tick_constant(run);
                left -= run;
            } else {
                self.tick();
                left -= 1;
            }
        }
        // Only the last tick's sample is seen: built once per call.
        if n == 1 {
            self.noise_tick();
            self.last = self.sample();
        } else {
            // The noise seen by a caller stepping slower than the generator is
            // its mean over the caller's step (an anti-aliasing hold), so a
            // 10 Hz simulation feels the same noise power as a 100 Hz one.
            // The mean and the end value are drawn jointly and exactly.
            let mean = self.noise_block(n);
            self.last = self.sample();
            if !self.last.finished {
                let gate = clamp(self.last.profile_mps, 0.0, 1.0);
                self.last.speed_ref_mps = (self.last.profile_mps + gate * mean).max(0.0);
            }
        }
        self.last
    }

    /// One 100 Hz step of the Ornstein–Uhlenbeck noise, exact:
    /// n ← e^{−dt/τ} n + σ√(1−e^{−2dt/τ}) ξ.
    fn noise_tick(&mut self) {
        let xi = match self.spare_normal.take() {
            Some(x) => x,
            None => {
                let (a, b) = standard_normal_pair(&mut self.noise_rng);
                self.spare_normal = Some(b);
                a
            }
        };
        self.noise_mps =
            self.noise_decay * self.noise_mps + self.noise_std_mps * self.noise_innovation * xi;
    }

    /// Advance the noise by `n` ≥ 2 ticks in one draw; returns its mean over
    /// the `n` ticks and leaves the end value in `noise_mps`.
    ///
    /// Why: drawing the `n` innovations one by one cost a logarithm and a
    /// sine per tick, a third of a 10 Hz ride's instructions. The end value
    /// and the mean of an AR(1) process over a block are linear in the same
    /// Gaussian innovations, so they are jointly Gaussian given the start;
    /// [`NoiseBlock`] holds their conditional means and the Cholesky factor of
    /// their covariance, and one Box–Muller pair draws both. The distribution
    /// of everything the caller sees is unchanged (tested against the tick by
    /// tick draw); only the random stream differs.
    fn noise_block(&mut self, n: u64) -> f64 {
        if self.block.n != n {
            self.block = NoiseBlock::new(
                n,
                self.noise_decay,
                self.noise_std_mps * self.noise_innovation,
            );
        }
        let b = &self.block;
        let (z1, z2) = standard_normal_pair(&mut self.noise_rng);
        let n0 = self.noise_mps;
        self.noise_mps = b.end_gain * n0 + b.l11 * z1;
        b.mean_gain * n0 + b.l21 * z1 + b.l22 * z2
    }

    /// The piecewise profile (before filter and noise) at trip time `t`.
    fn raw_profile(&mut self, t: f64) -> (f64, f64) {
        use Primitive::*;
        let s = &self.seg;
        let tau = (t - s.start_s).max(0.0);
        match s.primitive {
            HardStart | SoftStart => {
                let tt = tau.min(START_DURATION_S);
                let w = PI / START_DURATION_S;
                let v = s.accel_mps2 * 0.5 * (tt + libm::sin(w * tt) / w);
                (v, s.slope_rad)
            }
            ConstantSpeed => (s.speed_start_mps, s.slope_rad),
            Stop => (0.0, 0.0),
            CoastDown => (self.coast_speed_mps, 0.0),
            HardSprint | SoftSprint | HardBraking | SoftBraking => {
                let v = s.speed_start_mps + s.accel_mps2 * tau;
                let (lo, hi) = if s.accel_mps2 >= 0.0 {
                    (s.speed_start_mps, s.speed_end_mps)
                } else {
                    (s.speed_end_mps, s.speed_start_mps)
                };
                (clamp(v, lo, hi), 0.0)
            }
        }
    }

    /// How many of the next `left` ticks (at most) see the same raw input:
    /// the trip is over, or they all fall inside the current constant-speed
    /// or stop segment. 0 or 1: tick one by one.
    ///
    /// Why: a 10 Hz caller made ten 100 Hz ticks per step, each with a segment
    /// check, a profile evaluation and two filter steps, a third of a fleet
    /// ride's instructions; most of a trip is cruising or standing, where the
    /// ten ticks are one exact filter update ([`LowPass::step_n`]).
    fn constant_run(&self, left: u64) -> u64 {
        if self.chain_done {
            return left;
        }
        if !matches!(
            self.seg.primitive,
            Primitive::ConstantSpeed | Primitive::Stop
        ) {
            return 0;
        }
        // The ticks `tick` would keep in this segment: t ≤ end + 1e-9.
        let end = self.seg.start_s + self.seg.duration_s + 1e-9;
        let inside = |k: u64| (self.ticks + k) as f64 * GENERATOR_DT_S <= end;
        let mut run = left;
        while run > 0 && !inside(run) {
            run -= 1;
        }
        run
    }

    /// `run` ticks of constant raw input at once (see [`Self::constant_run`]).
    fn tick_constant(&mut self, run: u64) {
        self.ticks += run;
        let (x, slope_raw) = if self.chain_done {
            (0.0, 0.0)
        } else {
            self.raw_profile(self.ticks as f64 * GENERATOR_DT_S)
        };
        self.raw_mps = x;
        self.profile.step_n(x, GENERATOR_DT_S, run);
        self.slope.step_n(slope_raw, GENERATOR_DT_S, run);
    }

    fn tick(&mut self) {
        self.ticks += 1;
        let t = self.ticks as f64 * GENERATOR_DT_S;
        // Move to the segment that contains t.
        while !self.chain_done && t > self.seg.start_s + self.seg.duration_s + 1e-9 {
            match self.chain.next_segment() {
                Some(next) => {
                    self.seg = next;
                    self.coast_speed_mps = next.speed_start_mps;
                }
                None => self.chain_done = true,
            }
        }
        if self.seg.primitive == Primitive::CoastDown && !self.chain_done {
            let v = self.coast_speed_mps;
            let decel =
                self.chain.vehicle.resistive_force_n(v, 0.0) / self.chain.vehicle.params.mass_kg;
            self.coast_speed_mps = (v - decel * GENERATOR_DT_S).max(self.seg.speed_end_mps);
        }
        let (x, slope_raw) = if self.chain_done {
            (0.0, 0.0)
        } else {
            self.raw_profile(t)
        };
        self.raw_mps = x;
        self.profile.step(x, GENERATOR_DT_S);
        self.slope.step(slope_raw, GENERATOR_DT_S);
    }

    /// The sample at the current tick.
    fn sample(&self) -> TripSample {
        let (x, y) = (self.raw_mps, self.profile.y);
        let accel = (x - y) / self.profile.tau_s;
        // Noise only while moving: a rider at a red light is still.
        let gate = clamp(y / 1.0, 0.0, 1.0);
        let v_ref = (y + gate * self.noise_mps).max(0.0);
        let finished = self.chain_done && y < 0.01;
        TripSample {
            t_s: self.ticks as f64 * GENERATOR_DT_S,
            speed_ref_mps: if finished { 0.0 } else { v_ref },
            accel_ref_mps2: accel,
            profile_mps: if finished { 0.0 } else { y },
            slope_rad: self.slope.y,
            primitive: if self.chain_done {
                None
            } else {
                Some(self.seg.primitive)
            },
            finished,
        }
    }
}

/// The exact joint law of an AR(1) block: for x_k = a·x_{k−1} + c·ξ_k,
/// k = 1..n, the end value x_n and the mean m = (1/n)·Σ x_k given x_0 are
///
/// x_n = aⁿ·x_0 + c·Σ_j a^{n−j} ξ_j,  m = g·x_0 + (c/n)·Σ_j S_{n−j} ξ_j,
///
/// with S_i = Σ_{l=0..i} a^l and g = (1/n)·Σ_{k=1..n} a^k; the covariance is
/// factored as [[l11, 0], [l21, l22]].
#[derive(Debug, Clone, Copy, Default)]
struct NoiseBlock {
    /// Block length the coefficients are for (0: none yet).
    n: u64,
    end_gain: f64,
    mean_gain: f64,
    l11: f64,
    l21: f64,
    l22: f64,
}

impl NoiseBlock {
    fn new(n: u64, a: f64, c: f64) -> Self {
        let nf = n as f64;
        let (mut var_end, mut var_mean, mut cov) = (0.0, 0.0, 0.0);
        let (mut w, mut s) = (1.0, 1.0); // a^{n−j} and S_{n−j} at j = n
        let mut mean_gain = 0.0;
        let mut ak = 1.0;
        for _ in 0..n {
            let v = s / nf;
            var_end += w * w;
            var_mean += v * v;
            cov += w * v;
            w *= a;
            s = 1.0 + a * s;
            ak *= a;
            mean_gain += ak;
        }
        let (var_end, var_mean, cov) = (c * c * var_end, c * c * var_mean, c * c * cov);
        let l11 = sqrt(var_end);
        let l21 = if l11 > 0.0 { cov / l11 } else { 0.0 };
        Self {
            n,
            end_gain: ak,
            mean_gain: mean_gain / nf,
            l11,
            l21,
            l22: sqrt((var_mean - l21 * l21).max(0.0)),
        }
    }
}

/// A pair of independent standard normal deviates (Box–Muller).
fn standard_normal_pair<R: Rng>(rng: &mut R) -> (f64, f64) {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    let radius = sqrt(-2.0 * libm::log(u1));
    // One argument reduction for both (libm's sincos gives sin's and cos's bits).
    let (sin_a, cos_a) = sincos(2.0 * PI * u2);
    (radius * cos_a, radius * sin_a)
}

/// All segments of a trip (for plots, statistics and tests), after
/// [`TripConfig::validate`]: the list grows until the trip's duration is
/// covered, so an unchecked duration of 10³⁰⁰ s (or an infinite one) grew it
/// without end, and a bad style panicked inside the draws.
#[cfg(feature = "alloc")]
pub fn generate_segments(cfg: &TripConfig) -> Result<alloc::vec::Vec<Segment>, ParamError> {
    cfg.validate()?;
    let mut chain = SegmentChain::new(cfg);
    let mut out = alloc::vec![*chain.current()];
    while let Some(s) = chain.next_segment() {
        out.push(s);
    }
    Ok(out)
}

#[cfg(all(test, feature = "std"))]
mod tests {
    use super::*;

    /// Empirical (var end, var mean, cov) of `n`-tick blocks of the tick by
    /// tick AR(1) recursion, started from its stationary law.
    fn ar1_block_moments(n: usize, a: f64, c: f64, blocks: usize) -> (f64, f64, f64) {
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let sd = c / sqrt(1.0 - a * a);
        let (mut se, mut sm, mut sc) = (0.0, 0.0, 0.0);
        let b = NoiseBlock::new(n as u64, a, c);
        for _ in 0..blocks {
            // Remove the start's share so the moments are the conditional ones.
            let x0 = sd * standard_normal_pair(&mut rng).0;
            let mut x = x0;
            let mut sum = 0.0;
            for _ in 0..n {
                x = a * x + c * standard_normal_pair(&mut rng).0;
                sum += x;
            }
            let e = x - b.end_gain * x0;
            let m = sum / n as f64 - b.mean_gain * x0;
            se += e * e;
            sm += m * m;
            sc += e * m;
        }
        let k = blocks as f64;
        (se / k, sm / k, sc / k)
    }

    #[test]
    fn block_noise_has_the_law_of_the_tick_by_tick_noise() {
        for (n, a) in [(10usize, 0.95), (10, 0.5), (3, 0.99), (25, 0.8)] {
            let c = 0.3;
            let b = NoiseBlock::new(n as u64, a, c);
            let (ve, vm, cv) = ar1_block_moments(n, a, c, 100_000);
            let close = |x: f64, y: f64| (x - y).abs() <= 0.03 * y.abs().max(1e-12);
            assert!(
                close(b.l11 * b.l11, ve),
                "n {n} a {a}: var end {} vs {ve}",
                b.l11 * b.l11
            );
            let vm_b = b.l21 * b.l21 + b.l22 * b.l22;
            assert!(close(vm_b, vm), "n {n} a {a}: var mean {vm_b} vs {vm}");
            assert!(
                close(b.l11 * b.l21, cv),
                "n {n} a {a}: cov {} vs {cv}",
                b.l11 * b.l21
            );
            assert!((b.end_gain - libm::pow(a, n as f64)).abs() < 1e-12);
        }
        // White noise (a = 0) in closed form: var end c², var mean c²/n, cov c²/n.
        let b = NoiseBlock::new(4, 0.0, 2.0);
        assert!((b.l11 - 2.0).abs() < 1e-12 && (b.l11 * b.l21 - 1.0).abs() < 1e-12);
        assert!((b.l21 * b.l21 + b.l22 * b.l22 - 1.0).abs() < 1e-12);
        assert_eq!((b.end_gain, b.mean_gain), (0.0, 0.0));
    }

    #[test]
    fn a_slow_caller_sees_the_noise_a_fast_caller_averages() {
        // The deviation of the speed reference from the profile is the noise.
        // A 100 Hz caller's mean of it over ten ticks must have the law of
        // what a 10 Hz caller sees (the block draw), and both callers' noise
        // keeps its stationary deviation.
        let cfg = TripConfig::new(RiderType::Fit, 4.0 * 3600.0, 11);
        let mut fast = TripSampler::new(&cfg).unwrap();
        let mut slow = TripSampler::new(&cfg).unwrap();
        let (mut var_block_fast, mut var_slow, mut k) = (0.0, 0.0, 0.0);
        let (mut end_fast, mut end_slow) = (0.0, 0.0);
        let mut block = (0.0, true);
        for step in 0..1_000_000 {
            let f = fast.advance(GENERATOR_DT_S);
            block.0 += f.speed_ref_mps - f.profile_mps;
            block.1 &= !f.finished && f.profile_mps > 1.0;
            if step % 10 == 9 {
                let s = slow.advance(10.0 * GENERATOR_DT_S);
                if block.1 && !s.finished && s.profile_mps > 1.0 {
                    let d = s.speed_ref_mps - s.profile_mps;
                    var_block_fast += (block.0 / 10.0) * (block.0 / 10.0);
                    var_slow += d * d;
                    end_fast += fast.noise_mps * fast.noise_mps;
                    end_slow += slow.noise_mps * slow.noise_mps;
                    k += 1.0;
                }
                block = (0.0, true);
            }
        }
        assert!(k > 50_000.0, "{k} moving blocks");
        let var = cfg.noise_std_mps * cfg.noise_std_mps;
        let (vf, vs) = (var_block_fast / k, var_slow / k);
        assert!(
            (vs / vf - 1.0).abs() < 0.05,
            "10 Hz sees {vs}, 100 Hz mean {vf}"
        );
        assert!(vs < 0.9 * var, "the block mean is smoother than the noise");
        for (name, e) in [("100 Hz", end_fast / k), ("10 Hz", end_slow / k)] {
            assert!(
                (e / var - 1.0).abs() < 0.05,
                "{name} noise variance {e} vs {var}"
            );
        }
    }

    #[test]
    fn ten_thousand_manoeuvres_contain_no_infeasible_transition() {
        for rider in RiderType::ALL {
            let mut cfg = TripConfig::new(rider, 1e9, 42);
            cfg.duration_s = 1e9;
            let mut chain = SegmentChain::new(&cfg);
            let mut prev = *chain.current();
            let mut seen = [0usize; 9];
            for _ in 0..10_000 {
                let next = chain.next_segment().unwrap();
                assert!(
                    is_feasible(
                        prev.primitive,
                        next.primitive,
                        prev.speed_end_mps,
                        &cfg.style
                    ),
                    "{prev:?} -> {next:?}"
                );
                assert_eq!(next.speed_start_mps, prev.speed_end_mps);
                assert!(next.duration_s > 0.0 && next.duration_s.is_finite());
                assert!((next.start_s - (prev.start_s + prev.duration_s)).abs() < 1e-6);
                if next.slope_rad != 0.0 {
                    assert_eq!(next.primitive, Primitive::ConstantSpeed);
                    assert!(next.slope_rad.abs() <= deg_to_rad(5.0) + 1e-12);
                }
                seen[next.primitive.index()] += 1;
                prev = next;
            }
            assert!(
                seen.iter().all(|&n| n > 0),
                "every primitive occurs: {seen:?}"
            );
        }
    }

    #[test]
    fn trip_length_equals_the_requested_duration_within_one_manoeuvre() {
        for seed in 0..20 {
            let cfg = TripConfig::new(RiderType::Fit, 1200.0, seed);
            let segs = generate_segments(&cfg).unwrap();
            let last = segs.last().unwrap();
            let end = last.start_s + last.duration_s;
            let longest = segs.iter().map(|s| s.duration_s).fold(0.0, f64::max);
            assert!(end >= 1200.0 - 1e-9, "{end}");
            // The final braking starts after the last regular manoeuvre, which
            // started before 1200 s: the overshoot is at most two manoeuvres
            // (that one and the final braking).
            let before_final = &segs[segs.len() - 2];
            assert!(before_final.start_s < 1200.0);
            assert!(end - 1200.0 <= 2.0 * longest);
            assert_eq!(last.speed_end_mps, 0.0);
        }
    }

    /// The 0.8 Hz low-pass halves the power (−3 dB) of a 0.8 Hz sine and
    /// passes slow signals.
    #[test]
    fn low_pass_has_its_cutoff_at_0_8_hz() {
        let amplitude = |f_hz: f64| {
            let mut lp = LowPass::new(FILTER_CUTOFF_HZ, 0.0);
            let dt = 1e-4;
            let mut peak: f64 = 0.0;
            let n = (20.0 / dt) as usize;
            for k in 0..n {
                let t = k as f64 * dt;
                let y = lp.step(libm::sin(2.0 * PI * f_hz * t), dt);
                if t > 10.0 {
                    peak = peak.max(y.abs());
                }
            }
            peak
        };
        let a = amplitude(0.8);
        assert!((a - core::f64::consts::FRAC_1_SQRT_2).abs() < 0.01, "{a}");
        assert!(amplitude(0.05) > 0.99);
        assert!(amplitude(8.0) < 0.11);
    }

    #[test]
    fn n_filter_steps_in_one_equal_n_steps() {
        for (y0, x, n) in [
            (3.0, 5.5, 10u64),
            (0.2, 0.0, 7),
            (-1.0, 2.0, 1),
            (4.0, 4.0, 30),
        ] {
            let (mut one, mut many) = (
                LowPass::new(FILTER_CUTOFF_HZ, y0),
                LowPass::new(FILTER_CUTOFF_HZ, y0),
            );
            for _ in 0..n {
                many.step(x, GENERATOR_DT_S);
            }
            one.step_n(x, GENERATOR_DT_S, n);
            assert!(
                (one.y - many.y).abs() < 1e-13,
                "{y0} {x} {n}: {} vs {}",
                one.y,
                many.y
            );
        }
        // Decaying to zero snaps instead of walking into subnormals.
        let mut f = LowPass::new(FILTER_CUTOFF_HZ, 2e-30);
        f.step_n(0.0, GENERATOR_DT_S, 20);
        assert_eq!(f.y, 0.0);
    }

    #[test]
    fn same_seed_same_trip_whatever_the_sampling_rate() {
        let cfg = TripConfig::new(RiderType::Athletic, 300.0, 7);
        let mut fast = TripSampler::new(&cfg).unwrap();
        let mut slow = TripSampler::new(&cfg).unwrap();
        for k in 0..3000 {
            let f = fast.advance(0.01);
            if k % 10 == 9 {
                let s = slow.advance(0.1);
                // Same manoeuvres, profile and slope; the noise the slow
                // caller sees is the mean over its step, drawn in one block
                // (same law, its own draw: see the block-noise tests).
                // Equal up to rounding: the slow caller's constant stretches
                // are one exact filter update, not ten.
                assert_eq!((f.t_s, f.primitive), (s.t_s, s.primitive));
                assert!((f.profile_mps - s.profile_mps).abs() < 1e-9, "{f:?} {s:?}");
                assert!((f.slope_rad - s.slope_rad).abs() < 1e-12, "{f:?} {s:?}");
                let bound = 6.0 * cfg.noise_std_mps;
                assert!((f.speed_ref_mps - f.profile_mps).abs() < bound, "{f:?}");
                assert!((s.speed_ref_mps - s.profile_mps).abs() < bound, "{s:?}");
            }
        }
    }

    #[test]
    fn athletic_riders_accelerate_harder_and_ride_faster_than_sedentary() {
        let stats = |rider| {
            let (mut acc, mut n_acc, mut v, mut t) = (0.0, 0.0, 0.0, 0.0);
            for seed in 0..30 {
                for s in generate_segments(&TripConfig::new(rider, 1200.0, seed)).unwrap() {
                    match s.primitive {
                        Primitive::HardSprint
                        | Primitive::SoftSprint
                        | Primitive::HardStart
                        | Primitive::SoftStart => {
                            acc += s.accel_mps2;
                            n_acc += 1.0;
                        }
                        Primitive::ConstantSpeed => {
                            v += s.speed_start_mps * s.duration_s;
                            t += s.duration_s;
                        }
                        _ => {}
                    }
                }
            }
            (acc / n_acc, v / t)
        };
        let (a_sed, v_sed) = stats(RiderType::Sedentary);
        let (a_fit, v_fit) = stats(RiderType::Fit);
        let (a_ath, v_ath) = stats(RiderType::Athletic);
        assert!(a_ath > a_fit && a_fit > a_sed, "{a_sed} {a_fit} {a_ath}");
        assert!(v_ath > v_fit && v_fit > v_sed, "{v_sed} {v_fit} {v_ath}");
    }

    #[test]
    fn noise_is_white_through_the_filter_with_the_set_deviation() {
        // At constant speed the reference fluctuates with the OU deviation.
        let mut lp_noise = 0.0;
        let mut rng = Pcg64Mcg::seed_from_u64(1);
        let decay = exp(-GENERATOR_DT_S / LowPass::new(FILTER_CUTOFF_HZ, 0.0).tau_s);
        let mut s = crate::rider::RunningStats::default();
        for _ in 0..200_000 {
            lp_noise = decay * lp_noise
                + 0.2 * sqrt(1.0 - decay * decay) * standard_normal_pair(&mut rng).0;
            s.push(lp_noise);
        }
        assert!(
            (s.variance().sqrt() - 0.2).abs() < 0.01,
            "{}",
            s.variance().sqrt()
        );
    }
}
