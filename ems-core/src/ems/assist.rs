//! Manoeuvre assistance, the innermost EMS layer (CS paper, Section IV-A).
//!
//! What lives here:
//! - [`SensorConditioner`]: turns raw, possibly corrupted [`Sensors`] into
//!   plausible values and flags each fault (NaN, spikes, SoC jumps, dropped samples);
//! - [`Classifier`]: the manoeuvre state machine over {cruise, braking, start,
//!   downhill, uphill} (plus `Coast`, the motor-off state when none applies),
//!   with the paper's rules and the hysteresis / minimum dwell DESIGN.md asks for;
//! - [`NominalCurves`]: the nominal current curves (start along an
//!   iso-efficiency curve, braking, downhill regeneration map, cruise
//!   regeneration with cut-off) and the uphill compensation of Eq. (6);
//! - [`Assist`]: classifier + curves scaled by u = [u1, u2, u3, u4]
//!   (Eqs. 5, 7, 8) + the EN 15194 rules and the driver limits, returning an
//!   [`AssistOutput`] that exposes every term.
//!
//! Sign conventions: motor current positive assists, negative regenerates;
//! battery power positive discharges.

use crate::controller::Sensors;
use crate::error::{ParamError, check_range};
use crate::math;
use crate::params::BikeParams;
use serde::{Deserialize, Serialize};

/// Gear ratio between wheel and cranks: wheel turns per crank turn (DESIGN.md).
pub const WHEEL_TURNS_PER_CRANK_TURN: f64 = 2.1;

/// The manoeuvre classes of the CS paper (Section IV-A), plus `Coast`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Manoeuvre {
    /// Freewheel engaged on flat road: cruise regeneration (Eq. 8), scaled by u1, cut below u4.
    Cruise,
    /// The rider back-pedals: regenerative braking on the nominal braking curve (uncontrolled).
    Braking,
    /// Freewheel engages below 7 km/h, until 10 km/h or disengagement: assistance (Eq. 5), u2.
    Start,
    /// Slope below −1.25°: regeneration on the downhill map (uncontrolled).
    Downhill,
    /// Slope above +1.25° with the freewheel engaged: gravity compensation (Eqs. 6–7), u3.
    Uphill,
    /// None of the paper's five applies (freewheeling on flat, standing still): motor off.
    /// The paper is silent here; a motor that acts while nobody pedals or brakes is
    /// neither legal (EN 15194) nor predictable.
    #[default]
    Coast,
}

impl Manoeuvre {
    /// All classes, in the index order used by per-manoeuvre arrays.
    pub const ALL: [Manoeuvre; 6] = [
        Manoeuvre::Cruise,
        Manoeuvre::Braking,
        Manoeuvre::Start,
        Manoeuvre::Downhill,
        Manoeuvre::Uphill,
        Manoeuvre::Coast,
    ];

    /// Index into per-manoeuvre arrays (the order of [`Manoeuvre::ALL`]).
    pub fn index(self) -> usize {
        match self {
            Manoeuvre::Cruise => 0,
            Manoeuvre::Braking => 1,
            Manoeuvre::Start => 2,
            Manoeuvre::Downhill => 3,
            Manoeuvre::Uphill => 4,
            Manoeuvre::Coast => 5,
        }
    }

    /// Snake-case name, as in JSON output.
    pub fn name(self) -> &'static str {
        match self {
            Manoeuvre::Cruise => "cruise",
            Manoeuvre::Braking => "braking",
            Manoeuvre::Start => "start",
            Manoeuvre::Downhill => "downhill",
            Manoeuvre::Uphill => "uphill",
            Manoeuvre::Coast => "coast",
        }
    }
}

/// Bounds of the four scaling variables u_k (CS paper IV-A: "tuned according to
/// comfort considerations"; the paper gives no numbers, these are ours).
///
/// - u1 (cruise regeneration scale) ∈ [−1, 3]: at 3 the nominal cruise curve
///   (−1.18 A at 18 km/h: k_e·I·ω = 1.2 × 1.18 × 14.3 rad/s ≈ 20 W at u1 = 1)
///   takes about 60 W from a rider who needs ~47 W to hold 18 km/h on flat,
///   the most we would ask anyone. Below 0 the curve turns
///   into gentle cruise *assistance* (at −1, +1.2 A at 18 km/h, ≈ 20 W at the
///   wheel), under every EPAC rule of assistance. Why (the paper keeps u1 ≥ 0
///   implicitly): braking and downhill regeneration are not scaled by any u, so
///   a ride with a long descent harvests more than its goal, and with u1 ≥ 0 the
///   only ways to spend the surplus are the start and climb help; measured on
///   generated trips, the loops then saturate with the SoC 1–2 % of capacity
///   above SoC₀ until lock. A negative u1 gives the surplus back to the rider
///   on the flat, where it is easiest to give;
/// - u2 (start assistance scale) ∈ [0.5, 1.5]: a shared e-bike always helps
///   at starts, where pedalling efficiency is lowest (CS paper IV-A.1), so the
///   energy balance may halve the start help but never remove it; 1.5 reaches
///   the current limit near 10 km/h;
/// - u3 (uphill compensation share) ∈ [0.2, 0.6]: at least a fifth of the climb
///   is carried on any ride (without it, Algorithm 1, which walks the largest
///   |α| first, takes the climbing help away before anything else); the upper
///   bound is DESIGN.md's: a full compensation makes the rider stop pedalling
///   and the uphill state chatter;
/// - u4 (cruise regeneration cut-off speed) ∈ [8, 20] km/h, in m/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlBounds {
    /// Lower bounds u_k^lb, [u1, u2, u3, u4 (m/s)].
    pub lower: [f64; 4],
    /// Upper bounds u_k^ub, [u1, u2, u3, u4 (m/s)].
    pub upper: [f64; 4],
}

impl Default for ControlBounds {
    fn default() -> Self {
        Self {
            lower: [-1.0, 0.5, 0.2, 8.0 / 3.6],
            upper: [3.0, 1.5, 0.6, 20.0 / 3.6],
        }
    }
}

impl ControlBounds {
    /// Check that every bound is finite and `lower ≤ upper`, u1 ≥ −3 (cruise
    /// assistance), u2..u4 ≥ 0, u3 ≤ 1 and u4 > 0.
    pub fn validate(&self) -> Result<(), crate::ParamError> {
        for k in 0..4 {
            let min = if k == 0 { -3.0 } else { 0.0 };
            crate::error::check_range("ems.bounds.lower", self.lower[k], min, 20.0)?;
            crate::error::check_range("ems.bounds.upper", self.upper[k], 0.0, 20.0)?;
            if self.lower[k] > self.upper[k] {
                return Err(crate::ParamError::Inconsistent {
                    field: "ems.bounds",
                    reason: "lower bound above upper bound",
                });
            }
        }
        if self.upper[2] > 1.0 {
            return Err(crate::ParamError::Inconsistent {
                field: "ems.bounds.upper",
                reason: "u3 above 1 would over-compensate gravity",
            });
        }
        Ok(())
    }

    /// Clamp a control vector into the bounds (NaN goes to the lower bound).
    pub fn clamp(&self, u: [f64; 4]) -> [f64; 4] {
        let mut out = u;
        for (k, v) in out.iter_mut().enumerate() {
            *v = math::clamp(*v, self.lower[k], self.upper[k]);
        }
        out
    }
}

/// The nominal initial guess u₀ of Algorithm 1: nominal curves unscaled, 40 %
/// gravity compensation, regeneration from 12 km/h.
pub const DEFAULT_U0: [f64; 4] = [1.0, 1.0, 0.4, 12.0 / 3.6];

// ---------------------------------------------------------------------------
// Sensor conditioning
// ---------------------------------------------------------------------------

/// Which sensor values were implausible in the last step (and replaced).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct SensorFlags {
    /// Speed was NaN, negative, above 30 m/s or jumped faster than 8 m/s².
    pub speed: bool,
    /// Speed has been bad for longer than the hold time: the EMS commands zero current.
    pub speed_lost: bool,
    /// Cadence was not finite or above 250 rpm (treated as "not pedalling").
    pub cadence: bool,
    /// Slope was NaN, beyond ±20° or changed faster than the rate limit.
    pub slope: bool,
    /// SoC was NaN, outside 0..1 or jumped faster than the rate limit.
    pub soc: bool,
    /// Battery power was NaN or beyond ±2 kW (the power loop holds its state).
    pub battery_power: bool,
    /// The step duration was not finite, below 0.1 ms, or above 0.5 s (dropped samples).
    pub dt: bool,
    /// The step duration has been unusable for more than [`MAX_BAD_DT_SAMPLES`]
    /// samples in a row. Without a clock nothing that depends on time holds
    /// (the speed hold, the slew limit, the acceleration estimate), so the EMS
    /// commands zero current until a usable step duration comes back.
    #[serde(default)]
    pub clock_lost: bool,
}

/// Consecutive samples with an unusable step duration after which the clock
/// counts as lost ([`SensorFlags::clock_lost`]): 0.25 s at 100 Hz, 2.5 s at 10 Hz.
pub const MAX_BAD_DT_SAMPLES: u32 = 25;

/// Shortest step duration the integrators accept, s. A step of 1e-309 s is
/// not a sample period but a broken clock: Δv/dt overflowed to infinity and
/// poisoned the acceleration filter for the rest of the ride.
pub const MIN_DT_S: f64 = 1e-4;

impl SensorFlags {
    /// Whether any flag is raised.
    pub fn any(&self) -> bool {
        self.speed
            || self.speed_lost
            || self.cadence
            || self.slope
            || self.soc
            || self.battery_power
            || self.dt
            || self.clock_lost
    }
}

/// Plausible sensor values after conditioning, with the step duration used.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct CleanSensors {
    /// Wheel speed, m/s (≥ 0).
    pub speed_mps: f64,
    /// Cadence, rpm (0 when unknown).
    pub cadence_rpm: f64,
    /// Slope, rad, within ±20° and rate-limited.
    pub slope_rad: f64,
    /// SoC, fraction, rate-limited.
    pub soc: f64,
    /// Battery power, W, or `None` when the sample is unusable.
    pub battery_power_w: Option<f64>,
    /// Step duration used by the integrators, s, in 0..=0.5.
    pub dt_s: f64,
    /// What was replaced.
    pub flags: SensorFlags,
}

/// Limits of the sensor conditioning; physical bounds of a bicycle, not tuning knobs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConditionerParams {
    /// Largest plausible speed, m/s.
    pub max_speed_mps: f64,
    /// Largest plausible speed change rate, m/s² (a bicycle brakes at most ~0.8 g).
    pub max_accel_mps2: f64,
    /// How long a bad speed is replaced by the last good one before the EMS stops, s.
    pub speed_hold_s: f64,
    /// Largest plausible slope magnitude, rad (20°).
    pub max_slope_rad: f64,
    /// Slope rate limit, rad/s (an IMU slope estimate moves slowly; spikes are clipped).
    pub slope_rate_rad_per_s: f64,
    /// SoC rate limit, fraction per second. 15 A on 4.44 Ah is 0.094 %/s; a
    /// genuine BMS recalibration is adopted at this rate, a glitch barely moves it.
    pub soc_rate_per_s: f64,
    /// Largest step the integrators accept, s (longer gaps are dropped samples).
    pub max_dt_s: f64,
}

impl Default for ConditionerParams {
    fn default() -> Self {
        Self {
            max_speed_mps: 30.0,
            max_accel_mps2: 8.0,
            speed_hold_s: 0.5,
            max_slope_rad: math::deg_to_rad(20.0),
            slope_rate_rad_per_s: 0.2,
            soc_rate_per_s: 0.002,
            max_dt_s: 0.5,
        }
    }
}

/// Sensor conditioning with the state it needs (last good values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorConditioner {
    params: ConditionerParams,
    last_speed_mps: f64,
    bad_speed_s: f64,
    last_slope_rad: f64,
    last_soc: f64,
    initialised: bool,
    /// Samples in a row whose step duration was unusable.
    bad_dt_samples: u32,
}

impl SensorConditioner {
    /// A conditioner that starts from `soc_init` (the SoC known at unlock).
    pub fn new(params: ConditionerParams, soc_init: f64) -> Self {
        Self {
            params,
            last_speed_mps: 0.0,
            bad_speed_s: 0.0,
            last_slope_rad: 0.0,
            last_soc: math::clamp(soc_init, 0.0, 1.0),
            initialised: false,
            bad_dt_samples: 0,
        }
    }

    /// Condition one sample. Never panics, never returns a non-finite value.
    pub fn condition(&mut self, s: &Sensors, dt_s: f64) -> CleanSensors {
        let p = self.params;
        let mut flags = SensorFlags::default();
        let dt = if dt_s.is_finite() && dt_s >= MIN_DT_S {
            self.bad_dt_samples = 0;
            if dt_s > p.max_dt_s {
                flags.dt = true;
                p.max_dt_s
            } else {
                dt_s
            }
        } else {
            flags.dt = true;
            self.bad_dt_samples = self.bad_dt_samples.saturating_add(1);
            0.0
        };
        flags.clock_lost = self.bad_dt_samples > MAX_BAD_DT_SAMPLES;

        // Speed: plausible range and acceleration; hold the last good value briefly.
        let v = s.speed_mps;
        let first = !self.initialised;
        let v_ok = v.is_finite()
            && (0.0..=p.max_speed_mps).contains(&v)
            && (first || math::abs(v - self.last_speed_mps) <= p.max_accel_mps2 * dt.max(0.01));
        let speed_mps = if v_ok {
            self.bad_speed_s = 0.0;
            self.last_speed_mps = v;
            v
        } else {
            flags.speed = true;
            self.bad_speed_s += dt;
            if self.bad_speed_s > p.speed_hold_s {
                flags.speed_lost = true;
                // Re-seed from a finite, in-range reading so a genuine change is adopted.
                if v.is_finite() && (0.0..=p.max_speed_mps).contains(&v) {
                    self.last_speed_mps = v;
                    self.bad_speed_s = 0.0;
                }
            }
            self.last_speed_mps
        };

        let cadence_rpm = if s.cadence_rpm.is_finite() && math::abs(s.cadence_rpm) <= 250.0 {
            s.cadence_rpm
        } else {
            flags.cadence = true;
            0.0
        };

        // Slope: range then rate limit (spikes are clipped to what the rate allows).
        let th = s.slope_rad;
        let slope_rad = if th.is_finite() && math::abs(th) <= p.max_slope_rad {
            let step = p.slope_rate_rad_per_s * dt;
            if first {
                th
            } else {
                let lim = math::clamp(th, self.last_slope_rad - step, self.last_slope_rad + step);
                if lim != th {
                    flags.slope = true;
                }
                lim
            }
        } else {
            flags.slope = true;
            self.last_slope_rad
        };
        self.last_slope_rad = slope_rad;

        // SoC: range, then rate limit. The first plausible reading is taken
        // as it is: the SoC known at unlock is the server's, reported before
        // the bike last stood idle, and rate-limiting from it would regenerate
        // into a full battery (or assist below the reserve) for minutes when
        // it is stale.
        let soc = if s.soc.is_finite() && (0.0..=1.0).contains(&s.soc) && first {
            s.soc
        } else if s.soc.is_finite() && (0.0..=1.0).contains(&s.soc) {
            let step = p.soc_rate_per_s * dt;
            let lim = math::clamp(s.soc, self.last_soc - step, self.last_soc + step);
            if lim != s.soc {
                flags.soc = true;
            }
            lim
        } else {
            flags.soc = true;
            self.last_soc
        };
        self.last_soc = soc;

        let battery_power_w =
            if s.battery_power_w.is_finite() && math::abs(s.battery_power_w) <= 2000.0 {
                Some(s.battery_power_w)
            } else {
                flags.battery_power = true;
                None
            };
        self.initialised = true;
        CleanSensors {
            speed_mps,
            cadence_rpm,
            slope_rad,
            soc,
            battery_power_w,
            dt_s: dt,
            flags,
        }
    }
}

// ---------------------------------------------------------------------------
// Classifier
// ---------------------------------------------------------------------------

/// Thresholds of the manoeuvre classifier (CS paper IV-A; hysteresis and dwell from DESIGN.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassifierParams {
    /// Start activates when the freewheel engages below this speed, m/s (7 km/h).
    pub start_enter_mps: f64,
    /// Start ends at this speed, m/s (10 km/h).
    pub start_exit_mps: f64,
    /// Downhill below this slope, rad (−1.25°).
    pub downhill_enter_rad: f64,
    /// Uphill above this slope, rad (+1.25°).
    pub uphill_enter_rad: f64,
    /// Hysteresis on the slope thresholds, rad: a slope state is left only
    /// `slope_hysteresis_rad` inside its threshold (0.25°, the IMU's noise level).
    pub slope_hysteresis_rad: f64,
    /// Minimum dwell in the uphill and downhill states, s.
    pub slope_dwell_s: f64,
    /// Relative tolerance between cadence·2.1 and wheel rpm for the freewheel to count as engaged.
    pub freewheel_tolerance: f64,
    /// Absolute tolerance for the same comparison, rpm (dominant at low speed).
    pub freewheel_tolerance_rpm: f64,
    /// The freewheel counts as disengaged only after this long (debounce), s.
    /// Uphill uses three times as much: a compensated rider may pause pedalling briefly.
    pub freewheel_release_s: f64,
    /// Cadence below which the rider is back-pedalling, rpm (negative).
    pub backpedal_rpm: f64,
    /// Cadence above which the rider pedals (EN 15194 assistance condition), rpm.
    pub pedalling_rpm: f64,
}

impl Default for ClassifierParams {
    fn default() -> Self {
        Self {
            start_enter_mps: 7.0 / 3.6,
            start_exit_mps: 10.0 / 3.6,
            downhill_enter_rad: math::deg_to_rad(-1.25),
            uphill_enter_rad: math::deg_to_rad(1.25),
            slope_hysteresis_rad: math::deg_to_rad(0.25),
            slope_dwell_s: 2.0,
            freewheel_tolerance: 0.05,
            freewheel_tolerance_rpm: 3.0,
            freewheel_release_s: 0.5,
            backpedal_rpm: -5.0,
            pedalling_rpm: 5.0,
        }
    }
}

/// The manoeuvre classifier: a small state machine (no allocation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Classifier {
    params: ClassifierParams,
    wheel_radius_m: f64,
    state: Manoeuvre,
    dwell_s: f64,
    disengaged_s: f64,
    engaged_latched: bool,
}

/// What the classifier saw in a step (for telemetry and tests).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ClassifierOutput {
    /// The manoeuvre of this step.
    pub manoeuvre: Manoeuvre,
    /// Raw freewheel engagement from cadence and speed this step.
    pub engaged_raw: bool,
    /// Debounced freewheel engagement used by the rules.
    pub engaged: bool,
    /// The rider pedals forwards (cadence above the pedalling threshold).
    pub pedalling: bool,
    /// The rider back-pedals.
    pub backpedalling: bool,
}

impl Classifier {
    /// A classifier for a bike with wheel radius `wheel_radius_m`.
    pub fn new(params: ClassifierParams, wheel_radius_m: f64) -> Self {
        Self {
            params,
            wheel_radius_m,
            state: Manoeuvre::Coast,
            dwell_s: 0.0,
            disengaged_s: 0.0,
            engaged_latched: false,
        }
    }

    /// The current manoeuvre.
    pub fn state(&self) -> Manoeuvre {
        self.state
    }

    /// Whether the freewheel transmits pedal torque: the cranks turn forwards
    /// at the wheel's speed divided by the gear ratio (DESIGN.md).
    pub fn freewheel_engaged(&self, speed_mps: f64, cadence_rpm: f64) -> bool {
        let p = &self.params;
        if cadence_rpm < p.pedalling_rpm {
            return false;
        }
        let wheel_rpm = speed_mps / (2.0 * core::f64::consts::PI * self.wheel_radius_m) * 60.0;
        let crank_as_wheel_rpm = cadence_rpm * WHEEL_TURNS_PER_CRANK_TURN;
        let tol = p.freewheel_tolerance * wheel_rpm + p.freewheel_tolerance_rpm;
        // The cranks cannot outrun the wheel; if they seem to, the wheel is slipping or
        // the bike is starting: treat it as engaged.
        crank_as_wheel_rpm >= wheel_rpm - tol
    }

    /// Classify one step of conditioned sensors.
    ///
    /// The paper names braking for back-pedalling on flat and is silent on
    /// back-pedalling on a climb; we classify it as braking too (our choice):
    /// a rider back-pedals to slow down whatever the slope, and uphill
    /// compensation (Eq. 6) would push the bike against that wish. On a
    /// descent the downhill map already regenerates, up to the braking curve.
    pub fn step(
        &mut self,
        speed_mps: f64,
        cadence_rpm: f64,
        slope_rad: f64,
        dt_s: f64,
    ) -> ClassifierOutput {
        let p = self.params;
        let engaged_raw = self.freewheel_engaged(speed_mps, cadence_rpm);
        if engaged_raw {
            self.disengaged_s = 0.0;
            self.engaged_latched = true;
        } else {
            self.disengaged_s += dt_s;
        }
        let release_s = if self.state == Manoeuvre::Uphill {
            3.0 * p.freewheel_release_s
        } else {
            p.freewheel_release_s
        };
        if self.disengaged_s > release_s || cadence_rpm < 0.0 {
            self.engaged_latched = false;
        }
        let engaged = self.engaged_latched;
        let backpedalling = cadence_rpm <= p.backpedal_rpm;
        let pedalling = cadence_rpm >= p.pedalling_rpm;

        // Slope class with hysteresis and a minimum dwell.
        let h = p.slope_hysteresis_rad;
        let in_dwell = self.dwell_s < p.slope_dwell_s;
        let downhill = match self.state {
            Manoeuvre::Downhill => in_dwell || slope_rad < p.downhill_enter_rad + h,
            _ => slope_rad < p.downhill_enter_rad,
        };
        let uphill = match self.state {
            Manoeuvre::Uphill => in_dwell || slope_rad > p.uphill_enter_rad - h,
            _ => slope_rad > p.uphill_enter_rad,
        };

        let next = if self.state == Manoeuvre::Start && engaged && speed_mps < p.start_exit_mps {
            // Start ends at 10 km/h or when the freewheel disengages, whatever the slope.
            Manoeuvre::Start
        } else if engaged_raw && speed_mps < p.start_enter_mps {
            Manoeuvre::Start
        } else if downhill {
            Manoeuvre::Downhill
        } else if backpedalling {
            Manoeuvre::Braking
        } else if uphill && engaged {
            Manoeuvre::Uphill
        } else if engaged {
            Manoeuvre::Cruise
        } else {
            Manoeuvre::Coast
        };
        if next == self.state {
            self.dwell_s += dt_s;
        } else {
            self.state = next;
            self.dwell_s = 0.0;
        }
        ClassifierOutput {
            manoeuvre: next,
            engaged_raw,
            engaged,
            pedalling,
            backpedalling,
        }
    }
}

// ---------------------------------------------------------------------------
// Nominal curves
// ---------------------------------------------------------------------------

/// Number of break points of the tabulated nominal curves.
pub const CURVE_POINTS: usize = 12;

/// Design choices of the nominal curves (CS paper Figs. 7–9 give shapes, not numbers).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurveParams {
    /// Battery-to-wheel efficiency of the iso-efficiency curve the start follows (Fig. 7).
    /// 0.5 (half the battery energy reaches the wheel): a launch is where the
    /// rider's crank torque peaks at the lowest cadence, the least efficient
    /// pedalling there is, and the hub motor is inefficient there too; a higher
    /// contour gives almost nothing below 5 km/h. Measured with `fleet-sim effort
    /// --curves` (docs/VALIDATION.md, EMS): 0.6/2 A → 0.5/4 A takes the median
    /// var(T_c) change from −17 % to −21 % for +1.4 points of pedal energy.
    pub start_efficiency: f64,
    /// Smallest start current, A (breakaway help at walking pace: 4 A ≈ 4.8 N·m
    /// at the wheel, a seventh of a 1 m/s² launch of the 100 kg system).
    pub start_min_current_a: f64,
    /// Share of the current of maximum net harvest k_e·ω/(2R) used for braking (Fig. 8).
    pub braking_share: f64,
    /// Speed below which braking and downhill regeneration stop, m/s (net harvest ≈ 0 there).
    pub regen_min_speed_mps: f64,
    /// Share of the net downhill force (gravity minus resistances) the downhill map absorbs.
    /// 1: the bike holds its speed on the descent; the paper regenerates downhill "in the
    /// attempt to maximize the regenerated energy", and whatever the motor does not take
    /// the rider would burn in the friction brake.
    pub downhill_share: f64,
    /// Share of the downhill map applied while the rider pedals forwards on the
    /// descent. A rider who pedals downhill wants more speed than gravity gives;
    /// regenerating then takes the energy from their legs (cruise regeneration in
    /// disguise, outside the reach of u1) and they pedal harder to keep their
    /// speed. The gravity excess is free only when they coast or brake.
    pub downhill_pedalling_share: f64,
    /// Cruise regeneration fades out between these two accelerations, m/s²: the paper's
    /// cruise is "pedalling at constant medium-to-high speed"; a rider sprinting on the
    /// flat is not cruising, and braking against a sprint would add to the torque peaks
    /// the EMS is meant to shave.
    pub cruise_accel_fade_mps2: (f64, f64),
    /// Cruise regeneration curve (Fig. 9): speeds, m/s.
    pub cruise_speed_mps: [f64; 6],
    /// Cruise regeneration curve: currents, A (≤ 0).
    pub cruise_current_a: [f64; 6],
}

impl Default for CurveParams {
    fn default() -> Self {
        Self {
            start_efficiency: 0.5,
            start_min_current_a: 4.0,
            braking_share: 1.0,
            regen_min_speed_mps: 1.5,
            downhill_share: 1.0,
            downhill_pedalling_share: 0.0,
            cruise_accel_fade_mps2: (0.15, 0.4),
            // Zero below 8 km/h (uncomfortable cadence, high transmission friction), then
            // rising: at u1 = 1 about 20 W at 18 km/h (−1.18 A), +43 % on the 47 W
            // needed to hold that speed on flat.
            cruise_speed_mps: [
                0.0,
                8.0 / 3.6,
                10.0 / 3.6,
                15.0 / 3.6,
                20.0 / 3.6,
                25.0 / 3.6,
            ],
            cruise_current_a: [0.0, 0.0, -0.6, -1.0, -1.3, -1.6],
        }
    }
}

impl CurveParams {
    /// Check every field against what its curve can mean. Why these limits:
    /// an efficiency is a fraction, and below 0.05 the start curve asks for
    /// more than any hub motor gives; a share of the maximum-harvest current
    /// above 2 harvests nothing net (k_e·ω/R is where the winding loss eats
    /// it all); the cruise table must rise in speed for its interpolation to
    /// mean anything, and regenerates (≤ 0 A) within a hub motor's 30 A.
    /// The step path turns a NaN curve value into 0 A and clamps every
    /// command to the driver's limits whatever these say; this is the error
    /// a caller (`fleet-sim --curves`) gets instead of a silently flat curve.
    pub fn validate(&self) -> Result<(), ParamError> {
        check_range("curves.start_efficiency", self.start_efficiency, 0.05, 1.0)?;
        check_range(
            "curves.start_min_current_a",
            self.start_min_current_a,
            0.0,
            30.0,
        )?;
        check_range("curves.braking_share", self.braking_share, 0.0, 2.0)?;
        check_range(
            "curves.regen_min_speed_mps",
            self.regen_min_speed_mps,
            0.0,
            10.0,
        )?;
        check_range("curves.downhill_share", self.downhill_share, 0.0, 2.0)?;
        check_range(
            "curves.downhill_pedalling_share",
            self.downhill_pedalling_share,
            0.0,
            1.0,
        )?;
        let (lo, hi) = self.cruise_accel_fade_mps2;
        check_range("curves.cruise_accel_fade_mps2.0", lo, 0.0, 10.0)?;
        check_range("curves.cruise_accel_fade_mps2.1", hi, 0.0, 10.0)?;
        if lo >= hi {
            return Err(ParamError::Inconsistent {
                field: "curves.cruise_accel_fade_mps2",
                reason: "the fade must start below where it ends",
            });
        }
        let mut last = -1.0;
        for (&v, &i) in self.cruise_speed_mps.iter().zip(&self.cruise_current_a) {
            check_range("curves.cruise_speed_mps", v, 0.0, 30.0)?;
            check_range("curves.cruise_current_a", i, -30.0, 0.0)?;
            if v <= last {
                return Err(ParamError::Inconsistent {
                    field: "curves.cruise_speed_mps",
                    reason: "the speeds must rise strictly",
                });
            }
            last = v;
        }
        Ok(())
    }
}

/// The nominal curves of the five manoeuvres, built once from [`BikeParams`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalCurves {
    params: CurveParams,
    bike: BikeParams,
    start_speed_mps: [f64; CURVE_POINTS],
    start_current_a: [f64; CURVE_POINTS],
}

impl NominalCurves {
    /// Build the curves for `bike` (the start curve is computed here, see [`Self::start_a`]).
    pub fn new(params: CurveParams, bike: BikeParams) -> Self {
        let mut start_speed_mps = [0.0; CURVE_POINTS];
        let mut start_current_a = [0.0; CURVE_POINTS];
        let v_end = 10.0 / 3.6;
        for i in 0..CURVE_POINTS {
            let v = v_end * i as f64 / (CURVE_POINTS - 1) as f64;
            start_speed_mps[i] = v;
            start_current_a[i] = Self::iso_efficiency_current_a(&bike, params.start_efficiency, v)
                .max(params.start_min_current_a)
                .min(bike.motor.current_limit_a);
        }
        Self {
            params,
            bike,
            start_speed_mps,
            start_current_a,
        }
    }

    /// The high-current branch of the iso-efficiency curve η(I, ω) = η₀ of the
    /// motor + driver loss model (R·I² copper, c_fe·ω iron; DESIGN.md
    /// "Powertrain"): η = k_e I ω / (k_e I ω + R I² + c_fe ω) = η₀ gives
    /// R I² − k_e ω (1/η₀ − 1) I + c_fe ω = 0. Along this branch the current
    /// grows with speed, as in CS paper Fig. 7. Zero where the contour does not exist.
    pub fn iso_efficiency_current_a(bike: &BikeParams, eta: f64, speed_mps: f64) -> f64 {
        let m = &bike.motor;
        let omega = speed_mps.max(0.0) / bike.vehicle.wheel_radius_m;
        let r = m.winding_resistance_ohm.max(1e-6);
        let b = m.torque_constant_nm_per_a * omega * (1.0 / eta - 1.0);
        let disc = b * b - 4.0 * r * m.iron_loss_w_s_per_rad * omega;
        if disc < 0.0 {
            return 0.0;
        }
        (b + math::sqrt(disc)) / (2.0 * r)
    }

    /// Nominal start current I_nom,start(v), A (CS paper Eq. 5, Fig. 7).
    pub fn start_a(&self, speed_mps: f64) -> f64 {
        math::interp(&self.start_speed_mps, &self.start_current_a, speed_mps)
    }

    /// Nominal braking current, A (≤ 0) (CS paper Fig. 8): the share
    /// `braking_share` of the current of maximum net harvest k_e·ω/(2R)
    /// (d/dI of k_e I ω − R I² = 0), within the current limit, zero below
    /// `regen_min_speed_mps`. This is the efficiency/braking-force compromise
    /// of the paper: more current brakes harder but harvests less.
    pub fn braking_a(&self, speed_mps: f64) -> f64 {
        if speed_mps < self.params.regen_min_speed_mps {
            return 0.0;
        }
        let m = &self.bike.motor;
        let omega = speed_mps / self.bike.vehicle.wheel_radius_m;
        let best = m.torque_constant_nm_per_a * omega / (2.0 * m.winding_resistance_ohm.max(1e-6));
        -(self.params.braking_share * best).min(m.current_limit_a)
    }

    /// Downhill regeneration map I(v, θ), A (≤ 0) (CS paper IV-A.3, "a static map
    /// heuristically determined"): absorb `downhill_share` of the net downhill
    /// force M g sin|θ| − resistances at the wheel, never beyond the braking curve
    /// (beyond the maximum-net-harvest current more current harvests less).
    pub fn downhill_a(&self, speed_mps: f64, slope_rad: f64) -> f64 {
        if speed_mps < self.params.regen_min_speed_mps || slope_rad >= 0.0 {
            return 0.0;
        }
        let net_n = -self.resistive_force_n(speed_mps, slope_rad); // > 0 when gravity wins
        if net_n <= 0.0 {
            return 0.0;
        }
        let i = self.params.downhill_share * net_n * self.bike.vehicle.wheel_radius_m
            / self.bike.motor.torque_constant_nm_per_a;
        -i.min(-self.braking_a(speed_mps))
    }

    /// Nominal cruise regeneration current I_nom,cruise(v), A (≤ 0) (CS paper Eq. 8, Fig. 9),
    /// before the cut-off u4.
    pub fn cruise_a(&self, speed_mps: f64) -> f64 {
        math::interp(
            &self.params.cruise_speed_mps,
            &self.params.cruise_current_a,
            speed_mps,
        )
    }

    /// Uphill compensation I_slope(v, θ), A (CS paper Eq. 6 as settled in DESIGN.md):
    /// I = r·(M g sin θ + C_r M g cos θ + ½ρC_xA v|v| + D_v v)/k_e, every term
    /// positive on a climb. Zero when the sum is negative.
    pub fn slope_a(&self, speed_mps: f64, slope_rad: f64) -> f64 {
        let f = self.resistive_force_n(speed_mps, slope_rad);
        (f * self.bike.vehicle.wheel_radius_m / self.bike.motor.torque_constant_nm_per_a).max(0.0)
    }

    /// The force the bike must overcome, N: gravity plus resistances, positive uphill
    /// (the bracket of Eq. 6). The EMS's own model, from the same parameters as the plant.
    pub fn resistive_force_n(&self, speed_mps: f64, slope_rad: f64) -> f64 {
        let v = &self.bike.vehicle;
        let mg = v.mass_kg * math::G_MPS2;
        let moving = if speed_mps > 0.0 { 1.0 } else { 0.0 };
        mg * math::sin(slope_rad)
            + moving * v.rolling_coeff * mg * math::cos(slope_rad)
            + 0.5 * v.air_density_kg_per_m3 * v.drag_area_m2 * speed_mps * math::abs(speed_mps)
            + v.friction_n_s_per_m * speed_mps
    }

    /// The bike these curves were built for.
    pub fn bike(&self) -> &BikeParams {
        &self.bike
    }

    /// The design parameters of the curves.
    pub fn params(&self) -> &CurveParams {
        &self.params
    }
}

// ---------------------------------------------------------------------------
// Assist: classifier + curves + EPAC rules + driver limits
// ---------------------------------------------------------------------------

/// Which rule or limit shaped this step's command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LimitFlags {
    /// Clamped at the driver current limit.
    pub current_limited: bool,
    /// Assistance clamped to the continuous rated power (250 W at the wheel).
    pub power_limited: bool,
    /// Assistance reduced or cut by the 25 km/h rule.
    pub speed_cutoff: bool,
    /// Assistance suppressed because the rider does not pedal.
    pub not_pedalling: bool,
    /// Assistance suppressed because the SoC is below the reserve.
    pub reserve: bool,
    /// Regeneration reduced by the high-SoC taper.
    pub regen_taper: bool,
    /// Cruise regeneration off because the speed is below the cut-off u4.
    pub below_u4: bool,
    /// Cruise regeneration reduced because the rider accelerates.
    pub accelerating: bool,
    /// The current change was slew-rate limited.
    pub slew_limited: bool,
}

/// Every term of one assistance step.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct AssistOutput {
    /// Classifier view of the step.
    pub classifier: ClassifierOutput,
    /// Nominal (unscaled) current of the manoeuvre, A.
    pub nominal_current_a: f64,
    /// Current after the u scaling (Eqs. 5, 7, 8), A.
    pub scaled_current_a: f64,
    /// Final command after the EPAC rules and the driver limits, A.
    pub command_current_a: f64,
    /// Which rules acted.
    pub limits: LimitFlags,
}

/// EN 15194 and battery rules (DESIGN.md "Battery", issue: "rules a real EPAC must obey").
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpacParams {
    /// Assistance fades linearly from this speed to the cut-off, m/s (23 km/h).
    pub assist_fade_start_mps: f64,
    /// Hysteresis above the reserve before assistance resumes (fraction).
    pub reserve_hysteresis: f64,
    /// Slew-rate limit of the command, A/s (no jerks at the pedals).
    pub slew_a_per_s: f64,
}

impl Default for EpacParams {
    fn default() -> Self {
        Self {
            assist_fade_start_mps: 23.0 / 3.6,
            reserve_hysteresis: 0.005,
            slew_a_per_s: 40.0,
        }
    }
}

/// Below this speed the motor does not regenerate, m/s: the wheel hardly
/// turns, and a negative current would drive it backwards. Every nominal
/// curve is already zero there; this bounds a command that lags its target.
pub const MIN_REGEN_SPEED_MPS: f64 = 0.5;

/// EN 15194's continuous rated power of an EPAC, W. The bike's own rating
/// ([`crate::params::MotorParams::rated_power_w`]) applies when lower, never
/// when higher: a configuration or a server cannot turn the EMS into a
/// speed pedelec.
pub const EN15194_RATED_POWER_W: f64 = 250.0;
/// EN 15194's assistance cut-off speed, m/s (25 km/h); the bike's own applies when lower.
pub const EN15194_CUTOFF_MPS: f64 = 25.0 / 3.6;

/// The manoeuvre-assistance layer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Assist {
    classifier: Classifier,
    curves: NominalCurves,
    epac: EpacParams,
    in_reserve: bool,
    last_command_a: f64,
    last_speed_mps: f64,
    accel_mps2: f64,
}

/// Time constant of the acceleration estimate, s.
const ACCEL_FILTER_S: f64 = 0.5;

impl Assist {
    /// The assistance layer for `bike` with the given designs.
    pub fn new(
        bike: BikeParams,
        classifier: ClassifierParams,
        curves: CurveParams,
        epac: EpacParams,
    ) -> Self {
        Self {
            classifier: Classifier::new(classifier, bike.vehicle.wheel_radius_m),
            curves: NominalCurves::new(curves, bike),
            epac,
            in_reserve: false,
            last_command_a: 0.0,
            last_speed_mps: 0.0,
            accel_mps2: 0.0,
        }
    }

    /// The assistance layer with every default design.
    pub fn with_defaults(bike: BikeParams) -> Self {
        Self::new(
            bike,
            ClassifierParams::default(),
            CurveParams::default(),
            EpacParams::default(),
        )
    }

    /// The nominal curves in use.
    pub fn curves(&self) -> &NominalCurves {
        &self.curves
    }

    /// The range the motor current must lie in at this step, A: (most
    /// regeneration, most assistance). Assistance only while pedalling, out
    /// of the reserve, fading to zero at the cut-off and within the rated
    /// power; regeneration tapered near a full battery and none below
    /// [`MIN_REGEN_SPEED_MPS`] (there a negative current is reverse torque,
    /// not braking); nothing at all with `stop` (speed or clock lost).
    fn envelope_a(
        &self,
        s: &CleanSensors,
        c: &ClassifierOutput,
        cut_mps: f64,
        rated_w: f64,
        stop: bool,
    ) -> (f64, f64) {
        if stop {
            return (0.0, 0.0);
        }
        let bike = self.curves.bike();
        let limit_a = bike.motor.current_limit_a;
        let v = s.speed_mps;
        let most_assist = if !c.pedalling || self.in_reserve || v >= cut_mps {
            0.0
        } else {
            let fade0 = self.epac.assist_fade_start_mps.min(cut_mps);
            let fade = if v > fade0 {
                (cut_mps - v) / (cut_mps - fade0)
            } else {
                1.0
            };
            let omega = v / bike.vehicle.wheel_radius_m;
            let k = bike.motor.torque_constant_nm_per_a;
            let by_power = if omega > 0.0 {
                rated_w / (k * omega)
            } else {
                limit_a
            };
            (limit_a * fade).min(by_power)
        };
        let b = &bike.battery;
        let taper = math::clamp(
            (b.regen_taper_end_soc - s.soc) / (b.regen_taper_end_soc - b.regen_taper_start_soc),
            0.0,
            1.0,
        );
        let most_regen = if v < MIN_REGEN_SPEED_MPS {
            0.0
        } else {
            -limit_a * taper
        };
        (most_regen, most_assist)
    }

    /// One step: classify, pick the curve, scale by `u`, apply the rules and limits.
    /// `s` must be conditioned ([`SensorConditioner`]); `u` is clamped by the caller.
    pub fn step(&mut self, s: &CleanSensors, u: &[f64; 4]) -> AssistOutput {
        let bike = *self.curves.bike();
        let c = self
            .classifier
            .step(s.speed_mps, s.cadence_rpm, s.slope_rad, s.dt_s);
        let v = s.speed_mps;
        if s.dt_s > 0.0 {
            let raw = (v - self.last_speed_mps) / s.dt_s;
            let a = (s.dt_s / ACCEL_FILTER_S).min(1.0);
            self.accel_mps2 = math::approach(self.accel_mps2, raw, a);
        }
        self.last_speed_mps = v;
        let mut limits = LimitFlags::default();
        let (nominal, scaled) = match c.manoeuvre {
            Manoeuvre::Start => {
                let n = self.curves.start_a(v);
                (n, u[1] * n)
            }
            Manoeuvre::Uphill => {
                let n = self.curves.slope_a(v, s.slope_rad);
                (n, u[2] * n)
            }
            Manoeuvre::Cruise => {
                let n = self.curves.cruise_a(v);
                if v >= u[3] {
                    let (a0, a1) = self.curves.params().cruise_accel_fade_mps2;
                    let fade = math::clamp((a1 - self.accel_mps2) / (a1 - a0).max(1e-6), 0.0, 1.0);
                    if fade < 1.0 {
                        limits.accelerating = true;
                    }
                    (n, u[0] * n * fade)
                } else {
                    limits.below_u4 = true;
                    (n, 0.0)
                }
            }
            Manoeuvre::Braking => {
                let n = self.curves.braking_a(v);
                (n, n)
            }
            Manoeuvre::Downhill => {
                // Back-pedalling downhill asks for braking: take the stronger of the two.
                let mut n = self.curves.downhill_a(v, s.slope_rad);
                if c.pedalling {
                    n *= self.curves.params().downhill_pedalling_share;
                }
                if c.backpedalling {
                    n = n.min(self.curves.braking_a(v));
                }
                (n, n)
            }
            Manoeuvre::Coast => (0.0, 0.0),
        };

        // A non-finite curve value (a curve parameter set to NaN) is no
        // command: `math::clamp` would send NaN to the lower bound, full regeneration.
        let mut i = if scaled.is_finite() { scaled } else { 0.0 };
        let limit_a = bike.motor.current_limit_a;
        let cut = bike.motor.assist_cutoff_mps.min(EN15194_CUTOFF_MPS);
        let rated_w = bike.motor.rated_power_w.min(EN15194_RATED_POWER_W);
        let stop = s.flags.speed_lost || s.flags.clock_lost;
        if i > 0.0 {
            // Assistance: only while pedalling, not in the reserve, fading to zero at 25 km/h,
            // within the continuous rated power.
            let b = &bike.battery;
            if self.in_reserve {
                if s.soc > b.reserve_soc + self.epac.reserve_hysteresis {
                    self.in_reserve = false;
                }
            } else if s.soc < b.reserve_soc {
                self.in_reserve = true;
            }
            if !c.pedalling {
                limits.not_pedalling = true;
                i = 0.0;
            } else if self.in_reserve {
                limits.reserve = true;
                i = 0.0;
            }
            let fade0 = self.epac.assist_fade_start_mps.min(cut);
            if v >= cut {
                if i > 0.0 {
                    limits.speed_cutoff = true;
                }
                i = 0.0;
            } else if v > fade0 && i > 0.0 {
                limits.speed_cutoff = true;
                i *= (cut - v) / (cut - fade0);
            }
            let omega = v / bike.vehicle.wheel_radius_m;
            let k = bike.motor.torque_constant_nm_per_a;
            if omega > 0.0 && i * k * omega > rated_w {
                limits.power_limited = true;
                i = rated_w / (k * omega);
            }
        } else if i < 0.0 {
            // Regeneration tapers to zero between the taper SoCs: a full battery cannot take it.
            let b = &bike.battery;
            let scale = math::clamp(
                (b.regen_taper_end_soc - s.soc) / (b.regen_taper_end_soc - b.regen_taper_start_soc),
                0.0,
                1.0,
            );
            if scale < 1.0 {
                limits.regen_taper = true;
                i *= scale;
            }
        }
        if stop {
            // Without a speed (or a clock) we know neither the manoeuvre nor
            // the limits: stop acting.
            i = 0.0;
        }
        // The envelope every command must lie in, whatever the slew below
        // leaves: the target `i` is inside it by construction, but a slewed
        // command lags its target (and with no usable step duration it does
        // not move at all), so limits that tightened meanwhile (more speed
        // under the power limit, the cut-off, the rider stopping, a full
        // battery, a lost sensor) are enforced on the command itself.
        let envelope_a = self.envelope_a(s, &c, cut, rated_w, stop);
        if i > limit_a || i < -limit_a {
            limits.current_limited = true;
        }
        i = math::clamp(i, -limit_a, limit_a);
        let step = self.epac.slew_a_per_s * s.dt_s;
        let slewed = math::clamp(i, self.last_command_a - step, self.last_command_a + step);
        if slewed != i {
            limits.slew_limited = true;
        }
        let cmd = math::clamp(slewed, envelope_a.0, envelope_a.1);
        self.last_command_a = cmd;
        AssistOutput {
            classifier: c,
            nominal_current_a: nominal,
            scaled_current_a: scaled,
            command_current_a: cmd,
            limits,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cadence_for(v: f64) -> f64 {
        v / (2.0 * core::f64::consts::PI * 0.35) * 60.0 / WHEEL_TURNS_PER_CRANK_TURN
    }

    #[test]
    fn start_curve_is_an_iso_efficiency_curve() {
        let bike = BikeParams::default();
        let params = CurveParams::default();
        let c = NominalCurves::new(params, bike);
        let m = bike.motor;
        let mut on_contour = 0;
        for v in [1.0, 1.5, 2.0, 2.5] {
            let i = c.start_a(v);
            let w = v / 0.35;
            let pm = m.torque_constant_nm_per_a * i * w;
            let eta = pm / (pm + m.winding_resistance_ohm * i * i + m.iron_loss_w_s_per_rad * w);
            // Interpolated between break points: within 2 points of the contour.
            // (or on the breakaway floor, where the contour asks for less).
            let floor = i == params.start_min_current_a;
            assert!(
                (eta - params.start_efficiency).abs() < 0.02 || floor,
                "v={v} i={i} eta={eta}"
            );
            on_contour += usize::from(!floor);
        }
        assert!(
            on_contour >= 2,
            "the contour must shape the curve somewhere"
        );
        assert!(c.start_a(2.5) > c.start_a(1.0));
    }

    #[test]
    fn uphill_compensation_matches_eq_6_by_hand() {
        let c = NominalCurves::new(CurveParams::default(), BikeParams::default());
        let th = math::deg_to_rad(3.0);
        let v = 3.0;
        let f = 100.0 * 9.81 * libm::sin(th)
            + 0.0036 * 100.0 * 9.81 * libm::cos(th)
            + 0.5 * 1.18 * 0.36 * 9.0
            + 0.1 * 3.0;
        assert!((c.slope_a(v, th) - 0.35 * f / 1.2).abs() < 1e-9);
    }

    #[test]
    fn braking_curve_harvests_net_power() {
        let bike = BikeParams::default();
        let c = NominalCurves::new(CurveParams::default(), bike);
        for v in [1.6, 3.0, 5.5, 8.0] {
            let i = -c.braking_a(v);
            let w = v / 0.35;
            let net = 1.2 * i * w - 0.6 * i * i - 0.5 * w;
            assert!(net > 0.0, "v={v}: net {net}");
        }
        assert_eq!(c.braking_a(1.0), 0.0);
    }

    #[test]
    fn assistance_respects_epac_rules() {
        let bike = BikeParams::default();
        let mut a = Assist::with_defaults(bike);
        let mut s = CleanSensors {
            speed_mps: 3.0,
            cadence_rpm: cadence_for(3.0),
            slope_rad: math::deg_to_rad(5.0),
            soc: 0.6,
            battery_power_w: Some(0.0),
            dt_s: 0.01,
            flags: SensorFlags::default(),
        };
        let u = [1.0, 1.0, 0.6, 3.3];
        let mut out = a.step(&s, &u);
        for _ in 0..200 {
            out = a.step(&s, &u);
        }
        assert_eq!(out.classifier.manoeuvre, Manoeuvre::Uphill);
        assert!(out.command_current_a > 0.0);
        assert!(out.command_current_a * 1.2 * 3.0 / 0.35 <= 250.0 + 1e-9);
        // Reserve: no assistance.
        s.soc = 0.02;
        for _ in 0..200 {
            out = a.step(&s, &u);
        }
        assert_eq!(out.command_current_a, 0.0);
        assert!(out.limits.reserve);
    }

    /// Mechanical power of a command at speed `v`, W.
    fn motor_w(i_a: f64, v: f64) -> f64 {
        1.2 * i_a * v / 0.35
    }

    /// Climbing at the power limit, then a run of unusable step durations
    /// (0, NaN, negative) while the speed reading creeps up: the slew cannot
    /// move, so the command used to stay where it was, above 250 W and on
    /// past 25 km/h. The envelope holds it inside the rules, and after
    /// `MAX_BAD_DT_SAMPLES` the clock counts as lost and the motor stops.
    #[test]
    fn a_run_of_bad_step_durations_cannot_hold_the_motor_outside_the_rules() {
        let bike = BikeParams::default();
        let mut cond = SensorConditioner::new(ConditionerParams::default(), 0.6);
        let mut a = Assist::with_defaults(bike);
        let u = [1.0, 1.0, 0.6, 3.3];
        let sensors = |v: f64| Sensors {
            speed_mps: v,
            cadence_rpm: cadence_for(v),
            slope_rad: math::deg_to_rad(6.0),
            soc: 0.6,
            battery_current_a: 3.0,
            battery_power_w: 100.0,
        };
        let mut out = a.step(&cond.condition(&sensors(3.0), 0.01), &u);
        for _ in 0..300 {
            out = a.step(&cond.condition(&sensors(3.0), 0.01), &u);
        }
        assert!(out.command_current_a > 5.0, "{out:?}");
        let mut v = 3.0;
        for k in 0..60 {
            v += 0.08; // what the conditioner accepts per sample without a dt
            let dt = [0.0, f64::NAN, -0.01][k % 3];
            let clean = cond.condition(&sensors(v), dt);
            out = a.step(&clean, &u);
            let w = motor_w(out.command_current_a, clean.speed_mps);
            assert!(
                w <= 250.0 + 1e-9,
                "sample {k}: {w} W at {} m/s",
                clean.speed_mps
            );
            if clean.speed_mps >= 25.0 / 3.6 {
                assert!(
                    out.command_current_a <= 0.0,
                    "assisting at {} m/s",
                    clean.speed_mps
                );
            }
            if k as u32 >= MAX_BAD_DT_SAMPLES {
                assert!(clean.flags.clock_lost, "sample {k}");
                assert_eq!(out.command_current_a, 0.0, "sample {k}");
            }
        }
        // A usable clock again: the flag clears and assistance may resume.
        let clean = cond.condition(&sensors(v), 0.01);
        assert!(!clean.flags.clock_lost);
    }

    /// The server's SoC at unlock is stale (the bike stood idle since, or its
    /// BMS recalibrated): the first plausible reading of the bike's own wins,
    /// so the regeneration taper sees a full battery as full at once, not
    /// after minutes of a 0.2 %/s climb from the stale value.
    #[test]
    fn the_first_soc_reading_wins_over_a_stale_one_from_the_server() {
        let mut cond = SensorConditioner::new(ConditionerParams::default(), 0.6);
        let s = |soc: f64| Sensors {
            speed_mps: 5.0,
            cadence_rpm: 60.0,
            slope_rad: 0.0,
            soc,
            battery_current_a: 0.0,
            battery_power_w: 0.0,
        };
        let first = cond.condition(&s(0.97), 0.01);
        assert_eq!(first.soc, 0.97);
        // Later jumps are rate-limited as before.
        let jump = cond.condition(&s(0.5), 0.01);
        assert!((jump.soc - (0.97 - 0.002 * 0.01)).abs() < 1e-12 && jump.flags.soc);
        // A first reading that is not plausible keeps the server's value.
        let mut cond = SensorConditioner::new(ConditionerParams::default(), 0.6);
        assert_eq!(cond.condition(&s(f64::NAN), 0.01).soc, 0.6);
    }

    /// A subnormal step duration is a dt fault, not a sample period: Δv/dt
    /// used to overflow to infinity and leave the acceleration estimate NaN,
    /// which switched cruise regeneration off for the rest of the ride.
    #[test]
    fn a_tiny_step_duration_is_a_fault_and_leaves_the_estimates_finite() {
        let bike = BikeParams::default();
        let mut cond = SensorConditioner::new(ConditionerParams::default(), 0.6);
        let mut a = Assist::with_defaults(bike);
        let u = [1.0, 1.0, 0.4, 3.3];
        let flat = |v: f64| Sensors {
            speed_mps: v,
            cadence_rpm: cadence_for(v),
            slope_rad: 0.0,
            soc: 0.6,
            battery_current_a: 0.0,
            battery_power_w: 0.0,
        };
        for _ in 0..300 {
            a.step(&cond.condition(&flat(5.0), 0.01), &u);
        }
        let clean = cond.condition(&flat(5.05), 1e-309);
        assert!(clean.flags.dt && clean.dt_s == 0.0, "{clean:?}");
        a.step(&clean, &u);
        let mut out = a.step(&cond.condition(&flat(5.05), 0.01), &u);
        for _ in 0..300 {
            out = a.step(&cond.condition(&flat(5.05), 0.01), &u);
        }
        assert!(a.accel_mps2.is_finite());
        assert_eq!(out.classifier.manoeuvre, Manoeuvre::Cruise);
        assert!(
            out.command_current_a < 0.0,
            "cruise regeneration still works: {out:?}"
        );
    }

    /// Bike parameters above EN 15194 (a 2 kW motor, a 72 km/h cut-off) do
    /// not lift the EMS's limits: 250 W and 25 km/h hold.
    #[test]
    fn the_en15194_limits_hold_whatever_the_bike_parameters_say() {
        let mut bike = BikeParams::default();
        bike.motor.rated_power_w = 2000.0;
        bike.motor.assist_cutoff_mps = 20.0;
        bike.motor.current_limit_a = 100.0;
        let mut a = Assist::with_defaults(bike);
        let u = [1.0, 1.5, 0.6, 3.3];
        for v in [3.0, 5.0, 6.5, 7.0, 9.0] {
            let s = CleanSensors {
                speed_mps: v,
                cadence_rpm: cadence_for(v),
                slope_rad: math::deg_to_rad(8.0),
                soc: 0.6,
                battery_power_w: Some(0.0),
                dt_s: 0.01,
                flags: SensorFlags::default(),
            };
            let mut out = a.step(&s, &u);
            for _ in 0..400 {
                out = a.step(&s, &u);
            }
            assert!(
                motor_w(out.command_current_a, v) <= 250.0 + 1e-9,
                "{v} m/s: {out:?}"
            );
            if v >= 25.0 / 3.6 {
                assert!(out.command_current_a <= 0.0, "{v} m/s: {out:?}");
            }
        }
    }

    /// A curve parameter set to NaN gives no current, not full regeneration
    /// (`math::clamp` sends NaN to its lower bound, −15 A).
    #[test]
    fn a_nan_curve_parameter_gives_no_current() {
        let bike = BikeParams::default();
        let curves = CurveParams {
            downhill_pedalling_share: f64::NAN,
            ..CurveParams::default()
        };
        let mut a = Assist::new(
            bike,
            ClassifierParams::default(),
            curves,
            EpacParams::default(),
        );
        let v = 6.0;
        let s = CleanSensors {
            speed_mps: v,
            cadence_rpm: cadence_for(v),
            slope_rad: math::deg_to_rad(-4.0),
            soc: 0.6,
            battery_power_w: Some(0.0),
            dt_s: 0.01,
            flags: SensorFlags::default(),
        };
        let mut out = a.step(&s, &[1.0; 4]);
        for _ in 0..400 {
            out = a.step(&s, &[1.0; 4]);
        }
        assert_eq!(out.classifier.manoeuvre, Manoeuvre::Downhill);
        assert_eq!(out.command_current_a, 0.0, "{out:?}");
    }

    /// Curve parameters are checked where they enter: the defaults pass, and
    /// each kind of nonsense names its field.
    #[test]
    fn curve_parameters_are_validated() {
        CurveParams::default().validate().unwrap();
        let field = |c: CurveParams| match c.validate().unwrap_err() {
            crate::ParamError::NotFinite { field, .. }
            | crate::ParamError::OutOfRange { field, .. }
            | crate::ParamError::Inconsistent { field, .. } => field,
            #[allow(unreachable_patterns)]
            e => panic!("{e}"),
        };
        let d = CurveParams::default();
        let nan = CurveParams {
            downhill_pedalling_share: f64::NAN,
            ..d
        };
        assert_eq!(field(nan), "curves.downhill_pedalling_share");
        let eff = CurveParams {
            start_efficiency: 0.0,
            ..d
        };
        assert_eq!(field(eff), "curves.start_efficiency");
        let fade = CurveParams {
            cruise_accel_fade_mps2: (0.4, 0.15),
            ..d
        };
        assert_eq!(field(fade), "curves.cruise_accel_fade_mps2");
        let mut speeds = d;
        speeds.cruise_speed_mps.swap(2, 3);
        assert_eq!(field(speeds), "curves.cruise_speed_mps");
        let mut assisting = d;
        assisting.cruise_current_a[4] = 2.0;
        assert_eq!(field(assisting), "curves.cruise_current_a");
        let braking = CurveParams {
            braking_share: 3.0,
            ..d
        };
        assert_eq!(field(braking), "curves.braking_share");
    }
}
