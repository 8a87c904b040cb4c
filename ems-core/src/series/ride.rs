//! One ride of the series-hybrid bike advanced step by step: the physics a
//! simulated series bike needs, so that no caller re-implements a formula.
//!
//! The loop, once per step of `1/rate_hz` seconds (the caller owns the EMS):
//! 1. before the step, [`SeriesRide::sensors`] gives what the EMS reads: the
//!    SoC, the traction motor power P_m the speed regulator needs for this
//!    step, the heart rate and the distance;
//! 2. the caller runs its EMS (e.g. [`super::system::SeriesEms::step`]) and
//!    hands the P_g it asks of the cyclist to [`SeriesRide::step`];
//! 3. the step applies the cyclist, the battery, the motor and the vehicle.
//!
//! # The model
//!
//! - **Speed** (series paper, Section 2: on the test bench "the speed
//!   profile is tracked by a speed regulator, [...] that directly controls
//!   the torque of the traction motor"): the bike goes, over each step, from
//!   its speed v₀ to the rider's reference speed v₁ of the trip
//!   ([`TripSampler`], the speed the rider asks for with the bike's controls).
//!   There is no chain, so the rider's legs do not set the speed; the
//!   regulator does, and follows the reference exactly while the power is
//!   there. The reference is the trip's filtered profile
//!   ([`TripSample::profile_mps`]) without the trip's speed noise: that
//!   noise models a cyclist's own unsteady tracking through the pedals
//!   (CS paper), which a motor speed regulator does not have; followed
//!   exactly at 10 Hz it would have the motor accelerate and regenerate
//!   several times a second, spending in the motor's losses energy no ride
//!   of the paper spends.
//! - **Wheel power**, Eqs. (1)–(2) ([`wheel_power_w`]) at the step's mean
//!   speed v̄ = (v₀ + v₁)/2 with a = (v₁ − v₀)/dt: then P_w·dt is exactly
//!   the kinetic-energy change plus the road-load work over the step's
//!   distance v̄·dt, so the energy books close at any step length.
//! - **Motor power**, Eq. (3) ([`motor_power_w`], η_m constant, the wheel
//!   power limited to ±`motor_power_max_w`), and the admissible split of
//!   the power link P_m = P_b + P_g ([`admissible_split`]). Braking the
//!   motor cannot take (its limit, or a battery that cannot absorb it) goes
//!   to the friction brake F_b of Eq. (1): the speed still follows.
//! - **Cyclist**: delivers P_g = min(P_g asked, η_g·P_c,max), never below
//!   P_g's lower bound. P_c,max (the most mechanical power the rider gives)
//!   is not in the paper; the default is the rider type's peak power
//!   [`RiderParams::max_power_w`] (250/400/600 W for sedentary/fit/athletic),
//!   the one per-type bound ems-core documents. π_s asks for power that rises
//!   with the heart-rate cost, so on urban rides it asks far below that peak;
//!   the cap only matters when the battery is at its bounds and the EMS asks
//!   for everything. A lower, sustained value can be set in the config.
//! - **Battery**: makes up what the cyclist does not give, P_b = P_m − P_g,
//!   within its bounds of the moment (Table 1's P_b..P̄_b, tightened at the
//!   SoC bounds); traction beyond that is not served, and the bike is
//!   slower for that step (its speed then follows from the served power,
//!   found by bisection). SoC by Eq. (4) with the circuit current
//!   ([`battery_current_a`]), explicit Euler (SoC moves by < 10⁻⁵ per step).
//! - **Heart rate**: Eqs. (7)–(8) by the exact ZOH of [`HeartModel`], fed
//!   with the delivered P_g.
//!
//! The ride ends when the trip is over (final braking included) and the
//! bike stands still, or after twice the trip's duration plus an hour (a
//! guard, as [`crate::ride::RideSim`] has).
//!
//! The step allocates nothing and never panics: a non-finite P_g request is
//! taken as 0 W (the battery serves the ride) and flagged.

use super::heart::HeartModel;
use super::params::{
    SeriesParams, admissible_split, battery_current_a, motor_power_w, wheel_power_w,
};
use super::setpoint::SeriesSetpoint;
use super::system::SeriesRideSensors;
use crate::error::{ParamError, check_range};
use crate::math;
use crate::rider::{RiderParams, RiderType};
use crate::trip::{TripConfig, TripSample, TripSampler};
use serde::{Deserialize, Serialize};

/// Default simulation rate of a series ride, Hz (the bike agent's control rate).
pub const DEFAULT_SERIES_RATE_HZ: f64 = 10.0;

/// Extra time allowed after the trip's end for the bike to come to rest, s.
const SETTLE_LIMIT_S: f64 = 120.0;

/// Bisection iterations for the speed of a power-limited step (2⁻⁴⁰ of the
/// bracket: far below any speed that matters).
const SPEED_BISECTION_STEPS: u32 = 40;

/// Everything that defines one simulated series ride.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesRideConfig {
    /// The trip (rider type, duration, seed, style).
    pub trip: TripConfig,
    /// The bike (Table 1).
    pub params: SeriesParams,
    /// P_c,max, the most mechanical power the cyclist gives, W (module doc).
    pub rider_power_max_w: f64,
    /// SoC at unlock, fraction.
    pub soc_start: f64,
    /// Simulation rate, Hz.
    pub rate_hz: f64,
}

impl SeriesRideConfig {
    /// The defaults for a rider type, duration and seed: Table 1's bike at
    /// its SoC_0, the rider type's peak power as P_c,max, 10 Hz. The trip's
    /// coast-downs are shaped by this bike's own vehicle model.
    pub fn new(rider: RiderType, duration_s: f64, seed: u64) -> Self {
        let params = SeriesParams::default();
        let mut trip = TripConfig::new(rider, duration_s, seed);
        trip.vehicle = params.vehicle().params;
        Self {
            trip,
            params,
            rider_power_max_w: RiderParams::for_type(rider).max_power_w,
            soc_start: params.soc_init,
            rate_hz: DEFAULT_SERIES_RATE_HZ,
        }
    }

    /// Validate every part; errors name the field.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.trip.validate()?;
        self.params.validate()?;
        check_range(
            "series_ride.rider_power_max_w",
            self.rider_power_max_w,
            0.0,
            3000.0,
        )?;
        check_range("series_ride.soc_start", self.soc_start, 0.0, 1.0)?;
        check_range("series_ride.rate_hz", self.rate_hz, 1.0, 10_000.0)
    }
}

/// What one step did, for observers and tests. Powers are means over the
/// step, W.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SeriesRideStep {
    /// Time since unlock at the end of the step, s.
    pub t_s: f64,
    /// Step length, s.
    pub dt_s: f64,
    /// Speed at the start and end of the step, m/s.
    pub speed_start_mps: f64,
    /// See `speed_start_mps`.
    pub speed_end_mps: f64,
    /// Road slope of the step, rad.
    pub slope_rad: f64,
    /// Distance of the step, m.
    pub distance_m: f64,
    /// Wheel power the reference asked for (Eqs. (1)–(2)).
    pub wheel_demand_w: f64,
    /// Wheel power the motor gave (negative: it regenerated).
    pub wheel_motor_w: f64,
    /// Braking power of the friction brake, ≥ 0.
    pub friction_w: f64,
    /// Electrical motor power served (Eq. (3)).
    pub motor_w: f64,
    /// P_g the EMS asked for, capped at what the power link takes.
    pub gen_request_w: f64,
    /// P_g the cyclist delivered.
    pub gen_w: f64,
    /// P_b, battery terminal power (positive in discharge).
    pub battery_w: f64,
    /// i_b, A (positive in discharge).
    pub current_a: f64,
    /// SoC after the step.
    pub soc: f64,
    /// HR after the step, bpm.
    pub hr_bpm: f64,
    /// Traction the motor could not give (the bike fell behind the reference).
    pub shortfall: bool,
    /// The cyclist gave less than asked.
    pub rider_limited: bool,
    /// The P_g request was not finite (taken as 0 W).
    pub bad_request: bool,
}

/// Totals of one series ride.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SeriesRideSummary {
    /// Simulated time ridden, final braking included, s.
    pub duration_s: f64,
    /// Distance, m.
    pub distance_m: f64,
    /// SoC at unlock.
    pub soc_start: f64,
    /// SoC at lock.
    pub soc_end: f64,
    /// Lowest SoC of the ride at any step, both ends included.
    pub soc_min: f64,
    /// Net energy stored in the battery, −∫v_oc·i_b dt, J (negative: the
    /// ride drew charge). It is the SoC change in energy (Eq. (4):
    /// v_oc·Q_b·ΔSoC for a constant v_oc), the protocol's `charged_wh`.
    pub charged_j: f64,
    /// Energy the battery gave the traction motor, ∫max(P_b, 0) dt, J (the
    /// protocol's `assist_wh`).
    pub assist_j: f64,
    /// ∫P_b dt at the terminals, J (negative: the battery was charged).
    pub battery_energy_j: f64,
    /// Joule losses in R_b, ∫R_b·i_b² dt, J.
    pub battery_loss_j: f64,
    /// Electrical energy the cyclist generated, ∫P_g dt, J.
    pub gen_energy_j: f64,
    /// Electrical energy the EMS asked of the cyclist and did not get, J.
    pub gen_shortfall_j: f64,
    /// ∫P_m dt of the served motor power, J.
    pub motor_energy_j: f64,
    /// Motor losses ∫(P_m − P_w,motor) dt, J (≥ 0, Eq. (3)).
    pub motor_loss_j: f64,
    /// Mechanical energy the motor gave the wheel, ∫P_w,motor dt, J
    /// (regeneration counts negative).
    pub wheel_motor_energy_j: f64,
    /// Energy dissipated in the friction brake, J (≥ 0).
    pub friction_brake_energy_j: f64,
    /// Highest heart rate of the ride, bpm.
    pub hr_peak_bpm: f64,
    /// Integration steps.
    pub steps: u64,
    /// Steps in which traction could not be served.
    pub shortfall_steps: u64,
    /// Steps in which the cyclist gave less than asked.
    pub rider_limited_steps: u64,
    /// Steps whose P_g request was not finite.
    pub bad_request_steps: u64,
}

impl SeriesRideSummary {
    /// The protocol's `energy.charged_wh`, Wh.
    pub fn charged_wh(&self) -> f64 {
        self.charged_j / 3600.0
    }

    /// The protocol's `energy.assist_wh`, Wh.
    pub fn assist_wh(&self) -> f64 {
        self.assist_j / 3600.0
    }
}

/// A series ride advanced one step at a time by a caller who owns the EMS.
#[derive(Debug, Clone)]
pub struct SeriesRide {
    cfg: SeriesRideConfig,
    dt_s: f64,
    trip: TripSampler,
    heart: HeartModel,
    /// The reference at the start of the coming step (its slope is the step's).
    sample: TripSample,
    /// The reference at its end (its speed is the step's target).
    next: TripSample,
    speed_mps: f64,
    soc: f64,
    /// Heart-rate state (x₂, x₃) of Eqs. (7)–(8).
    hr_x: [f64; 2],
    /// Wheel and motor power the coming step needs, W.
    wheel_demand_w: f64,
    motor_demand_w: f64,
    sum: SeriesRideSummary,
    settle_s: f64,
    max_steps: u64,
    finished: bool,
}

impl SeriesRide {
    /// A ride at rest at its start (validated configuration).
    pub fn new(cfg: &SeriesRideConfig) -> Result<Self, ParamError> {
        cfg.validate()?;
        let dt_s = 1.0 / cfg.rate_hz;
        let mut trip = TripSampler::new(&cfg.trip)?;
        let sample = TripSample {
            primitive: Some(trip.segment().primitive),
            ..TripSample::default()
        };
        let next = trip.advance(dt_s);
        let heart = HeartModel::new(&cfg.params, dt_s);
        let mut ride = Self {
            cfg: *cfg,
            dt_s,
            trip,
            heart,
            sample,
            next,
            speed_mps: 0.0,
            soc: cfg.soc_start,
            hr_x: [0.0, 0.0],
            wheel_demand_w: 0.0,
            motor_demand_w: 0.0,
            sum: SeriesRideSummary {
                soc_start: cfg.soc_start,
                soc_end: cfg.soc_start,
                soc_min: cfg.soc_start,
                hr_peak_bpm: cfg.params.hr_base_bpm,
                ..SeriesRideSummary::default()
            },
            settle_s: 0.0,
            max_steps: ((cfg.trip.duration_s * 2.0 + 3600.0) * cfg.rate_hz) as u64,
            finished: false,
        };
        ride.update_demand();
        Ok(ride)
    }

    /// The configuration.
    pub fn config(&self) -> &SeriesRideConfig {
        &self.cfg
    }

    /// The step length, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Time since unlock, s.
    pub fn t_s(&self) -> f64 {
        self.sum.steps as f64 * self.dt_s
    }

    /// SoC now, fraction.
    pub fn soc(&self) -> f64 {
        self.soc
    }

    /// Speed now, m/s.
    pub fn speed_mps(&self) -> f64 {
        self.speed_mps
    }

    /// Heart rate now, bpm.
    pub fn hr_bpm(&self) -> f64 {
        self.heart.hr_bpm(self.hr_x)
    }

    /// Whether the ride is over (trip done and the bike at rest).
    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// What the EMS reads before the coming step: SoC, the motor power the
    /// speed regulator needs for it (Eq. (3) of the Eqs. (1)–(2) wheel power),
    /// the heart rate and the distance since unlock.
    pub fn sensors(&self) -> SeriesRideSensors {
        SeriesRideSensors {
            soc: self.soc,
            motor_power_w: self.motor_demand_w,
            hr_bpm: self.hr_bpm(),
            distance_m: self.sum.distance_m,
        }
    }

    /// The wheel power of a step from `self.speed_mps` to `v1` (module doc).
    fn wheel_power_to(&self, v1: f64) -> f64 {
        let v0 = self.speed_mps;
        let accel = (v1 - v0) / self.dt_s;
        wheel_power_w(
            &self.cfg.params,
            0.5 * (v0 + v1),
            accel,
            self.sample.slope_rad,
        )
    }

    /// The demand of the coming step, from the current reference pair.
    fn update_demand(&mut self) {
        let target = self.next.profile_mps;
        let target = if target.is_finite() {
            target.max(0.0)
        } else {
            0.0
        };
        self.wheel_demand_w = self.wheel_power_to(target);
        self.motor_demand_w = motor_power_w(&self.cfg.params, self.wheel_demand_w);
    }

    /// Advance one step with the P_g the EMS asks of the cyclist, W;
    /// `None` once finished.
    pub fn step(&mut self, gen_request_w: f64) -> Option<SeriesRideStep> {
        if self.finished {
            return None;
        }
        let p = self.cfg.params;
        let dt = self.dt_s;
        let v0 = self.speed_mps;
        let target = self.next.profile_mps;
        let target = if target.is_finite() {
            target.max(0.0)
        } else {
            0.0
        };
        let bad_request = !gen_request_w.is_finite();
        let request = if bad_request { 0.0 } else { gen_request_w };

        // The power link: what the battery may take or give now.
        let split = admissible_split(&p, self.soc, self.motor_demand_w);
        // The request is capped at what the link takes (the generator cannot
        // feed more), then the cyclist gives it, up to what they can
        // (η_g·P_c,max). It is not raised to the box's lower bound: a rider
        // asked for less than the motor needs beyond the battery's limit
        // gives what was asked, and the motor is short.
        let asked_w = math::clamp(request, p.gen_power_min_w, split.gen_hi_w);
        let rider_max_w = (p.generator_efficiency * self.cfg.rider_power_max_w)
            .min(p.gen_power_max_w)
            .max(p.gen_power_min_w);
        let gen_w = asked_w.min(rider_max_w);
        let rider_limited = asked_w > gen_w;
        // The battery makes up the rest within its bounds; traction beyond
        // them is not served (gen_w ≤ gen_hi keeps the lower bound).
        let motor_w = split.motor_w.min(gen_w + split.battery_hi_w);
        let battery_w = motor_w - gen_w;

        // The wheel power the motor gives for that electrical power (Eq. (3)
        // inverted), and where the speed goes.
        let wheel_motor_w = if motor_w >= 0.0 {
            motor_w * p.motor_efficiency
        } else {
            motor_w / p.motor_efficiency
        };
        let (v1, wheel_motor_w, friction_w, shortfall) = if self.wheel_demand_w >= 0.0 {
            if wheel_motor_w >= self.wheel_demand_w - 1e-9 {
                // Served (to rounding): the bike follows the reference.
                (target, self.wheel_demand_w, 0.0, false)
            } else {
                // Traction short: the speed the served power reaches.
                (
                    self.speed_for_power(target, wheel_motor_w),
                    wheel_motor_w,
                    0.0,
                    true,
                )
            }
        } else if wheel_motor_w >= 0.0 {
            // Braking into a battery that takes no charge (at SoC_max): the
            // motor idles and the friction brake takes it all.
            (target, 0.0, -self.wheel_demand_w, false)
        } else {
            // Braking: the motor regenerates what it may, the friction brake
            // takes the rest (F_b of Eq. (1)); the speed follows.
            let regen_w = wheel_motor_w.max(self.wheel_demand_w);
            (target, regen_w, regen_w - self.wheel_demand_w, false)
        };
        // When the motor regenerates less than it could, the electrical power
        // follows the wheel power it actually takes.
        let (motor_w, battery_w) = if wheel_motor_w < 0.0 {
            let m = wheel_motor_w * p.motor_efficiency;
            (m, m - gen_w)
        } else {
            (motor_w, battery_w)
        };

        // Battery, Eq. (4) with the circuit current.
        let v_oc = p.ocv_v(self.soc);
        let current_a = battery_current_a(&p, self.soc, battery_w).current_a;
        self.soc = math::clamp(self.soc - dt * current_a / p.capacity_c(), 0.0, 1.0);
        // Heart rate, Eqs. (7)–(8).
        self.hr_x = self.heart.step(self.hr_x, gen_w);
        let hr = self.heart.hr_bpm(self.hr_x);

        let distance_m = 0.5 * (v0 + v1) * dt;
        self.speed_mps = v1;
        let s = &mut self.sum;
        s.steps += 1;
        s.distance_m += distance_m;
        s.charged_j -= v_oc * current_a * dt;
        s.assist_j += battery_w.max(0.0) * dt;
        s.battery_energy_j += battery_w * dt;
        s.battery_loss_j += p.resistance_ohm * current_a * current_a * dt;
        s.gen_energy_j += gen_w * dt;
        s.gen_shortfall_j += (asked_w - gen_w) * dt;
        s.motor_energy_j += motor_w * dt;
        s.motor_loss_j += (motor_w - wheel_motor_w) * dt;
        s.wheel_motor_energy_j += wheel_motor_w * dt;
        s.friction_brake_energy_j += friction_w * dt;
        s.hr_peak_bpm = s.hr_peak_bpm.max(hr);
        s.soc_min = s.soc_min.min(self.soc);
        s.soc_end = self.soc;
        s.shortfall_steps += u64::from(shortfall);
        s.rider_limited_steps += u64::from(rider_limited);
        s.bad_request_steps += u64::from(bad_request);
        let step = SeriesRideStep {
            t_s: s.steps as f64 * dt,
            dt_s: dt,
            speed_start_mps: v0,
            speed_end_mps: v1,
            slope_rad: self.sample.slope_rad,
            distance_m,
            wheel_demand_w: self.wheel_demand_w,
            wheel_motor_w,
            friction_w,
            motor_w,
            gen_request_w: asked_w,
            gen_w,
            battery_w,
            current_a,
            soc: self.soc,
            hr_bpm: hr,
            shortfall,
            rider_limited,
            bad_request,
        };

        // The next step's references.
        self.sample = self.next;
        if self.sample.finished {
            self.settle_s += dt;
            if v1 <= 0.0 || self.settle_s > SETTLE_LIMIT_S {
                self.finished = true;
            }
        }
        if s.steps >= self.max_steps {
            self.finished = true;
        }
        self.next = self.trip.advance(dt);
        self.update_demand();
        Some(step)
    }

    /// The end speed in [0, `target`] whose step needs exactly `wheel_w` of
    /// wheel power (bisection: the step's power rises with its end speed
    /// wherever it matters, and the bracket's ends are checked).
    fn speed_for_power(&self, target: f64, wheel_w: f64) -> f64 {
        if self.wheel_power_to(0.0) >= wheel_w {
            return 0.0;
        }
        let (mut lo, mut hi) = (0.0, target);
        for _ in 0..SPEED_BISECTION_STEPS {
            let mid = 0.5 * (lo + hi);
            if self.wheel_power_to(mid) > wheel_w {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        lo
    }

    /// The totals so far (final once [`Self::is_finished`]).
    pub fn summary(&self) -> SeriesRideSummary {
        let mut s = self.sum;
        s.duration_s = self.t_s();
        s
    }
}

/// The expected duration of a set-point as a trip length, s: the set-point's
/// T̂ when it is a real ride (over a minute), else 20 minutes (the fleet's
/// mean ride). Shared by the simulated bikes so the trip is drawn alike.
pub fn trip_duration_s(setpoint: &SeriesSetpoint) -> f64 {
    if setpoint.expected_duration_s.is_finite() && setpoint.expected_duration_s > 60.0 {
        setpoint.expected_duration_s
    } else {
        1200.0
    }
}

/// Longest Euler step of [`parked_soc`], s: the circuit current changes by
/// far less than 10⁻³ of itself while an idle load moves SoC over an hour.
const PARKED_STEP_MAX_S: f64 = 3600.0;

/// The SoC after `dt_s` seconds parked with a constant load of `load_w`
/// (the idle electronics), fraction: Eq. (4) with the circuit current of
/// that power ([`battery_current_a`]), explicit Euler in steps of at most
/// an hour (at most 100 000 steps). A non-finite or non-positive `dt_s`, or a non-finite load, leaves
/// the SoC as it is; the result stays in 0..=1.
pub fn parked_soc(p: &SeriesParams, soc: f64, load_w: f64, dt_s: f64) -> f64 {
    if !(dt_s.is_finite() && dt_s > 0.0 && load_w.is_finite() && soc.is_finite()) {
        return soc;
    }
    // Equal steps of at most an hour; at most 100 000 of them (11 years),
    // after which a parked bike is long empty whatever the step.
    let n = libm::ceil(dt_s / PARKED_STEP_MAX_S).clamp(1.0, 100_000.0);
    let h = dt_s / n;
    let mut soc = soc;
    for _ in 0..n as u32 {
        let i = battery_current_a(p, soc, load_w).current_a;
        soc = math::clamp(soc - h * i / p.capacity_c(), 0.0, 1.0);
    }
    soc
}
