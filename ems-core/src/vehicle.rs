//! Longitudinal vehicle dynamics (CS paper, Section III-A).
//!
//! Force balance, with the brake sign settled in DESIGN.md (the paper's
//! printed `−T_b` is a slip; `T_b ≤ 0` already points backwards):
//!
//! `M·dv/dt = F_g + F_μ + (T_c + T_m + T_b)/r`, with
//! `F_g = −M·g·sin θ` and `F_μ = −(½·ρ·C_x·A·v|v| + D_v·v + C_r·M·g·cos θ·sign v)`.
//!
//! Resistive and braking forces are dissipative: they follow `sign(v)` and
//! vanish at rest, so they can stop the bike but never push it backwards. A
//! bike does not ride backwards either (a rider holds a stopped bike with the
//! brake), so the speed is clamped at zero; that is the "a stopped bike never
//! rolls backwards" rule of DESIGN.md. There is no wind, so `v_w = v`.

use crate::math::{G_MPS2, abs, cos, sign, sin};
use crate::params::VehicleParams;

/// A road slope with its sine and cosine, computed once and reused by every
/// force of a step (trigonometry is most of the cost of a plant step).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grade {
    /// Slope, rad (positive uphill).
    pub slope_rad: f64,
    /// sin θ.
    pub sin: f64,
    /// cos θ.
    pub cos: f64,
}

impl Grade {
    /// The grade of `slope_rad`.
    pub fn new(slope_rad: f64) -> Self {
        Self {
            slope_rad,
            sin: sin(slope_rad),
            cos: cos(slope_rad),
        }
    }

    /// The grade of `slope_rad`, reusing `self` when the slope is unchanged.
    #[inline]
    pub fn update(self, slope_rad: f64) -> Self {
        if slope_rad.to_bits() == self.slope_rad.to_bits() {
            self
        } else {
            Self::new(slope_rad)
        }
    }
}

impl Default for Grade {
    fn default() -> Self {
        Self::new(0.0)
    }
}

/// The longitudinal model of bicycle plus rider.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    /// Parameters (validated by the owner, see [`crate::plant::Plant::new`]).
    pub params: VehicleParams,
}

/// Result of one integration step of [`Vehicle::step`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleStep {
    /// Speed at the end of the step, m/s (≥ 0).
    pub speed_mps: f64,
    /// Mean acceleration over the step, m/s².
    pub acceleration_mps2: f64,
    /// True when the dissipative forces brought the bike to rest in this step
    /// or held it at rest.
    pub at_rest: bool,
}

impl Vehicle {
    /// Gravity force along the road F_g = −M·g·sin θ, N (negative uphill).
    pub fn gravity_force_n(&self, slope_rad: f64) -> f64 {
        self.gravity_force_on(&Grade::new(slope_rad))
    }

    /// [`Self::gravity_force_n`] on a precomputed grade.
    #[inline]
    pub fn gravity_force_on(&self, g: &Grade) -> f64 {
        -self.params.mass_kg * G_MPS2 * g.sin
    }

    /// Magnitude of the resistive forces at `speed_mps` on `slope_rad`, N (≥ 0):
    /// `½ρC_xA v² + D_v|v| + C_r M g cos θ`. It acts against the motion.
    pub fn resistive_force_n(&self, speed_mps: f64, slope_rad: f64) -> f64 {
        self.resistive_force_on(speed_mps, &Grade::new(slope_rad))
    }

    /// [`Self::resistive_force_n`] on a precomputed grade.
    #[inline]
    pub fn resistive_force_on(&self, speed_mps: f64, g: &Grade) -> f64 {
        let p = &self.params;
        let v = abs(speed_mps);
        0.5 * p.air_density_kg_per_m3 * p.drag_area_m2 * v * v
            + p.friction_n_s_per_m * v
            + p.rolling_coeff * p.mass_kg * G_MPS2 * g.cos
    }

    /// The force needed at the wheel to hold `speed_mps` on `slope_rad`:
    /// `M g sin θ + sign(v)·|F_μ|`, N. This is the road load the cyclist model
    /// and the uphill compensation (CS Eq. 6 as settled in DESIGN.md) use.
    pub fn road_load_n(&self, speed_mps: f64, slope_rad: f64) -> f64 {
        self.road_load_on(speed_mps, &Grade::new(slope_rad))
    }

    /// [`Self::road_load_n`] on a precomputed grade.
    #[inline]
    pub fn road_load_on(&self, speed_mps: f64, g: &Grade) -> f64 {
        -self.gravity_force_on(g) + sign(speed_mps) * self.resistive_force_on(speed_mps, g)
    }

    /// Integrate one step of `dt_s` seconds with semi-implicit Euler.
    ///
    /// `drive_torque_nm` is `T_c + T_m` at the wheel (either sign: the motor
    /// may regenerate); `brake_torque_nm` is the friction brake `T_b ≤ 0`
    /// (a positive value is treated as zero). Speed is assumed ≥ 0.
    pub fn step(
        &self,
        speed_mps: f64,
        slope_rad: f64,
        drive_torque_nm: f64,
        brake_torque_nm: f64,
        dt_s: f64,
    ) -> VehicleStep {
        self.step_on(
            speed_mps,
            &Grade::new(slope_rad),
            drive_torque_nm,
            brake_torque_nm,
            dt_s,
        )
    }

    /// [`Self::step`] on a precomputed grade.
    pub fn step_on(
        &self,
        speed_mps: f64,
        grade: &Grade,
        drive_torque_nm: f64,
        brake_torque_nm: f64,
        dt_s: f64,
    ) -> VehicleStep {
        let p = &self.params;
        let v0 = if speed_mps > 0.0 { speed_mps } else { 0.0 };
        let brake_n = if brake_torque_nm < 0.0 {
            -brake_torque_nm / p.wheel_radius_m
        } else {
            0.0
        };
        let propulsive_n = drive_torque_nm / p.wheel_radius_m + self.gravity_force_on(grade);
        let dissipative_n = self.resistive_force_on(v0, grade) + brake_n;
        if v0 == 0.0 && propulsive_n <= dissipative_n {
            // Static case: friction and brake hold the bike; it never rolls back.
            return VehicleStep {
                speed_mps: 0.0,
                acceleration_mps2: 0.0,
                at_rest: true,
            };
        }
        let a = (propulsive_n - dissipative_n) / p.mass_kg;
        let v1 = v0 + a * dt_s;
        if v1 <= 0.0 {
            // Dissipative forces cannot reverse the motion: stop exactly.
            VehicleStep {
                speed_mps: 0.0,
                acceleration_mps2: -v0 / dt_s,
                at_rest: true,
            }
        } else {
            VehicleStep {
                speed_mps: v1,
                acceleration_mps2: a,
                at_rest: false,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{atan, kmh_to_mps};

    fn bike() -> Vehicle {
        Vehicle {
            params: VehicleParams::default(),
        }
    }

    /// Coast-down from 20 km/h on flat: the speed follows the analytic
    /// resistive force. We integrate the same ODE with RK4 on a fine grid as
    /// the reference and compare the 100 Hz plant to it.
    #[test]
    fn coast_down_follows_the_analytic_resistive_force() {
        let b = bike();
        let m = b.params.mass_kg;
        // Initial deceleration: (½ρCxA v² + D_v v + C_r M g)/M at 20 km/h.
        let v0 = kmh_to_mps(20.0);
        let f0 = 0.5 * 1.18 * 0.36 * v0 * v0 + 0.1 * v0 + 0.0036 * 100.0 * 9.81;
        assert!((b.resistive_force_n(v0, 0.0) - f0).abs() < 1e-12);
        let decel_ref = |v: f64| -b.resistive_force_n(v, 0.0) / m;
        let (mut v_plant, mut v_ref) = (v0, v0);
        let dt = 0.01;
        for _ in 0..3000 {
            v_plant = b.step(v_plant, 0.0, 0.0, 0.0, dt).speed_mps;
            // RK4 on 10 substeps of the reference.
            let h = dt / 10.0;
            for _ in 0..10 {
                let k1 = decel_ref(v_ref);
                let k2 = decel_ref(v_ref + 0.5 * h * k1);
                let k3 = decel_ref(v_ref + 0.5 * h * k2);
                let k4 = decel_ref(v_ref + h * k3);
                v_ref += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
            }
        }
        // After 30 s of coasting the speed has dropped by several km/h.
        assert!(v_ref < v0 - 2.0, "{v_ref}");
        assert!(
            (v_plant - v_ref).abs() < 1e-3,
            "plant {v_plant} vs ref {v_ref}"
        );
    }

    /// A steady climb at 5 % needs exactly M·g·sin θ·v more power than the flat.
    #[test]
    fn steady_climb_at_5_percent_needs_mgsin_theta_v_more_power() {
        let b = bike();
        let v = kmh_to_mps(15.0);
        let theta = atan(0.05);
        let p_flat = b.road_load_n(v, 0.0) * v;
        let p_climb = b.road_load_n(v, theta) * v;
        // Rolling resistance scales with cos θ; account for it exactly.
        let extra_rolling = 0.0036 * 100.0 * 9.81 * (cos(theta) - 1.0) * v;
        let expected = 100.0 * 9.81 * sin(theta) * v + extra_rolling;
        assert!(((p_climb - p_flat) - expected).abs() < 1e-9);
        // And holding that force keeps the speed constant in the integrator.
        let torque = b.road_load_n(v, theta) * b.params.wheel_radius_m;
        let s = b.step(v, theta, torque, 0.0, 0.01);
        assert!((s.speed_mps - v).abs() < 1e-12);
    }

    #[test]
    fn stopped_bike_never_rolls_backwards_uphill() {
        let b = bike();
        let s = b.step(0.0, 0.08, 0.0, 0.0, 0.01);
        assert_eq!(s.speed_mps, 0.0);
        assert!(s.at_rest);
    }

    #[test]
    fn stopped_bike_rolls_forward_downhill_without_brake() {
        let b = bike();
        let s = b.step(0.0, -0.05, 0.0, 0.0, 0.01);
        assert!(s.speed_mps > 0.0);
        let held = b.step(0.0, -0.05, 0.0, -50.0, 0.01);
        assert_eq!(held.speed_mps, 0.0);
    }

    #[test]
    fn braking_stops_exactly_at_zero() {
        let b = bike();
        // 100 N·m of brake at 0.35 m is 286 N: 0.1 m/s is gone within one 10 ms step.
        let s = b.step(0.01, 0.0, 0.0, -100.0, 0.01);
        assert_eq!(s.speed_mps, 0.0);
        assert!(s.at_rest);
    }
}
