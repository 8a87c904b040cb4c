//! The motor-only bike model of the A* paper (Grossoleil & Meizel 2012,
//! "Practical design of minimal energy controls for an electric bicycle",
//! Section 2), and the fine fixed-step simulation every reported energy comes from.
//!
//! State (paper Eq. 1): `x1` the motor (wheel) angle in rad, `x2 = dx1/dt` in
//! rad/s; the curvilinear abscissa is `s = R_w·x1`. Control: the motor voltage
//! `u` in V, in `0..=u_max`.
//!
//! Dynamics (paper Eqs. 2–4, 7):
//! `J·dx2/dt = k_i·i + T_f + T_R + α·x2² − β·x2 + T_g(x1)` with the phase current
//! `i = (u − k_v·x2)/R_c` (Eq. 4) and the slope torque `T_g = −m·g·dz/dx1` (Eq. 3).
//! `β` is a viscous term (0 in the paper, the fleet bike's `D_v·r²`).
//! Electric power (Eq. 5): `P_e = u·i`, negative when regenerating; the battery
//! also feeds a constant auxiliary load (0 in the paper, 2.5 W on the fleet bike).
//!
//! Where the paper is silent:
//! - *Resistive torques vanish at rest* (DESIGN.md): `T_0 = T_R + T_f` and the drag act
//!   against the motion only while the bike moves; at rest they hold the bike up to
//!   `|T_0|` (Coulomb friction with stiction), so the bike starts when the driving
//!   torque `k_i·i + T_g` exceeds `|T_0|` and it never rolls backwards (`x2 ≥ 0`;
//!   a bike that would roll back is held by its brake).
//! - *Current limit*: the paper's bike has none; the fleet bike's driver limits the
//!   phase current to ±15 A, the motoring current further to `P_rated/(k_i·x2)` (250 W)
//!   and to zero above the 25 km/h assistance cut-off. The driver does so by lowering
//!   the effective voltage, so the battery sees `P_e = (k_v·x2 + R_c·i)·i` with the
//!   limited `i` (equal to Eq. 5 when nothing limits).
//!
//! Energy identity used by the heuristic (exact for every control):
//! `P_e = (k_v/k_i)·T_em·x2 + R_c·i²` with `T_em = k_i·i`.

use crate::math;
use crate::params::BikeParams;

use super::profile::Profile;

/// Parameters of the planner's bike model (paper Tables 1 and 2 by default).
///
/// Sign conventions follow the paper: resistive torques (`rolling_torque_nm`,
/// `friction_torque_nm`, `drag_coeff_nm_s2_per_rad2`) are negative numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BikeModel {
    /// Equivalent inertia J referred to the wheel, kg·m² (Table 1: 10).
    pub inertia_kg_m2: f64,
    /// Mass of bicycle and cyclist m, kg (Table 1: 115).
    pub mass_kg: f64,
    /// Wheel (hub motor) radius R_w, m (Table 1: 0.33).
    pub wheel_radius_m: f64,
    /// Rolling-resistance torque T_R, N·m, negative (Table 1: −1.9).
    pub rolling_torque_nm: f64,
    /// Air-drag coefficient α, N·m·s²/rad², negative (Table 1: −0.02).
    pub drag_coeff_nm_s2_per_rad2: f64,
    /// Viscous friction β ≥ 0, N·m·s/rad (torque −β·x2; not in the paper: 0).
    pub viscous_nm_s_per_rad: f64,
    /// Current constant k_i, N·m/A (Table 2: 1.43).
    pub current_const_nm_per_a: f64,
    /// Speed constant k_v, V·s/rad (Table 2: 1.5).
    pub speed_const_v_s_per_rad: f64,
    /// Coil resistance R_c, Ω (Table 2: 1).
    pub coil_resistance_ohm: f64,
    /// Internal friction torque T_f, N·m, negative (Table 2: −0.7).
    pub friction_torque_nm: f64,
    /// Largest control voltage u_max, V (paper Section 4.2: the 40 V battery).
    pub max_voltage_v: f64,
    /// Largest phase current magnitude, A (`f64::INFINITY` for the paper's bike).
    pub max_current_a: f64,
    /// Largest motoring mechanical power, W (`f64::INFINITY` for the paper's bike).
    pub max_motor_power_w: f64,
    /// Speed above which the driver gives no motoring current, rad/s
    /// (`f64::INFINITY` for the paper's bike).
    pub assist_cutoff_rad_s: f64,
    /// Constant auxiliary load on the battery, W (0 for the paper's bike).
    pub aux_power_w: f64,
}

impl Default for BikeModel {
    /// The paper's bike: Tables 1 and 2, `u_max` = 40 V.
    fn default() -> Self {
        Self::paper()
    }
}

impl BikeModel {
    /// The A* paper's experimental bike (Tables 1 and 2, u_max = 40 V, no limits).
    pub fn paper() -> Self {
        Self {
            inertia_kg_m2: 10.0,
            mass_kg: 115.0,
            wheel_radius_m: 0.33,
            rolling_torque_nm: -1.9,
            drag_coeff_nm_s2_per_rad2: -0.02,
            viscous_nm_s_per_rad: 0.0,
            current_const_nm_per_a: 1.43,
            speed_const_v_s_per_rad: 1.5,
            coil_resistance_ohm: 1.0,
            friction_torque_nm: -0.7,
            max_voltage_v: 40.0,
            max_current_a: f64::INFINITY,
            max_motor_power_w: f64::INFINITY,
            assist_cutoff_rad_s: f64::INFINITY,
            aux_power_w: 0.0,
        }
    }

    /// The fleet bike (DESIGN.md defaults through [`BikeParams`]) in the paper's form.
    ///
    /// The mapping, term by term:
    /// - `J = m·r²` (the wheel inertia is folded into the mass, as the CS paper does);
    /// - `T_R = −C_r·m·g·r`, `α = −½·ρ·C_x·A·r³`, `β = D_v·r²` (force × radius,
    ///   speed = `r·x2`);
    /// - `k_i = k_v = k_e` (an ideal permanent-magnet machine in SI units);
    /// - `R_c` = the winding resistance of the loss model; `T_f = −c_fe` (the iron and
    ///   bearing loss `c_fe·ω` is a constant drag torque);
    /// - `u_max` = the 36 V nominal battery voltage; current, power and assistance
    ///   cut-off limits as in [`crate::params::MotorParams`]; the riding load as the
    ///   auxiliary load.
    ///
    /// The rider does not pedal in this model: it is the motor-only bound the range
    /// estimates need (a rider who pedals only extends the range).
    pub fn from_bike_params(p: &BikeParams) -> Self {
        let r = p.vehicle.wheel_radius_m;
        let m = p.vehicle.mass_kg;
        Self {
            inertia_kg_m2: m * r * r,
            mass_kg: m,
            wheel_radius_m: r,
            rolling_torque_nm: -p.vehicle.rolling_coeff * m * math::G_MPS2 * r,
            drag_coeff_nm_s2_per_rad2: -0.5
                * p.vehicle.air_density_kg_per_m3
                * p.vehicle.drag_area_m2
                * r
                * r
                * r,
            viscous_nm_s_per_rad: p.vehicle.friction_n_s_per_m * r * r,
            current_const_nm_per_a: p.motor.torque_constant_nm_per_a,
            speed_const_v_s_per_rad: p.motor.torque_constant_nm_per_a,
            coil_resistance_ohm: p.motor.winding_resistance_ohm.max(1e-3),
            friction_torque_nm: -p.motor.iron_loss_w_s_per_rad,
            max_voltage_v: p.battery.nominal_voltage_v,
            max_current_a: p.motor.current_limit_a,
            max_motor_power_w: p.motor.rated_power_w,
            assist_cutoff_rad_s: p.motor.assist_cutoff_mps / r,
            aux_power_w: p.loads.riding_w,
        }
    }

    /// Check that the parameters describe a bike the planner can handle.
    ///
    /// The physical constants must be finite: an infinite mass or voltage was
    /// accepted and planned on (the full-voltage ride "covered 0.0 m", an answer
    /// about a bike that cannot exist). Only the driver's limits (current, power,
    /// assistance cut-off) may be infinite, which is how the paper's bike has none.
    pub fn validate(&self) -> Result<(), &'static str> {
        let finite_positive = [
            (self.inertia_kg_m2, "inertia_kg_m2 must be finite and > 0"),
            (self.mass_kg, "mass_kg must be finite and > 0"),
            (self.wheel_radius_m, "wheel_radius_m must be finite and > 0"),
            (
                self.current_const_nm_per_a,
                "current_const_nm_per_a must be finite and > 0",
            ),
            (
                self.speed_const_v_s_per_rad,
                "speed_const_v_s_per_rad must be finite and > 0",
            ),
            (
                self.coil_resistance_ohm,
                "coil_resistance_ohm must be finite and > 0",
            ),
            (self.max_voltage_v, "max_voltage_v must be finite and > 0"),
        ];
        for (v, msg) in finite_positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(msg);
            }
        }
        let positive = [
            (self.max_current_a, "max_current_a must be > 0"),
            (self.max_motor_power_w, "max_motor_power_w must be > 0"),
            (self.assist_cutoff_rad_s, "assist_cutoff_rad_s must be > 0"),
        ];
        for (v, msg) in positive {
            if v.is_nan() || v <= 0.0 {
                return Err(msg);
            }
        }
        let nonpositive = [
            (
                self.rolling_torque_nm,
                "rolling_torque_nm must be finite and <= 0",
            ),
            (
                self.friction_torque_nm,
                "friction_torque_nm must be finite and <= 0",
            ),
            (
                self.drag_coeff_nm_s2_per_rad2,
                "drag_coeff_nm_s2_per_rad2 must be finite and <= 0",
            ),
        ];
        for (v, msg) in nonpositive {
            if !v.is_finite() || v > 0.0 {
                return Err(msg);
            }
        }
        if !self.viscous_nm_s_per_rad.is_finite() || self.viscous_nm_s_per_rad < 0.0 {
            return Err("viscous_nm_s_per_rad must be finite and >= 0");
        }
        if !self.aux_power_w.is_finite() || self.aux_power_w < 0.0 {
            return Err("aux_power_w must be finite and >= 0");
        }
        Ok(())
    }

    /// Equivalent friction torque T_0 = T_R + T_f (paper, before Eq. 7), N·m, ≤ 0.
    #[inline]
    pub fn friction_total_nm(&self) -> f64 {
        self.rolling_torque_nm + self.friction_torque_nm
    }

    /// Ratio k_v/k_i: the paper's bound 1/η_max (Eq. 27).
    #[inline]
    pub fn kv_over_ki(&self) -> f64 {
        self.speed_const_v_s_per_rad / self.current_const_nm_per_a
    }

    /// The right-hand side of this model with its constants folded
    /// ([`Dynamics`]): what every integration loop should build once and use.
    #[inline]
    pub fn dynamics(&self) -> Dynamics {
        Dynamics::new(self)
    }

    /// Phase current for voltage `u_v` at speed `x2_rad_s` (paper Eq. 4), limited by the
    /// driver (current, power and cut-off limits; see the module docs).
    #[inline]
    pub fn current_a(&self, u_v: f64, x2_rad_s: f64) -> f64 {
        self.dynamics().current_a(u_v, x2_rad_s)
    }

    /// Battery power for a phase current `i_a` at speed `x2_rad_s`, W: the paper's
    /// Eq. (5) `u·i` written as `(k_v·x2 + R_c·i)·i` (equal when nothing limits the
    /// current), plus the auxiliary load.
    #[inline]
    pub fn battery_power_w(&self, i_a: f64, x2_rad_s: f64) -> f64 {
        self.dynamics().battery_power_w(i_a, x2_rad_s)
    }

    /// Slope torque T_g = −m·g·dz/dx1 = −m·g·R_w·dz/ds (paper Eq. 3), N·m.
    #[inline]
    pub fn slope_torque_nm(&self, slope: f64) -> f64 {
        -self.mass_kg * math::G_MPS2 * self.wheel_radius_m * slope
    }

    /// Angular acceleration dx2/dt (paper Eq. 7) for motor current `i_a`, speed
    /// `x2_rad_s` and road slope `slope` (dz/ds), with the rest rule of the module docs.
    #[inline]
    pub fn accel_rad_s2(&self, i_a: f64, x2_rad_s: f64, slope: f64) -> f64 {
        self.dynamics().accel_rad_s2(i_a, x2_rad_s, slope)
    }

    /// One classical RK4 step of length `dt_s` with the voltage ramping linearly from
    /// `u0_v` to `u1_v` over the step (the piecewise-affine control of paper Eq. 20).
    #[inline]
    pub fn rk4_step(&self, profile: &Profile, st: &mut SimState, u0_v: f64, u1_v: f64, dt_s: f64) {
        self.dynamics().rk4_step(profile, st, u0_v, u1_v, dt_s);
    }

    /// Integrate over `[0, dt_s]` with `n_sub` equal RK4 sub-steps, voltage ramping
    /// from `u0_v` to `u1_v` (one edge of the A* graph, one segment of Eq. 20).
    ///
    /// `#[inline]`: the 100 Hz re-simulation calls this once per step, and when
    /// LLVM kept it out of line (it did after an unrelated change elsewhere in
    /// the crate) the re-simulations took 12 % more instructions.
    #[inline]
    pub fn advance(
        &self,
        profile: &Profile,
        st: &mut SimState,
        u0_v: f64,
        u1_v: f64,
        dt_s: f64,
        n_sub: usize,
    ) {
        let d = self.dynamics();
        let n = n_sub.max(1);
        let h = dt_s / n as f64;
        for j in 0..n {
            let ua = u0_v + (u1_v - u0_v) * (j as f64 / n as f64);
            let ub = u0_v + (u1_v - u0_v) * ((j + 1) as f64 / n as f64);
            d.rk4_step(profile, st, ua, ub, h);
        }
    }

    /// Steady cruise on the flat at `x2_rad_s`: the battery power that holds the speed, W,
    /// or `None` when the driver cannot hold it (limits or `u_max`).
    pub fn cruise_power_w(&self, x2_rad_s: f64) -> Option<f64> {
        let torque = -(self.friction_total_nm()
            + self.drag_coeff_nm_s2_per_rad2 * x2_rad_s * x2_rad_s
            - self.viscous_nm_s_per_rad * x2_rad_s);
        let i = torque / self.current_const_nm_per_a;
        let u = self.speed_const_v_s_per_rad * x2_rad_s + self.coil_resistance_ohm * i;
        if u > self.max_voltage_v || (self.current_a(u, x2_rad_s) - i).abs() > 1e-9 {
            return None;
        }
        Some(self.battery_power_w(i, x2_rad_s))
    }
}

/// The model's right-hand side (paper Eqs. 3–5, 7) with its constants folded: the
/// reciprocals of `R_c` and `J` and the slope-torque factor `m·g·R_w` computed once, so
/// an RK4 stage multiplies instead of dividing (the planner's edges and the 100 Hz
/// re-simulation spend most of their time here, on a chain of dependent operations
/// where a division costs several multiplications). Built by [`BikeModel::dynamics`];
/// [`BikeModel`]'s own methods delegate here, so there is one implementation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dynamics {
    kv: f64,
    ki: f64,
    rc: f64,
    inv_rc: f64,
    inv_j: f64,
    /// m·g·R_w: T_g = −mgr·dz/ds, N·m.
    mgr: f64,
    /// T_0 = T_R + T_f, N·m (≤ 0).
    t0: f64,
    alpha: f64,
    beta: f64,
    max_current_a: f64,
    max_motor_power_w: f64,
    assist_cutoff_rad_s: f64,
    aux_power_w: f64,
    wheel_radius_m: f64,
}

impl Dynamics {
    /// Fold the constants of `m`.
    #[inline]
    pub fn new(m: &BikeModel) -> Self {
        Self {
            kv: m.speed_const_v_s_per_rad,
            ki: m.current_const_nm_per_a,
            rc: m.coil_resistance_ohm,
            inv_rc: 1.0 / m.coil_resistance_ohm,
            inv_j: 1.0 / m.inertia_kg_m2,
            mgr: m.mass_kg * math::G_MPS2 * m.wheel_radius_m,
            t0: m.friction_total_nm(),
            alpha: m.drag_coeff_nm_s2_per_rad2,
            beta: m.viscous_nm_s_per_rad,
            max_current_a: m.max_current_a,
            max_motor_power_w: m.max_motor_power_w,
            assist_cutoff_rad_s: m.assist_cutoff_rad_s,
            aux_power_w: m.aux_power_w,
            wheel_radius_m: m.wheel_radius_m,
        }
    }

    /// Phase current (paper Eq. 4) with the driver's limits, A
    /// ([`BikeModel::current_a`]).
    #[inline]
    pub fn current_a(&self, u_v: f64, x2_rad_s: f64) -> f64 {
        let i = (u_v - self.kv * x2_rad_s) * self.inv_rc;
        let mut i_max = self.max_current_a;
        if x2_rad_s > self.assist_cutoff_rad_s {
            i_max = 0.0;
        } else if self.max_motor_power_w.is_finite() && x2_rad_s > 0.0 {
            i_max = i_max.min(self.max_motor_power_w / (self.ki * x2_rad_s));
        }
        if i > i_max {
            i_max
        } else if i < -self.max_current_a {
            -self.max_current_a
        } else {
            i
        }
    }

    /// Battery power (paper Eq. 5 plus the auxiliary load), W
    /// ([`BikeModel::battery_power_w`]).
    #[inline]
    pub fn battery_power_w(&self, i_a: f64, x2_rad_s: f64) -> f64 {
        (self.kv * x2_rad_s + self.rc * i_a) * i_a + self.aux_power_w
    }

    /// Angular acceleration (paper Eq. 7) with the rest rule, rad/s²
    /// ([`BikeModel::accel_rad_s2`]).
    #[inline]
    pub fn accel_rad_s2(&self, i_a: f64, x2_rad_s: f64, slope: f64) -> f64 {
        let drive = self.ki * i_a - self.mgr * slope;
        if x2_rad_s > 0.0 {
            (drive + self.t0 + self.alpha * x2_rad_s * x2_rad_s - self.beta * x2_rad_s) * self.inv_j
        } else {
            // At rest friction holds the bike up to |T_0|; it never rolls backwards.
            let net = drive + self.t0;
            if net > 0.0 { net * self.inv_j } else { 0.0 }
        }
    }

    /// Right-hand side of (x1, x2, energy) for voltage `u_v`.
    #[inline]
    pub fn rhs(&self, profile: &Profile, x1: f64, x2: f64, u_v: f64) -> (f64, f64, f64) {
        let x2 = if x2 > 0.0 { x2 } else { 0.0 };
        let slope = profile.slope(x1 * self.wheel_radius_m);
        let i = self.current_a(u_v, x2);
        (
            x2,
            self.accel_rad_s2(i, x2, slope),
            self.battery_power_w(i, x2),
        )
    }

    /// One classical RK4 step ([`BikeModel::rk4_step`]).
    #[inline]
    pub fn rk4_step(&self, profile: &Profile, st: &mut SimState, u0_v: f64, u1_v: f64, dt_s: f64) {
        let um = 0.5 * (u0_v + u1_v);
        let (a1, b1, c1) = self.rhs(profile, st.x1_rad, st.x2_rad_s, u0_v);
        let h2 = 0.5 * dt_s;
        let (a2, b2, c2) = self.rhs(profile, st.x1_rad + h2 * a1, st.x2_rad_s + h2 * b1, um);
        let (a3, b3, c3) = self.rhs(profile, st.x1_rad + h2 * a2, st.x2_rad_s + h2 * b2, um);
        let (a4, b4, c4) = self.rhs(
            profile,
            st.x1_rad + dt_s * a3,
            st.x2_rad_s + dt_s * b3,
            u1_v,
        );
        let k = dt_s / 6.0;
        st.x1_rad += k * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
        st.x2_rad_s += k * (b1 + 2.0 * b2 + 2.0 * b3 + b4);
        st.energy_j += k * (c1 + 2.0 * c2 + 2.0 * c3 + c4);
        if st.x2_rad_s < 0.0 {
            st.x2_rad_s = 0.0;
        }
        st.t_s += dt_s;
    }
}

/// Continuous state of a simulation: time, angle, speed and battery energy so far.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SimState {
    /// Time since the start, s.
    pub t_s: f64,
    /// Wheel angle x1, rad (s = R_w·x1).
    pub x1_rad: f64,
    /// Wheel speed x2, rad/s.
    pub x2_rad_s: f64,
    /// Net battery energy so far, J (regeneration negative).
    pub energy_j: f64,
}

/// A piecewise-affine voltage (paper Eq. 20): knots `t_s` (increasing, from 0) and
/// voltages `voltage_v`, linear in between.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Control {
    /// Knot times, s.
    pub t_s: alloc::vec::Vec<f64>,
    /// Voltage at each knot, V.
    pub voltage_v: alloc::vec::Vec<f64>,
}

impl Control {
    /// Constant voltage `u_v` over `[0, duration_s]`.
    pub fn constant(u_v: f64, duration_s: f64) -> Self {
        Self {
            t_s: alloc::vec![0.0, duration_s],
            voltage_v: alloc::vec![u_v, u_v],
        }
    }

    /// The same control with every voltage shifted by `du_v` and clamped to `[0, u_max_v]`.
    pub fn shifted(&self, du_v: f64, u_max_v: f64) -> Self {
        Self {
            t_s: self.t_s.clone(),
            voltage_v: self
                .voltage_v
                .iter()
                .map(|u| math::clamp(u + du_v, 0.0, u_max_v))
                .collect(),
        }
    }

    /// Voltage at time `t_s` (linear between knots, held beyond the ends).
    pub fn voltage_at(&self, t_s: f64) -> f64 {
        math::interp(&self.t_s, &self.voltage_v, t_s)
    }
}

/// Result of a fine re-simulation of a control.
#[derive(Debug, Clone, PartialEq)]
pub struct SimResult {
    /// State at the end of the control.
    pub end: SimState,
    /// Speed at each knot of the control, m/s.
    pub knot_speed_mps: alloc::vec::Vec<f64>,
}

/// Default step of the fine re-simulation, s (100 Hz, DESIGN.md's single-ride rate).
pub const FINE_DT_S: f64 = 0.01;

/// Re-simulate `control` from rest at s = 0 with fixed RK4 steps of at most `dt_s`
/// (each control segment is split into equal steps, so knots fall on steps).
pub fn simulate(model: &BikeModel, profile: &Profile, control: &Control, dt_s: f64) -> SimResult {
    let mut st = SimState::default();
    let n = control.t_s.len().min(control.voltage_v.len());
    let mut knot_speed_mps = alloc::vec::Vec::with_capacity(n);
    if n > 0 {
        knot_speed_mps.push(0.0);
    }
    for k in 1..n {
        let seg = control.t_s[k] - control.t_s[k - 1];
        if seg > 0.0 {
            let steps = libm::ceil(seg / dt_s).max(1.0) as usize;
            model.advance(
                profile,
                &mut st,
                control.voltage_v[k - 1],
                control.voltage_v[k],
                seg,
                steps,
            );
        }
        knot_speed_mps.push(st.x2_rad_s * model.wheel_radius_m);
    }
    SimResult {
        end: st,
        knot_speed_mps,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat() -> Profile {
        Profile::new(alloc::vec![0.0, 5000.0], alloc::vec![0.0, 0.0]).unwrap()
    }

    #[test]
    fn bike_at_rest_with_weak_motor_stays_put_uphill() {
        let m = BikeModel::paper();
        let hill = Profile::new(alloc::vec![0.0, 1000.0], alloc::vec![0.0, 100.0]).unwrap();
        let r = simulate(&m, &hill, &Control::constant(1.0, 20.0), FINE_DT_S);
        assert_eq!(r.end.x1_rad, 0.0);
        assert_eq!(r.end.x2_rad_s, 0.0);
        // Holding still costs exactly u²/R_c (paper Eq. 5 at x2 = 0).
        assert!((r.end.energy_j - 20.0).abs() < 1e-9, "{}", r.end.energy_j);
    }

    #[test]
    fn constant_voltage_reaches_the_flat_steady_speed() {
        // Steady state of Eq. 7: k_i (u - k_v x2)/R + T_0 + α x2² = 0.
        let m = BikeModel::paper();
        let u = 24.0;
        let r = simulate(&m, &flat(), &Control::constant(u, 400.0), FINE_DT_S);
        let x2 = r.end.x2_rad_s;
        let residual = m.current_const_nm_per_a * (u - m.speed_const_v_s_per_rad * x2)
            / m.coil_resistance_ohm
            + m.friction_total_nm()
            + m.drag_coeff_nm_s2_per_rad2 * x2 * x2;
        assert!(residual.abs() < 1e-6, "residual {residual} at {x2}");
    }

    #[test]
    fn energy_identity_holds_for_any_current() {
        // P_e = (k_v/k_i) T_em x2 + R i²  (see the module docs).
        let m = BikeModel::paper();
        for &(u, x2) in &[(0.0, 10.0), (10.0, 12.0), (40.0, 3.0), (18.75, 12.5)] {
            let i = m.current_a(u, x2);
            let lhs = m.battery_power_w(i, x2);
            let rhs =
                m.kv_over_ki() * m.current_const_nm_per_a * i * x2 + m.coil_resistance_ohm * i * i;
            assert!((lhs - rhs).abs() < 1e-9);
            assert!((lhs - u * (u - m.speed_const_v_s_per_rad * x2)).abs() < 1e-9);
        }
    }

    #[test]
    fn fleet_bike_respects_its_current_limit() {
        let m = BikeModel::from_bike_params(&BikeParams::default());
        m.validate().unwrap();
        assert_eq!(m.current_a(36.0, 0.0), 15.0);
        assert_eq!(m.current_a(0.0, 15.0), -15.0);
        // Above the cut-off the driver gives no motoring current.
        assert_eq!(m.current_a(36.0, 21.0), 0.0);
        // 250 W at 15 rad/s: 250 / (1.2 * 15) = 13.9 A.
        assert!((m.current_a(36.0, 15.0) - 250.0 / 18.0).abs() < 1e-12);
    }
}
