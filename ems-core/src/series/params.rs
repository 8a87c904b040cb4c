//! Parameters and the electrical/mechanical model of the series-hybrid bike
//! (series paper, Section 3 and Table 1).
//!
//! What lives here: [`SeriesParams`] (Table 1, validated), the battery
//! equivalent circuit ([`battery_current_a`], [`soc_rate_per_s`]), the
//! traction motor of Eq. (3) ([`motor_power_w`]) with the wheel power of
//! Eqs. (1)–(2) ([`wheel_power_w`]), and the admissible power split of one
//! instant ([`admissible_split`]) shared by every policy.

use crate::error::{ParamError, check_range};
use crate::math;
use crate::params::VehicleParams;
use crate::vehicle::Vehicle;
use serde::{Deserialize, Serialize};

/// Model and control parameters of the series-hybrid bike (series paper, Table 1).
///
/// Construct with [`SeriesParams::new`] (which validates) or take
/// [`SeriesParams::default`] (Table 1 itself). Fields the paper does not give
/// are marked "not in the paper" with the reason of the chosen value.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SeriesParams {
    /// M, bicycle and cyclist mass, kg.
    pub mass_kg: f64,
    /// R_w, wheel radius, m.
    pub wheel_radius_m: f64,
    /// C_r, rolling coefficient.
    pub rolling_coeff: f64,
    /// C_x, drag coefficient.
    pub drag_coeff: f64,
    /// ρ_a, air density, kg/m³.
    pub air_density_kg_per_m3: f64,
    /// A, reference area, m².
    pub frontal_area_m2: f64,
    /// A_b, slope of v_oc = A_b·SoC + B_b, V.
    pub ocv_slope_v: f64,
    /// B_b, offset of v_oc, V.
    pub ocv_offset_v: f64,
    /// Q_b, nominal capacity, Ah (Table 1 unit; [`Self::capacity_c`] gives coulombs).
    pub capacity_ah: f64,
    /// R_b, internal resistance, Ω.
    pub resistance_ohm: f64,
    /// SoC_0, initial state of charge, fraction.
    pub soc_init: f64,
    /// Upper SoC bound, fraction.
    pub soc_max: f64,
    /// Lower SoC bound, fraction.
    pub soc_min: f64,
    /// Upper battery power bound P̄_b (legislation, 250 W), W.
    pub battery_power_max_w: f64,
    /// Lower battery power bound P_b (most regeneration), W (negative).
    pub battery_power_min_w: f64,
    /// η_g, generator efficiency: P_g = η_g·P_c.
    pub generator_efficiency: f64,
    /// HR₀, base heart rate, bpm.
    pub hr_base_bpm: f64,
    /// μ_c, steady-state heart-rate gain, bpm/W (of cyclist power P_c).
    pub hr_gain_bpm_per_w: f64,
    /// T₁, first heart-rate time constant, s.
    pub hr_t1_s: f64,
    /// T₂, second heart-rate time constant, s.
    pub hr_t2_s: f64,
    /// Upper generated-power bound P̄_g, W.
    pub gen_power_max_w: f64,
    /// Lower generated-power bound P_g, W.
    pub gen_power_min_w: f64,
    /// ν, weight of the running cost (Eqs. (5)–(6)), cost per bpm² per s.
    /// Not in Table 1: it only scales the cost, so Φ of Eq. (17) does not
    /// depend on it; 1 keeps l in bpm² and the co-state p̂₁ in bpm²/W.
    pub cost_weight: f64,
    /// H̃R, threshold of Eq. (5), bpm. Not in Table 1; 100 bpm (DESIGN.md).
    pub hr_threshold_bpm: f64,
    /// η_m, traction motor efficiency of Eq. (3). Not in the paper (its map
    /// is in an unpublished figure): a constant 0.85, the typical mid-load
    /// efficiency of a 500 W direct-drive BLDC motor with its driver. A
    /// constant keeps P_m a simple exogenous input and is what the control
    /// design (which sees only P_m) needs; `motor.rs`'s map is for the
    /// 250 W fleet motor (k_e, 15 A) and does not fit a 500 W machine.
    pub motor_efficiency: f64,
    /// Mechanical power limit of the traction motor, both directions, W. Not in
    /// the paper: 1000 W, the usual 2× peak of a 500 W rated motor. Traction
    /// beyond it is not delivered; braking beyond it goes to the friction brake.
    pub motor_power_max_w: f64,
}

impl Default for SeriesParams {
    fn default() -> Self {
        Self {
            mass_kg: 100.0,
            wheel_radius_m: 0.35,
            rolling_coeff: 0.0036,
            drag_coeff: 0.9,
            air_density_kg_per_m3: 1.18,
            frontal_area_m2: 0.4,
            ocv_slope_v: 5.0,
            ocv_offset_v: 37.0,
            capacity_ah: 10.0,
            resistance_ohm: 0.25,
            soc_init: 0.75,
            soc_max: 0.90,
            soc_min: 0.20,
            battery_power_max_w: 250.0,
            battery_power_min_w: -1000.0,
            generator_efficiency: 0.8,
            hr_base_bpm: 60.0,
            hr_gain_bpm_per_w: 0.3,
            hr_t1_s: 22.0,
            hr_t2_s: 55.0,
            gen_power_max_w: 1000.0,
            gen_power_min_w: 0.0,
            cost_weight: 1.0,
            hr_threshold_bpm: 100.0,
            motor_efficiency: 0.85,
            motor_power_max_w: 1000.0,
        }
    }
}

impl SeriesParams {
    /// Validate `self` and return it.
    pub fn new(p: SeriesParams) -> Result<Self, ParamError> {
        p.validate()?;
        Ok(p)
    }

    /// Reject non-physical or contradictory values.
    pub fn validate(&self) -> Result<(), ParamError> {
        check_range("series.mass_kg", self.mass_kg, 20.0, 400.0)?;
        check_range("series.wheel_radius_m", self.wheel_radius_m, 0.1, 0.5)?;
        check_range("series.rolling_coeff", self.rolling_coeff, 0.0, 0.05)?;
        check_range("series.drag_coeff", self.drag_coeff, 0.0, 2.0)?;
        check_range(
            "series.air_density_kg_per_m3",
            self.air_density_kg_per_m3,
            0.5,
            1.5,
        )?;
        check_range("series.frontal_area_m2", self.frontal_area_m2, 0.0, 2.0)?;
        check_range("series.ocv_slope_v", self.ocv_slope_v, 0.0, 100.0)?;
        check_range("series.ocv_offset_v", self.ocv_offset_v, 1.0, 100.0)?;
        check_range("series.capacity_ah", self.capacity_ah, 0.1, 100.0)?;
        check_range("series.resistance_ohm", self.resistance_ohm, 1e-4, 10.0)?;
        check_range("series.soc_min", self.soc_min, 0.0, 1.0)?;
        check_range("series.soc_max", self.soc_max, 0.0, 1.0)?;
        check_range("series.soc_init", self.soc_init, self.soc_min, self.soc_max)?;
        if self.soc_min >= self.soc_max {
            return Err(ParamError::Inconsistent {
                field: "series.soc_min",
                reason: "must be below soc_max",
            });
        }
        check_range(
            "series.battery_power_max_w",
            self.battery_power_max_w,
            0.0,
            1e4,
        )?;
        check_range(
            "series.battery_power_min_w",
            self.battery_power_min_w,
            -1e4,
            0.0,
        )?;
        check_range(
            "series.generator_efficiency",
            self.generator_efficiency,
            0.05,
            1.0,
        )?;
        check_range("series.hr_base_bpm", self.hr_base_bpm, 20.0, 150.0)?;
        check_range(
            "series.hr_gain_bpm_per_w",
            self.hr_gain_bpm_per_w,
            1e-3,
            5.0,
        )?;
        check_range("series.hr_t1_s", self.hr_t1_s, 0.1, 1000.0)?;
        check_range("series.hr_t2_s", self.hr_t2_s, 0.1, 1000.0)?;
        if math::abs(self.hr_t1_s - self.hr_t2_s) < 1e-3 * self.hr_t2_s {
            // The exact discretisation of heart.rs uses the modal form, which
            // needs distinct poles.
            return Err(ParamError::Inconsistent {
                field: "series.hr_t1_s",
                reason: "must differ from hr_t2_s (distinct poles)",
            });
        }
        check_range("series.gen_power_min_w", self.gen_power_min_w, 0.0, 1e4)?;
        check_range(
            "series.gen_power_max_w",
            self.gen_power_max_w,
            self.gen_power_min_w,
            1e4,
        )?;
        check_range("series.cost_weight", self.cost_weight, 1e-12, 1e12)?;
        check_range(
            "series.hr_threshold_bpm",
            self.hr_threshold_bpm,
            self.hr_base_bpm,
            250.0,
        )?;
        check_range("series.motor_efficiency", self.motor_efficiency, 0.05, 1.0)?;
        check_range("series.motor_power_max_w", self.motor_power_max_w, 1.0, 1e4)?;
        // Most regeneration must fit in the battery, or the power link would
        // have no admissible split while braking hard.
        if self.battery_power_max_w > self.max_circuit_power_w(self.soc_min) {
            return Err(ParamError::Inconsistent {
                field: "series.battery_power_max_w",
                reason: "above the circuit maximum v_oc²/(4 R_b) at soc_min",
            });
        }
        Ok(())
    }

    /// Q_b in coulombs (Table 1's Ah × 3600, DESIGN.md).
    pub fn capacity_c(&self) -> f64 {
        self.capacity_ah * 3600.0
    }

    /// Open-circuit voltage v_oc = A_b·SoC + B_b, V (series paper, Section 3, "Battery").
    pub fn ocv_v(&self, soc: f64) -> f64 {
        self.ocv_slope_v * soc + self.ocv_offset_v
    }

    /// The largest power the equivalent circuit can deliver, v_oc²/(4R_b), W.
    pub fn max_circuit_power_w(&self, soc: f64) -> f64 {
        let v = self.ocv_v(soc);
        v * v / (4.0 * self.resistance_ohm)
    }

    /// The vehicle model of [`crate::vehicle`] with this bike's Table 1 values
    /// (C_x·A as the drag area; no bearing friction: Eq. (2) has none).
    pub fn vehicle(&self) -> Vehicle {
        Vehicle {
            params: VehicleParams {
                mass_kg: self.mass_kg,
                wheel_radius_m: self.wheel_radius_m,
                rolling_coeff: self.rolling_coeff,
                drag_area_m2: self.drag_coeff * self.frontal_area_m2,
                air_density_kg_per_m3: self.air_density_kg_per_m3,
                friction_n_s_per_m: 0.0,
            },
        }
    }

    /// The battery's open-circuit energy between two SoCs, J:
    /// Q_b·∫v_oc dSoC from `soc_from` to `soc_to` (series paper, Section 3:
    /// v_oc = A_b·SoC + B_b is linear, so the integral is exact at the
    /// midpoint). From 0 to 1 it is the battery's capacity in energy,
    /// Q_b·v_oc(0.5) (395 Wh for Table 1).
    pub fn energy_between_j(&self, soc_from: f64, soc_to: f64) -> f64 {
        self.capacity_c() * (soc_to - soc_from) * self.ocv_v(0.5 * (soc_from + soc_to))
    }

    /// Range on the battery alone at `soc`, m: the open-circuit energy above
    /// `soc_min` over the traction motor's electrical power at a steady
    /// `speed_mps` on the flat (Eqs. (1)–(3)), the cyclist putting nothing in.
    /// The internal resistance, left out, costs about 2 % at that power
    /// (≈ 2.5 A through R_b = 0.25 Ω against 39 V); pedalling only adds range,
    /// so this is the conservative figure. `None` for a SoC outside 0..=1 or
    /// a speed that needs no power.
    pub fn range_m(&self, soc: f64, speed_mps: f64) -> Option<f64> {
        if !(0.0..=1.0).contains(&soc) {
            return None;
        }
        let energy_j = self.energy_between_j(self.soc_min, soc.max(self.soc_min));
        let motor_w = motor_power_w(self, wheel_power_w(self, speed_mps, 0.0, 0.0));
        (motor_w.is_finite() && motor_w > 0.0 && energy_j.is_finite())
            .then(|| energy_j / motor_w * speed_mps)
    }

    /// Steady-state heart rate HR₀ + μ_c·P_g/η_g for a generated power, bpm
    /// (series paper, Eqs. (7)–(8) at s = 0 with P_c = P_g/η_g).
    pub fn hr_steady_bpm(&self, gen_power_w: f64) -> f64 {
        self.hr_base_bpm + self.hr_gain_bpm_per_w * gen_power_w / self.generator_efficiency
    }
}

/// Battery current i_b for a battery power P_b, A (positive in discharge).
///
/// Series paper, Section 3: v_b = v_oc − R_b·i_b and P_b = v_b·i_b give
/// R_b·i² − v_oc·i + P_b = 0. The physical root is the one that goes through
/// i = 0 at P_b = 0, written in the cancellation-free form
/// i = 2P_b / (v_oc + √(v_oc² − 4R_b·P_b)), which is continuous through 0 and
/// exact for regeneration too. Beyond the circuit maximum v_oc²/(4R_b) there
/// is no root: the discriminant is clamped at 0, so the current stops at
/// v_oc/(2R_b) (the maximum-power point) and [`BatteryCurrent::beyond_max`]
/// says so. A NaN input gives zero current and the flag.
pub fn battery_current_a(p: &SeriesParams, soc: f64, battery_power_w: f64) -> BatteryCurrent {
    let v_oc = p.ocv_v(soc);
    if !battery_power_w.is_finite() || !v_oc.is_finite() {
        return BatteryCurrent {
            current_a: 0.0,
            sqrt_disc_v: v_oc,
            beyond_max: true,
        };
    }
    let disc = v_oc * v_oc - 4.0 * p.resistance_ohm * battery_power_w;
    let (sq, beyond) = if disc > 0.0 {
        (math::sqrt(disc), false)
    } else {
        (0.0, true)
    };
    let current_a = if beyond {
        v_oc / (2.0 * p.resistance_ohm)
    } else {
        2.0 * battery_power_w / (v_oc + sq)
    };
    BatteryCurrent {
        current_a,
        sqrt_disc_v: sq,
        beyond_max: beyond,
    }
}

/// The result of [`battery_current_a`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryCurrent {
    /// i_b, A (positive in discharge).
    pub current_a: f64,
    /// √(v_oc² − 4R_b P_b), V: 1/√ is ∂i_b/∂P_b (used by the adjoint of optimal.rs).
    pub sqrt_disc_v: f64,
    /// The requested power exceeded the circuit maximum (or was not finite).
    pub beyond_max: bool,
}

/// dSoC/dt = −i_b/Q_b, 1/s, with Q_b in coulombs (series paper, Eq. (4)).
pub fn soc_rate_per_s(p: &SeriesParams, soc: f64, battery_power_w: f64) -> f64 {
    -battery_current_a(p, soc, battery_power_w).current_a / p.capacity_c()
}

/// Wheel power P_w = T_w·ω_w needed to follow a speed profile, W (series paper,
/// Eqs. (1)–(2) with F_b = 0): P_w = (M·a + F_f(v, ϑ))·v.
///
/// The bike follows the given speed profile (the paper's roller tests and
/// simulations track one), so P_w is exogenous. F_f comes from
/// [`Vehicle::road_load_n`] (its resistive forces follow sign(v) and vanish
/// at rest, so a bike at rest needs no power).
pub fn wheel_power_w(p: &SeriesParams, speed_mps: f64, accel_mps2: f64, slope_rad: f64) -> f64 {
    let f = p.mass_kg * accel_mps2 + p.vehicle().road_load_n(speed_mps, slope_rad);
    f * speed_mps
}

/// Electrical motor power P_m = P_w·η_m^(−sign T_w), W (series paper, Eq. (3)),
/// with the wheel power first limited to ±[`SeriesParams::motor_power_max_w`].
/// Because ω_w ≥ 0, sign T_w = sign P_w.
pub fn motor_power_w(p: &SeriesParams, wheel_power_w: f64) -> f64 {
    let pw = math::clamp(wheel_power_w, -p.motor_power_max_w, p.motor_power_max_w);
    if pw >= 0.0 {
        pw / p.motor_efficiency
    } else {
        pw * p.motor_efficiency
    }
}

/// The admissible power split of one instant (series paper, Section 5.1):
/// u = P_g ∈ [P_g, P̄_g] ∩ [P_m − P̄_b, P_m − P_b], with the battery bounds
/// tightened by the SoC bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Split {
    /// Motor power actually served, W: the demand, raised to the lowest battery
    /// power when regeneration cannot be absorbed (the friction brake F_b takes
    /// the rest) and lowered to P̄_g + P̄_b when traction cannot be served.
    pub motor_w: f64,
    /// Lowest admissible generated power, W.
    pub gen_lo_w: f64,
    /// Highest admissible generated power, W.
    pub gen_hi_w: f64,
    /// Battery power bounds in force, W (after the SoC bounds).
    pub battery_lo_w: f64,
    /// See `battery_lo_w`.
    pub battery_hi_w: f64,
    /// Braking power sent to the friction brake, W (≥ 0).
    pub friction_w: f64,
    /// Traction power the motor does not get, W (≥ 0).
    pub shortfall_w: f64,
}

/// Compute the admissible split for the demand `motor_power_w` at `soc`.
///
/// Choices where the paper is silent: at or below SoC_min the battery may
/// not discharge (P̄_b → 0); at or above SoC_max it may not charge (P_b → 0),
/// so braking energy it cannot take goes to the friction brake. A non-finite
/// demand is treated as 0 W; a non-finite SoC as SoC_min (the safe side: no
/// discharge), so the box stays finite and non-empty.
pub fn admissible_split(p: &SeriesParams, soc: f64, motor_power_w: f64) -> Split {
    let soc = if soc.is_finite() { soc } else { p.soc_min };
    let demand = if motor_power_w.is_finite() {
        motor_power_w
    } else {
        0.0
    };
    let mut b_hi = p
        .battery_power_max_w
        .min(p.max_circuit_power_w(soc.max(0.0)) * 0.999);
    let mut b_lo = p.battery_power_min_w;
    if soc <= p.soc_min {
        b_hi = b_hi.min(0.0);
    }
    if soc >= p.soc_max {
        b_lo = b_lo.max(0.0);
    }
    let top = p.gen_power_max_w + b_hi;
    let bottom = p.gen_power_min_w + b_lo;
    let motor_w = math::clamp(demand, bottom, top);
    let friction_w = (motor_w - demand).max(0.0);
    let shortfall_w = (demand - motor_w).max(0.0);
    let gen_lo_w = p.gen_power_min_w.max(motor_w - b_hi);
    let gen_hi_w = p.gen_power_max_w.min(motor_w - b_lo).max(gen_lo_w);
    Split {
        motor_w,
        gen_lo_w,
        gen_hi_w,
        battery_lo_w: b_lo,
        battery_hi_w: b_hi,
        friction_w,
        shortfall_w,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn battery_energy_and_range_on_the_battery_alone() {
        let p = SeriesParams::default();
        // Q_b·v_oc(0.5) = 10 Ah × 39.5 V.
        assert!((p.energy_between_j(0.0, 1.0) / 3600.0 - 395.0).abs() < 1e-9);
        // The integral of a linear v_oc: two halves add up to the whole.
        let halves = p.energy_between_j(0.0, 0.5) + p.energy_between_j(0.5, 1.0);
        assert!((halves - p.energy_between_j(0.0, 1.0)).abs() < 1e-6);
        let v = 15.0 / 3.6;
        assert_eq!(p.range_m(p.soc_min, v), Some(0.0));
        assert_eq!(p.range_m(0.1, v), Some(0.0));
        assert_eq!(p.range_m(1.2, v), None);
        let r = p.range_m(0.9, v).unwrap();
        let motor_w = motor_power_w(&p, wheel_power_w(&p, v, 0.0, 0.0));
        let want = p.energy_between_j(p.soc_min, 0.9) / motor_w * v;
        assert!((r - want).abs() < 1e-6 && r > 50_000.0, "{r}");
    }
    use crate::math::G_MPS2;

    fn p() -> SeriesParams {
        SeriesParams::default()
    }

    #[test]
    fn table_one_defaults_validate_and_bad_values_are_rejected() {
        assert!(SeriesParams::new(p()).is_ok());
        let mut q = p();
        q.soc_min = 0.95;
        assert!(SeriesParams::new(q).is_err());
        let mut q = p();
        q.hr_t1_s = q.hr_t2_s;
        assert!(SeriesParams::new(q).is_err());
        let mut q = p();
        q.capacity_ah = f64::NAN;
        assert!(matches!(
            SeriesParams::new(q),
            Err(ParamError::NotFinite { .. })
        ));
        assert_eq!(p().capacity_c(), 36_000.0);
    }

    #[test]
    fn battery_current_satisfies_the_circuit_and_is_continuous_through_zero() {
        let p = p();
        for &pb in &[
            -1000.0, -250.0, -1.0, -1e-9, 0.0, 1e-9, 1.0, 120.0, 250.0, 1500.0,
        ] {
            let soc = 0.6;
            let i = battery_current_a(&p, soc, pb);
            assert!(!i.beyond_max);
            let v_b = p.ocv_v(soc) - p.resistance_ohm * i.current_a;
            assert!(
                (v_b * i.current_a - pb).abs() < 1e-9 * (1.0 + pb.abs()),
                "{pb}"
            );
            // The physical branch: the terminal voltage stays above v_oc/2.
            assert!(v_b > p.ocv_v(soc) / 2.0);
        }
        let a = battery_current_a(&p, 0.6, -1e-6).current_a;
        let b = battery_current_a(&p, 0.6, 1e-6).current_a;
        assert!((b - a - 2e-6 / p.ocv_v(0.6)).abs() < 1e-12);
        assert_eq!(battery_current_a(&p, 0.6, 0.0).current_a, 0.0);
    }

    #[test]
    fn battery_power_beyond_the_circuit_maximum_is_flagged_and_finite() {
        let p = p();
        let pmax = p.max_circuit_power_w(0.5);
        let i = battery_current_a(&p, 0.5, 2.0 * pmax);
        assert!(i.beyond_max);
        assert!((i.current_a - p.ocv_v(0.5) / (2.0 * p.resistance_ohm)).abs() < 1e-12);
        assert!(battery_current_a(&p, 0.5, f64::NAN).beyond_max);
    }

    #[test]
    fn constant_current_integrates_to_the_right_soc_change() {
        // 1 A for one hour out of 10 Ah is 10 % of charge.
        let p = p();
        let mut soc = 0.75;
        let dt = 1.0;
        for _ in 0..3600 {
            let v_oc = p.ocv_v(soc);
            let pb = (v_oc - p.resistance_ohm) * 1.0; // v_b·i for i = 1 A
            soc += soc_rate_per_s(&p, soc, pb) * dt;
        }
        assert!((soc - 0.65).abs() < 1e-9, "{soc}");
    }

    #[test]
    fn motor_power_applies_efficiency_by_the_sign_of_the_torque() {
        let p = p();
        assert!((motor_power_w(&p, 170.0) - 200.0).abs() < 1e-9);
        assert!((motor_power_w(&p, -200.0) + 170.0).abs() < 1e-9);
        assert!((motor_power_w(&p, 5000.0) - 1000.0 / 0.85).abs() < 1e-9);
    }

    #[test]
    fn wheel_power_matches_equation_two_on_a_climb() {
        let p = p();
        let v = 4.0;
        let th = math::atan(0.1);
        let ff = 100.0 * G_MPS2 * math::sin(th)
            + 0.0036 * 100.0 * G_MPS2 * math::cos(th)
            + 0.5 * 1.18 * 0.4 * 0.9 * v * v;
        assert!((wheel_power_w(&p, v, 0.2, th) - (100.0 * 0.2 + ff) * v).abs() < 1e-9);
        assert_eq!(wheel_power_w(&p, 0.0, 0.0, th), 0.0);
    }

    #[test]
    fn split_sends_unabsorbable_braking_to_the_friction_brake() {
        let p = p();
        let s = admissible_split(&p, 0.5, -1500.0);
        assert_eq!(s.motor_w, -1000.0);
        assert_eq!(s.friction_w, 500.0);
        assert_eq!((s.gen_lo_w, s.gen_hi_w), (0.0, 0.0));
        let s = admissible_split(&p, 0.95, -300.0);
        assert_eq!(s.motor_w, 0.0);
        let s = admissible_split(&p, 0.5, 2000.0);
        assert_eq!(s.shortfall_w, 750.0);
        assert_eq!((s.gen_lo_w, s.gen_hi_w), (1000.0, 1000.0));
        let s = admissible_split(&p, 0.5, 400.0);
        assert_eq!((s.gen_lo_w, s.gen_hi_w), (150.0, 1000.0));
        let s = admissible_split(&p, 0.1, 400.0);
        assert_eq!(s.gen_lo_w, 400.0);
        let s = admissible_split(&p, f64::NAN, f64::INFINITY);
        assert!(s.gen_lo_w.is_finite() && s.gen_hi_w >= s.gen_lo_w);
    }
}
