//! The battery power loop, the middle EMS layer (CS paper, Section IV-B).
//!
//! What lives here:
//! - [`PowerModel`]: the control-oriented model of the ride-average battery
//!   power, Eq. (12), built from a profile ψ (Eq. 15) with a Gaussian cruise-speed
//!   density, and its sensitivities α_k (Eqs. 13–14);
//! - [`initialize`]: Algorithm 1, the initial control vector ū;
//! - [`PowerLoop`]: the daisy-chain regulators of Eq. (16) with anti-windup
//!   and bumpless hand-over, returning a [`PowerLoopOutput`] with every term.
//!
//! Units: W for powers (positive discharging), m/s for u4, dimensionless u1..u3.

use crate::ems::assist::{ControlBounds, CurveParams};
use crate::ems::profile::Profile;
use crate::math;
use crate::motor::Motor;
use crate::params::BikeParams;
use serde::{Deserialize, Serialize};

/// Half-width of the span of u1 over which the u1 regulator's sensitivity is
/// taken ([`PowerModel::secant_alpha1`]): u1's spread within a ride is ±0.8 at the
/// design bandwidth (var(u1) ≈ 0.7 in `fleet-sim rentals`), and the span must be
/// wider than the flat low-current part of the motor map (≈ 0.3 in u1).
pub const ALPHA1_SPAN_HALF_WIDTH: f64 = 0.5;

/// Nominal crossover of the daisy-chain loops, rad/s (CS paper IV-B.2: 0.009 rad/s).
pub const DEFAULT_CROSSOVER_RAD_PER_S: f64 = 0.009;

/// Pole of the regulators' low-pass, rad/s (DESIGN.md: p ≈ 0.05–0.1 rad/s). At
/// 0.07 rad/s it filters the seconds-long assistance peaks out of the measured
/// battery power and costs only 7° of phase at the crossover.
pub const DEFAULT_FILTER_POLE_RAD_PER_S: f64 = 0.07;

/// Quadrature intervals of the cruise integral (Simpson; even).
const QUAD_INTERVALS: usize = 64;

/// The control-oriented model of the average battery power of a ride (CS paper Eq. 12).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PowerModel {
    /// The profile ψ the model is built from.
    pub profile: Profile,
    /// Cruise regeneration curve speeds, m/s (from [`CurveParams`]).
    pub cruise_speed_mps: [f64; 6],
    /// Cruise regeneration curve currents, A (≤ 0).
    pub cruise_current_a: [f64; 6],
    /// Motor constant k_e, N·m/A.
    pub torque_constant_nm_per_a: f64,
    /// Wheel radius r, m (ω = v/r for a hub motor).
    pub wheel_radius_m: f64,
    /// Riding load P_load, W.
    pub load_w: f64,
    /// A constant correction of the model, W (0 unless a planned route says better, see
    /// [`crate::ems::setpoint`]).
    pub offset_w: f64,
}

impl PowerModel {
    /// The model of Eq. (12) for a rider with profile `profile` on `bike` with `curves`.
    pub fn new(profile: Profile, bike: &BikeParams, curves: &CurveParams) -> Self {
        Self {
            profile,
            cruise_speed_mps: curves.cruise_speed_mps,
            cruise_current_a: curves.cruise_current_a,
            torque_constant_nm_per_a: bike.motor.torque_constant_nm_per_a,
            wheel_radius_m: bike.vehicle.wheel_radius_m,
            load_w: bike.loads.riding_w,
            offset_w: 0.0,
        }
    }

    /// Battery power density of cruise regeneration at speed `v` with u1 = 1, W:
    /// k_e·I_nom,1(v)·ω(v)/η̄* (the integrand of Eq. 14 without the density).
    fn cruise_power_at(&self, v: f64) -> f64 {
        let i = math::interp(&self.cruise_speed_mps, &self.cruise_current_a, v);
        let eta = self.profile.cruise_efficiency.max(1.0);
        self.torque_constant_nm_per_a * i * (v / self.wheel_radius_m) / eta
    }

    /// The Gaussian cruise-speed density p_v(v) (CS paper IV-B: mean v̄_cruise, variance σ²).
    pub fn speed_density(&self, v: f64) -> f64 {
        let var = self.profile.cruise_speed_var_m2ps2;
        if var <= 1e-12 {
            return 0.0;
        }
        let d = v - self.profile.cruise_speed_mean_mps;
        math::exp(-0.5 * d * d / var) / math::sqrt(2.0 * core::f64::consts::PI * var)
    }

    /// f_cruise(u1, u4) = ρ_cruise·∫_{u4}^∞ k_e u1 I_nom,1(v) ω(v)/η̄* p_v(v) dv, W
    /// (CS paper, derivation before Eq. 12). Simpson's rule over ±6σ; with a
    /// (near) zero variance the density is a Dirac at v̄.
    ///
    /// For u1 < 0 (cruise assistance, see [`ControlBounds`]) the same mechanical
    /// power flows the other way, and the battery pays mech·η̄* instead of receiving
    /// mech/η̄*: the same loss fraction both ways, the one estimate ψ offers. The
    /// model stays continuous and monotone in u1, with a kink at 0.
    pub fn cruise_power_w(&self, u1: f64, u4_mps: f64) -> f64 {
        self.cruise_direction_factor(u1) * self.cruise_power_unsigned_w(u1, u4_mps)
    }

    /// 1 for regeneration (u1 ≥ 0), η̄*² for cruise assistance (u1 < 0).
    fn cruise_direction_factor(&self, u1: f64) -> f64 {
        if u1 < 0.0 {
            let eta = self.profile.cruise_efficiency.max(1.0);
            eta * eta
        } else {
            1.0
        }
    }

    /// Eq. (12)'s f_cruise with the regeneration efficiency for every u1.
    fn cruise_power_unsigned_w(&self, u1: f64, u4_mps: f64) -> f64 {
        u1 * self.unit_cruise_power_w(u4_mps)
    }

    /// f_cruise at u1 = 1 with the regeneration efficiency, W: the cruise integral,
    /// which depends on u4 only (f_cruise is u1 times it).
    fn unit_cruise_power_w(&self, u4_mps: f64) -> f64 {
        self.cruise_integral(u4_mps, |v| self.cruise_power_at(v))
    }

    /// ρ_cruise·∫_{u4}^∞ f(v)·p_v(v) dv: Simpson's rule over ±6σ of the cruise-speed
    /// density (even [`QUAD_INTERVALS`]); with a (near) zero variance the density is
    /// a Dirac at v̄.
    fn cruise_integral(&self, u4_mps: f64, f: impl Fn(f64) -> f64) -> f64 {
        let p = &self.profile;
        let var = p.cruise_speed_var_m2ps2;
        let rho = p.cruise_fraction;
        if var <= 1e-12 {
            let v = p.cruise_speed_mean_mps;
            return if v >= u4_mps { rho * f(v) } else { 0.0 };
        }
        let s = math::sqrt(var);
        let hi = p.cruise_speed_mean_mps + 6.0 * s;
        let lo = (p.cruise_speed_mean_mps - 6.0 * s).max(u4_mps).max(0.0);
        if lo >= hi {
            return 0.0;
        }
        let h = (hi - lo) / QUAD_INTERVALS as f64;
        let mut sum = 0.0;
        for k in 0..=QUAD_INTERVALS {
            let v = lo + h * k as f64;
            let w = if k == 0 || k == QUAD_INTERVALS {
                1.0
            } else if k % 2 == 1 {
                4.0
            } else {
                2.0
            };
            sum += w * f(v) * self.speed_density(v);
        }
        rho * sum * h / 3.0
    }

    /// P̄_batt(u), W: Eq. (12), f_cruise(u1,u4) + α2 u2 + α3 u3 + β_braking + β_downhill + P_load.
    pub fn average_power_w(&self, u: &[f64; 4]) -> f64 {
        self.average_power_with_unit_cruise_w(u, self.unit_cruise_power_w(u[3]))
    }

    /// [`Self::average_power_w`] with the cruise integral at u[3] already computed
    /// (`unit_cruise_w` = [`Self::unit_cruise_power_w`]): a search over u1..u3 at a
    /// fixed u4 needs it once, not at every step. Same expression, same result.
    fn average_power_with_unit_cruise_w(&self, u: &[f64; 4], unit_cruise_w: f64) -> f64 {
        let p = &self.profile;
        self.cruise_direction_factor(u[0]) * (u[0] * unit_cruise_w)
            + p.alpha_start_w * u[1]
            + p.alpha_uphill_w * u[2]
            + p.beta_braking_w
            + p.beta_downhill_w
            + self.load_w
            + self.offset_w
    }

    /// The sensitivities α = [α1(ū4), α2, α3, α4(ū1, ū4)] of Eqs. (13)–(14), W per unit
    /// (α4 in W per m/s). α1 < 0, α2, α3 ≥ 0, α4 ≥ 0 (DESIGN.md).
    pub fn sensitivities(&self, u: &[f64; 4]) -> [f64; 4] {
        [
            self.cruise_direction_factor(u[0]) * self.cruise_power_unsigned_w(1.0, u[3]),
            self.profile.alpha_start_w,
            self.profile.alpha_uphill_w,
            self.alpha4(u[0], u[3]),
        ]
    }

    /// The sensitivities the daisy-chain regulators are normalised by (Eq. 16): as
    /// [`Self::sensitivities`] but with α1 the slope of the cruise power on the
    /// bike's own motor map across the span u1 moves over in a ride
    /// ([`Self::secant_alpha1`]), not Eq. (14)'s average-efficiency form.
    ///
    /// Why not Eq. (14): it divides the cruise mechanical power by the ride-average
    /// generalised efficiency η̄*. With the hub motor's losses (copper R·I², iron
    /// c_fe·ω paid whenever current flows; see [`crate::motor`]) the average
    /// efficiency of the small cruise-regeneration currents is low (≈ 0.65 at
    /// −1.6 A, 25 km/h) because of the fixed iron loss, while extra current is
    /// converted at ≈ 0.95. A regulator normalised by the average form sees a plant
    /// ≈ 1.6 times stiffer than designed and crosses over that much faster than ω_c
    /// (measured in the ride simulation: 220 s settling instead of 4/ω_c = 444 s).
    ///
    /// Why a secant and not the derivative at ū: the map is not smooth in u1. At
    /// small regeneration currents the generated power does not cover the iron
    /// loss, the map's efficiency is zero and P_b is flat (for the fit profile about
    /// u1 ∈ [0, 0.3]); at u1 = 0 the cruise curve turns from regeneration into
    /// assistance and P_b jumps. The derivative there is 0 (the regulator is then
    /// skipped as having no authority and u1 never moves: measured with the goal of
    /// a bike a few points above its target, −3.45 W, 106 of 200 fit riders' trips
    /// ended more than a point short of SoC₀, the worst 3.9, with u1 frozen) or huge (−236 W per unit a little below 0). The loop
    /// sees the plant u1 actually sweeps, ±0.8 in a ride (var(u1) ≈ 0.7), so its gain
    /// is the slope over ū1 ± [`ALPHA1_SPAN_HALF_WIDTH`], which is never zero (the
    /// span is wider than the flat part) and equals the derivative where the map is
    /// straight. The level P̄(u) of Eq. (12), which Algorithm 1 solves and ψ's
    /// measured η̄* calibrates, and the priority order stay as the paper has them;
    /// only the loop gain uses the slope.
    pub fn regulator_sensitivities(&self, motor: &Motor, u: &[f64; 4]) -> [f64; 4] {
        let mut a = self.sensitivities(u);
        a[0] = self.secant_alpha1(motor, u[0], u[3]);
        a
    }

    /// The slope of f_cruise in u1 on `motor`'s efficiency map over u1 ±
    /// [`ALPHA1_SPAN_HALF_WIDTH`], W per unit (≤ 0):
    /// ρ·∫_{u4} [P_b((u1 + h)·I_nom(v), v) − P_b((u1 − h)·I_nom(v), v)]/(2h) · p_v(v) dv,
    /// integrated like [`Self::cruise_power_w`]. The map takes either sign of current
    /// (u1 < 0 is cruise assistance), so the span may cross 0.
    pub fn secant_alpha1(&self, motor: &Motor, u1: f64, u4_mps: f64) -> f64 {
        const H: f64 = ALPHA1_SPAN_HALF_WIDTH;
        self.cruise_integral(u4_mps, |v| {
            let i_nom = math::interp(&self.cruise_speed_mps, &self.cruise_current_a, v);
            let hi = motor.battery_power_w((u1 + H) * i_nom, v);
            let lo = motor.battery_power_w((u1 - H) * i_nom, v);
            ((hi - lo) / (2.0 * H)).min(0.0)
        })
    }

    /// α4(ū1, ū4) = −ρ ū1 k_e I_nom,1(ū4) ω(ū4) p_v(ū4)/η̄* (Eq. 14), W per m/s. Closed
    /// form, cheap enough for every control step.
    pub fn alpha4(&self, u1: f64, u4_mps: f64) -> f64 {
        self.alpha4_from(u1, self.alpha4_terms(u4_mps))
    }

    /// The factors of α4 that depend on ū4 alone: the cruise power density at ū4
    /// and the speed density there (an interpolation and an `exp`).
    fn alpha4_terms(&self, u4_mps: f64) -> Alpha4Terms {
        Alpha4Terms {
            u4_mps,
            cruise_power_w: self.cruise_power_at(u4_mps),
            speed_density: self.speed_density(u4_mps),
        }
    }

    /// α4 from its ū4 factors, multiplied in the order of [`Self::alpha4`]'s
    /// formula, so a cached `t` gives the same bits.
    fn alpha4_from(&self, u1: f64, t: Alpha4Terms) -> f64 {
        -self.cruise_direction_factor(u1)
            * self.profile.cruise_fraction
            * u1
            * t.cruise_power_w
            * t.speed_density
    }
}

/// α4's factors at one ū4 (see [`PowerModel::alpha4`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Alpha4Terms {
    u4_mps: f64,
    cruise_power_w: f64,
    speed_density: f64,
}

/// Which bound a variable sits on after Algorithm 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Saturation {
    /// Inside its bounds (or left at u₀).
    Free,
    /// At u_k^lb.
    Lower,
    /// At u_k^ub.
    Upper,
}

/// The result of Algorithm 1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InitResult {
    /// The initial control vector ū = [u1, u2, u3, u4 (m/s)].
    pub u: [f64; 4],
    /// Priority order used (indices 0..=3 into u), highest first; u4 is always last.
    pub priority: [u8; 4],
    /// The variable that solved P̄(ū) = P_ref, if one did.
    pub solved_by: Option<u8>,
    /// Whether P̄(ū) = P_ref was reached.
    pub reached: bool,
    /// Model power at ū, W.
    pub model_power_w: f64,
    /// The reference, W.
    pub power_ref_w: f64,
    /// Per variable: where it ended.
    pub saturation: [Saturation; 4],
    /// Sensitivities at u₀ used for the priority, W per unit.
    pub alpha_at_u0: [f64; 4],
}

/// Priority order: u1..u3 by decreasing |α_k|, u4 last (CS paper IV-B.1; DESIGN.md:
/// "in priority order, not by index"). Ties keep index order.
pub fn priority_order(alpha: &[f64; 4]) -> [u8; 4] {
    let mut idx = [0u8, 1, 2];
    // Insertion sort on three elements, stable.
    for i in 1..3 {
        let mut j = i;
        while j > 0 && math::abs(alpha[idx[j] as usize]) > math::abs(alpha[idx[j - 1] as usize]) {
            idx.swap(j, j - 1);
            j -= 1;
        }
    }
    [idx[0], idx[1], idx[2], 3]
}

/// Algorithm 1 (CS paper IV-B.1, as settled in DESIGN.md): starting from u₀, walk
/// the variables in priority order; if the reference is reachable by moving the
/// current variable alone (the others at their present values), solve for it
/// (closed form for u2 and u3, each term of Eq. 12 being linear in them;
/// bisection for u1, piecewise linear with cruise assistance below 0, and u4)
/// and stop; otherwise saturate it at the bound whose power
/// is closer to P_ref and move on. Each term being monotone, this greedy walk
/// reaches P_ref whenever it lies in the range the bounds allow.
pub fn initialize(
    model: &PowerModel,
    power_ref_w: f64,
    u0: [f64; 4],
    bounds: &ControlBounds,
) -> InitResult {
    let mut u = bounds.clamp(u0);
    let alpha_at_u0 = model.sensitivities(&u);
    let priority = priority_order(&alpha_at_u0);
    let mut saturation = [Saturation::Free; 4];
    let mut solved_by = None;
    let p_ref = if power_ref_w.is_finite() {
        power_ref_w
    } else {
        0.0
    };
    for &k in &priority {
        let k = k as usize;
        let mut lo_u = u;
        lo_u[k] = bounds.lower[k];
        let mut hi_u = u;
        hi_u[k] = bounds.upper[k];
        let p_lb = model.average_power_w(&lo_u);
        let p_ub = model.average_power_w(&hi_u);
        if math::abs(p_ub - p_lb) < 1e-9 {
            // No authority: leave this variable where it is.
            if math::abs(p_lb - p_ref) < 1e-9 {
                solved_by = Some(k as u8);
                break;
            }
            continue;
        }
        let (pmin, pmax) = if p_lb < p_ub {
            (p_lb, p_ub)
        } else {
            (p_ub, p_lb)
        };
        if p_ref >= pmin && p_ref <= pmax {
            u[k] = if k == 1 || k == 2 {
                // Linear in u_k: exact.
                bounds.lower[k]
                    + (p_ref - p_lb) / (p_ub - p_lb) * (bounds.upper[k] - bounds.lower[k])
            } else {
                // u4, and u1 (piecewise linear with a kink at 0): bisection.
                bisect(model, &u, k, p_ref, bounds.lower[k], bounds.upper[k], p_lb)
            };
            u[k] = math::clamp(u[k], bounds.lower[k], bounds.upper[k]);
            solved_by = Some(k as u8);
            break;
        }
        if math::abs(p_lb - p_ref) < math::abs(p_ub - p_ref) {
            u[k] = bounds.lower[k];
            saturation[k] = Saturation::Lower;
        } else {
            u[k] = bounds.upper[k];
            saturation[k] = Saturation::Upper;
        }
    }
    let model_power_w = model.average_power_w(&u);
    InitResult {
        u,
        priority,
        solved_by,
        reached: solved_by.is_some(),
        model_power_w,
        power_ref_w: p_ref,
        saturation,
        alpha_at_u0,
    }
}

/// Bisection on u_k (P̄ monotone in each variable); `p_lo` is the power at `lo`.
fn bisect(
    model: &PowerModel,
    u: &[f64; 4],
    k: usize,
    p_ref: f64,
    mut lo: f64,
    mut hi: f64,
    p_lo: f64,
) -> f64 {
    let mut w = *u;
    let lo_above = p_lo > p_ref;
    // The cruise integral depends on u4 alone: for u1 (u2, u3 are solved in closed
    // form) it is computed once.
    let unit_cruise_w = (k != 3).then(|| model.unit_cruise_power_w(u[3]));
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        w[k] = mid;
        let p = match unit_cruise_w {
            Some(c) => model.average_power_with_unit_cruise_w(&w, c),
            None => model.average_power_w(&w),
        };
        if (p > p_ref) == lo_above {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Gains of the daisy-chain regulators, Eq. (16): R_k(s) = (1/α_k)·(I/s)·1/(1 + s/p).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegulatorGains {
    /// I, the loop crossover on the static model, rad/s (≈ 0.009).
    pub crossover_rad_per_s: f64,
    /// p, the pole of the low-pass on the power error, rad/s.
    pub filter_pole_rad_per_s: f64,
    /// α_k used to normalise each regulator (W per unit; α4 is recomputed live from the model).
    pub alpha_w: [f64; 4],
    /// Integral gain of each regulator, I/α_k, units of u per W·s.
    pub integral_gain: [f64; 4],
    /// Priority order (indices into u), highest first.
    pub priority: [u8; 4],
    /// Regulators with |α_k| below this are skipped (DESIGN.md), W per unit.
    pub min_authority_w: f64,
}

impl RegulatorGains {
    /// Gains for sensitivities `alpha` and a priority order.
    pub fn new(
        alpha: [f64; 4],
        priority: [u8; 4],
        crossover_rad_per_s: f64,
        filter_pole_rad_per_s: f64,
    ) -> Self {
        // A regulator with negligible authority is skipped (DESIGN.md): zero gain rather
        // than a huge I/α that would turn noise into full-range moves.
        let min_authority_w = 0.05;
        let mut integral_gain = [0.0; 4];
        for (g, a) in integral_gain.iter_mut().zip(alpha) {
            *g = if math::abs(a) >= min_authority_w {
                crossover_rad_per_s / a
            } else {
                0.0
            };
        }
        Self {
            crossover_rad_per_s,
            filter_pole_rad_per_s,
            alpha_w: alpha,
            integral_gain,
            priority,
            min_authority_w,
        }
    }
}

/// Every term of one power-loop step.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PowerLoopOutput {
    /// The control vector after this step.
    pub u: [f64; 4],
    /// The regulator that acted (index into u), if any.
    pub active: Option<u8>,
    /// The reference P_ref, W.
    pub power_ref_w: f64,
    /// Raw error P_ref − P_batt, W (0 when the measurement was unusable).
    pub error_w: f64,
    /// Low-passed error, W (the state of the 1/(1 + s/p) factor).
    pub filtered_error_w: f64,
    /// u_k at its lower bound.
    pub at_lower: [bool; 4],
    /// u_k at its upper bound.
    pub at_upper: [bool; 4],
    /// No regulator could move in the requested direction.
    pub all_saturated: bool,
    /// The measurement was unusable: state held.
    pub held: bool,
    /// The active regulator is unwinding a lower-priority variable back to its home.
    pub unwinding: bool,
}

/// The daisy-chain battery power loop (CS paper IV-B.2, Eq. 16).
///
/// Each regulator is an integrator in velocity form, u̇_k = (I/α_k)·e_f, where
/// e_f is the power error through 1/(1 + s/p); on the static model α_k the loop
/// is I/(s(1 + s/p)) with crossover ≈ I (DESIGN.md).
///
/// - Anti-windup: the integrator state *is* u_k and it is clamped into its
///   bounds, so nothing winds up behind a saturated variable.
/// - Bumpless hand-over: the filtered error is shared; when the active variable
///   saturates, the next in priority order continues from its present value.
/// - Daisy-chain order both ways: a lower-priority variable moved off its
///   home value (ū from Algorithm 1) is brought home first before a
///   higher-priority one leaves its bound, so the chain unwinds in reverse
///   order, as a split-range controller does. The paper states the forward
///   rule only ("the highest-priority regulator not saturated is active").
///
/// The regulators use Algorithm 1's priority (largest |α_k| first, u4 last), as
/// the paper does. Known limitation, measured in the ride simulation: u2 and u3
/// act on the battery power only during starts and climbs, so while the rider
/// cruises a regulator on them integrates without feedback; and the raw battery
/// power swings by ±100 W over minutes, inside the 0.009 rad/s band. We tried
/// putting u1 (cruise, active half of the time) first: var(u1) rose from 0.69
/// to 0.81 and the SoC error at lock did not improve, so we kept the paper's rule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerLoop {
    model: PowerModel,
    gains: RegulatorGains,
    bounds: ControlBounds,
    home: [f64; 4],
    u: [f64; 4],
    filtered_error_w: f64,
    /// α4's ū4 factors at the present u4. u4 rarely moves (it is last in the
    /// chain), while α4 is asked for up to twice a step; computing its factors
    /// only when u4 has moved took a tenth of the EMS step's instructions away.
    alpha4_at_u4: Alpha4Terms,
}

impl PowerLoop {
    /// A loop starting from `u_init` (Algorithm 1's ū, which is also each variable's home).
    pub fn new(
        model: PowerModel,
        gains: RegulatorGains,
        bounds: ControlBounds,
        u_init: [f64; 4],
    ) -> Self {
        let u = bounds.clamp(u_init);
        Self {
            model,
            gains,
            bounds,
            home: u,
            u,
            filtered_error_w: 0.0,
            alpha4_at_u4: model.alpha4_terms(u[3]),
        }
    }

    /// The present control vector.
    pub fn u(&self) -> [f64; 4] {
        self.u
    }

    /// The model the loop was built on.
    pub fn model(&self) -> &PowerModel {
        &self.model
    }

    /// The gains in use.
    pub fn gains(&self) -> &RegulatorGains {
        &self.gains
    }

    fn alpha(&self, k: usize) -> f64 {
        if k == 3 {
            debug_assert_eq!(self.alpha4_at_u4.u4_mps.to_bits(), self.u[3].to_bits());
            self.model.alpha4_from(self.u[0], self.alpha4_at_u4)
        } else {
            self.gains.alpha_w[k]
        }
    }

    /// One step: `power_ref_w` from the SoC loop, `battery_power_w` measured (None if unusable).
    pub fn step(
        &mut self,
        power_ref_w: f64,
        battery_power_w: Option<f64>,
        dt_s: f64,
    ) -> PowerLoopOutput {
        let mut out = PowerLoopOutput {
            power_ref_w,
            ..Default::default()
        };
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        match battery_power_w {
            Some(p) if p.is_finite() && power_ref_w.is_finite() => {
                let e = power_ref_w - p;
                out.error_w = e;
                let a = math::clamp(self.gains.filter_pole_rad_per_s * dt, 0.0, 1.0);
                self.filtered_error_w = math::approach(self.filtered_error_w, e, a);
            }
            _ => out.held = true,
        }
        let ef = self.filtered_error_w;
        out.filtered_error_w = ef;
        if !out.held && dt > 0.0 && ef != 0.0 {
            let i_gain = self.gains.crossover_rad_per_s;
            // Wanted change of each variable: u̇_k = I·e_f/α_k.
            let mut pick: Option<(usize, f64, bool)> = None;
            // 1) Unwind the lowest-priority displaced variable that the error moves home.
            for &k in self.gains.priority.iter().rev() {
                let k = k as usize;
                let off = self.u[k] - self.home[k];
                let tol = 1e-9 * (1.0 + math::abs(self.home[k]));
                // A variable at home needs no unwinding: skip it before evaluating its
                // α (α4 is a live model evaluation, the dearest part of the step).
                if math::abs(off) <= tol {
                    continue;
                }
                let a = self.alpha(k);
                if math::abs(a) < self.gains.min_authority_w {
                    continue;
                }
                let du = i_gain * ef / a * dt;
                if off * du < 0.0 {
                    pick = Some((k, du, true));
                    break;
                }
            }
            // 2) Otherwise the highest-priority variable free to move that way.
            if pick.is_none() {
                for &k in self.gains.priority.iter() {
                    let k = k as usize;
                    let a = self.alpha(k);
                    if math::abs(a) < self.gains.min_authority_w {
                        continue;
                    }
                    let du = i_gain * ef / a * dt;
                    let free = (du > 0.0 && self.u[k] < self.bounds.upper[k])
                        || (du < 0.0 && self.u[k] > self.bounds.lower[k]);
                    if free {
                        pick = Some((k, du, false));
                        break;
                    }
                }
            }
            match pick {
                Some((k, du, unwinding)) => {
                    let mut next = self.u[k] + du;
                    if unwinding {
                        // Stop exactly at home: the next step hands over without a bump.
                        let h = self.home[k];
                        if (self.u[k] - h) * (next - h) < 0.0 {
                            next = h;
                        }
                    }
                    self.u[k] = math::clamp(next, self.bounds.lower[k], self.bounds.upper[k]);
                    if k == 3 {
                        self.alpha4_at_u4 = self.model.alpha4_terms(self.u[3]);
                    }
                    out.active = Some(k as u8);
                    out.unwinding = unwinding;
                }
                None => out.all_saturated = true,
            }
        }
        for k in 0..4 {
            out.at_lower[k] = self.u[k] <= self.bounds.lower[k];
            out.at_upper[k] = self.u[k] >= self.bounds.upper[k];
        }
        out.u = self.u;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ems::profile::PROFILE_VERSION;

    fn profile() -> Profile {
        Profile {
            version: PROFILE_VERSION,
            cruise_speed_mean_mps: 5.0,
            cruise_speed_var_m2ps2: 1.0,
            cruise_fraction: 0.5,
            cruise_efficiency: 1.3,
            alpha_start_w: 8.0,
            alpha_uphill_w: 4.0,
            beta_braking_w: -3.0,
            beta_downhill_w: -1.0,
        }
    }

    fn model() -> PowerModel {
        PowerModel::new(profile(), &BikeParams::default(), &CurveParams::default())
    }

    #[test]
    fn cruise_integral_matches_the_dirac_limit() {
        let mut m = model();
        m.profile.cruise_speed_var_m2ps2 = 1e-6;
        let quad = m.cruise_power_w(1.0, 0.0);
        m.profile.cruise_speed_var_m2ps2 = 0.0;
        let dirac = m.cruise_power_w(1.0, 0.0);
        assert!(
            (quad - dirac).abs() < 1e-3 * dirac.abs(),
            "{quad} vs {dirac}"
        );
        assert!(dirac < 0.0);
    }

    #[test]
    fn secant_alpha1_is_the_motor_maps_slope_over_the_span() {
        // Dirac density at 6 m/s: α1 must be ρ times the mean of ∂P_b/∂u1 of the
        // plant's own motor over u1 ± ALPHA1_SPAN_HALF_WIDTH (here the mean of 200
        // small central differences, not the model's two-point secant).
        let bike = BikeParams::default();
        let mut m = model();
        m.profile.cruise_speed_var_m2ps2 = 0.0;
        m.profile.cruise_speed_mean_mps = 6.0;
        let motor = crate::motor::Motor::new(bike.motor, bike.vehicle.wheel_radius_m);
        let i_nom = math::interp(&m.cruise_speed_mps, &m.cruise_current_a, 6.0);
        assert!(i_nom < 0.0);
        let slope_at = |u1: f64| {
            let h = 1e-3;
            (motor.battery_power_w((u1 + h) * i_nom, 6.0)
                - motor.battery_power_w((u1 - h) * i_nom, 6.0))
                / (2.0 * h)
        };
        let mean_slope = |u1: f64| {
            let n = 200;
            let w = 2.0 * ALPHA1_SPAN_HALF_WIDTH;
            (0..n)
                .map(|k| slope_at(u1 - ALPHA1_SPAN_HALF_WIDTH + w * (k as f64 + 0.5) / n as f64))
                .sum::<f64>()
                / n as f64
        };
        // Spans clear of u1 = 0 (0.6 covers the flat low-current part of the map).
        for u1 in [1.2, 0.6, 2.5] {
            let a = m.secant_alpha1(&motor, u1, 0.0);
            let expected = m.profile.cruise_fraction * mean_slope(u1);
            assert!(
                (a - expected).abs() < 0.02 * expected.abs(),
                "u1 = {u1}: secant {a} vs map {expected}"
            );
            assert!(
                a < -1.0,
                "u1 = {u1}: the regulator keeps its authority ({a})"
            );
        }
        // A span across u1 = 0 also holds the step from assistance to regeneration,
        // which no derivative sees: at least as steep as the mean derivative.
        let a = m.secant_alpha1(&motor, 0.25, 0.0);
        assert!(
            a <= m.profile.cruise_fraction * mean_slope(0.25) && a < -1.0,
            "{a}"
        );
        // At u1 = 0.25 the small regeneration current generates less than the iron
        // loss: the map is flat there and the derivative alone would switch u1 off.
        assert!(slope_at(0.25).abs() < 1e-9, "{}", slope_at(0.25));
        // Steeper than the average-efficiency form of Eq. (14) where the map is straight.
        let a = m.secant_alpha1(&motor, 1.2, 0.0);
        assert!(a < m.sensitivities(&[1.2, 1.0, 0.4, 0.0])[0]);
        assert_eq!(
            m.regulator_sensitivities(&motor, &[1.2, 1.0, 0.4, 0.0])[0],
            a
        );
    }

    #[test]
    fn alpha4_is_minus_the_derivative_of_the_cruise_integral() {
        let m = model();
        let (u1, u4) = (1.5, 4.0);
        let h = 1e-4;
        let num = (m.cruise_power_w(u1, u4 + h) - m.cruise_power_w(u1, u4 - h)) / (2.0 * h);
        // Simpson on a piecewise-linear curve with kinks: 1 % is the quadrature error.
        assert!(
            (num - m.alpha4(u1, u4)).abs() < 1e-2 * num.abs().max(1e-3),
            "{num} vs {}",
            m.alpha4(u1, u4)
        );
        let a = m.sensitivities(&[u1, 1.0, 0.4, u4]);
        assert!(
            a[0] < 0.0 && a[1] > 0.0 && a[2] > 0.0 && a[3] > 0.0,
            "{a:?}"
        );
    }
}
