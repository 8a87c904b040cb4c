//! The cyclist: a speed-tracking controller that pedals or brakes, never both
//! (CS paper, Section III-D), with cadence, freewheel and fatigue.
//!
//! Each step the rider compares the trip's speed reference with the bike's
//! speed and asks for a total wheel torque
//! `T = r·(M·(a_ref + K_p·e + K_i∫e) + F_road(v, θ))` (feed-forward of the
//! reference acceleration and the road load, PI on the speed error e). Then:
//!
//! - `T > 0`: the rider pedals `T_c = T − T_m`, the part the motor did not
//!   give in the last step (a rider feels assistance as lighter pedals and
//!   regeneration as heavier ones), limited by the current maximum force
//!   F_max of the fatigue model, the rider type's peak power and the highest
//!   cadence. While the motor assists, the rider keeps pedalling at least
//!   lightly (an EPAC assists only a pedalling rider, and riders know it).
//! - `T` slightly negative (within the coasting band): the rider coasts.
//! - `T` more negative: the rider brakes by back-pedalling; the bike turns
//!   that into regenerative braking up to the motor's limits and the rider
//!   adds the friction brake for the rest ([`crate::plant::PlantInput::brake_demand_nm`]).
//!   A muscular bike regenerates nothing, so all its braking is friction.
//!
//! Gear (DESIGN.md): one fixed ratio of 2.1 wheel turns per crank turn, crank
//! 0.17 m; cadence = wheel speed/2.1 while the freewheel is engaged, which is
//! exactly while the rider pedals. Pedal force F_cyclist = crank torque/crank
//! length, with crank torque = 2.1 × wheel pedal torque.

use crate::error::{ParamError, check_range};
use crate::fatigue::{Fatigue, FatigueParams, FatigueSample};
use crate::math::{clamp, sqrt};
use crate::vehicle::{Grade, Vehicle};
use core::f64::consts::PI;
use serde::{Deserialize, Serialize};

/// Cadence reported while the rider back-pedals, rpm (its sign is the signal).
pub const BACK_PEDAL_CADENCE_RPM: f64 = -30.0;

/// The three rider types of the CS paper (Section III-C, V-A).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RiderType {
    /// Low fitness: gentle accelerations, low speeds.
    Sedentary,
    /// Average fitness.
    Fit,
    /// High fitness: hard accelerations, high speeds.
    Athletic,
}

impl RiderType {
    /// All types, in a fixed order.
    pub const ALL: [RiderType; 3] = [RiderType::Sedentary, RiderType::Fit, RiderType::Athletic];

    /// Lower-case name (`"fit"`), as on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            RiderType::Sedentary => "sedentary",
            RiderType::Fit => "fit",
            RiderType::Athletic => "athletic",
        }
    }

    /// Parse a lower-case name.
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "sedentary" => Some(RiderType::Sedentary),
            "fit" => Some(RiderType::Fit),
            "athletic" => Some(RiderType::Athletic),
            _ => None,
        }
    }
}

/// Parameters of one cyclist.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RiderParams {
    /// Fatigue model parameters (Eqs. 1–3).
    pub fatigue: FatigueParams,
    /// Peak pedalling power the rider can give, W.
    pub max_power_w: f64,
    /// Hardest deceleration the rider asks for, m/s².
    pub max_brake_decel_mps2: f64,
    /// Deceleration demand below which the rider coasts rather than brakes, m/s².
    pub coast_band_mps2: f64,
    /// Proportional gain of the speed loop, 1/s.
    pub speed_gain_per_s: f64,
    /// Integral gain of the speed loop, 1/s².
    pub speed_integral_gain_per_s2: f64,
    /// Crank length, m.
    pub crank_length_m: f64,
    /// Wheel turns per crank turn.
    pub gear_ratio: f64,
    /// Highest cadence at which the rider still pedals, rpm.
    pub max_cadence_rpm: f64,
    /// Lightest crank torque the rider keeps while the motor assists, N·m.
    pub min_assisted_crank_torque_nm: f64,
}

impl RiderParams {
    /// Nominal parameters of a rider type.
    ///
    /// Fatigue: CS paper Section V-A (fit MVC 1000 N, k 0.0153/s, R 0.0063/s;
    /// athletic 1200 N, 0.0169, 0.0056; sedentary 800 N, 0.0192, 0.0047).
    /// Peak power (ours, the paper gives none): 250/400/600 W, typical
    /// short-effort outputs of untrained, recreational and trained riders.
    /// Braking: 2.5/3.0/3.5 m/s² at most (a city bike's comfortable hard stop).
    pub fn for_type(t: RiderType) -> Self {
        let (fatigue, max_power_w, max_brake) = match t {
            RiderType::Sedentary => (
                FatigueParams {
                    mvc_n: 800.0,
                    k_per_s: 0.0192,
                    r_per_s: 0.0047,
                },
                250.0,
                2.5,
            ),
            RiderType::Fit => (
                FatigueParams {
                    mvc_n: 1000.0,
                    k_per_s: 0.0153,
                    r_per_s: 0.0063,
                },
                400.0,
                3.0,
            ),
            RiderType::Athletic => (
                FatigueParams {
                    mvc_n: 1200.0,
                    k_per_s: 0.0169,
                    r_per_s: 0.0056,
                },
                600.0,
                3.5,
            ),
        };
        Self {
            fatigue,
            max_power_w,
            max_brake_decel_mps2: max_brake,
            coast_band_mps2: 0.15,
            speed_gain_per_s: 1.0,
            speed_integral_gain_per_s2: 0.1,
            crank_length_m: 0.17,
            gear_ratio: 2.1,
            max_cadence_rpm: 130.0,
            min_assisted_crank_torque_nm: 2.0,
        }
    }

    /// Reject non-physical values.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.fatigue.validate()?;
        check_range("rider.max_power_w", self.max_power_w, 10.0, 3000.0)?;
        check_range(
            "rider.max_brake_decel_mps2",
            self.max_brake_decel_mps2,
            0.1,
            10.0,
        )?;
        check_range("rider.coast_band_mps2", self.coast_band_mps2, 0.0, 2.0)?;
        check_range("rider.speed_gain_per_s", self.speed_gain_per_s, 0.01, 20.0)?;
        check_range(
            "rider.speed_integral_gain_per_s2",
            self.speed_integral_gain_per_s2,
            0.0,
            20.0,
        )?;
        check_range("rider.crank_length_m", self.crank_length_m, 0.1, 0.25)?;
        check_range("rider.gear_ratio", self.gear_ratio, 0.5, 6.0)?;
        check_range("rider.max_cadence_rpm", self.max_cadence_rpm, 30.0, 189.0)?;
        check_range(
            "rider.min_assisted_crank_torque_nm",
            self.min_assisted_crank_torque_nm,
            0.0,
            50.0,
        )
    }
}

/// What the rider sees and feels in one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CyclistInput {
    /// Speed reference of the trip, m/s.
    pub speed_ref_mps: f64,
    /// Acceleration of the reference (feed-forward), m/s².
    pub accel_ref_mps2: f64,
    /// Road slope, rad.
    pub slope_rad: f64,
    /// Bike speed, m/s.
    pub speed_mps: f64,
    /// Motor torque at the wheel applied in the last step, N·m.
    pub motor_torque_nm: f64,
}

/// What the rider does in one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CyclistOutput {
    /// Pedal torque at the wheel T_c, N·m (≥ 0).
    pub pedal_torque_nm: f64,
    /// Torque on the cranks, N·m (≥ 0): `gear_ratio·T_c`.
    pub crank_torque_nm: f64,
    /// Pedal force F_cyclist, N.
    pub pedal_force_n: f64,
    /// Total braking demand at the wheel, N·m (≤ 0).
    pub brake_demand_nm: f64,
    /// Cadence, rpm (negative while back-pedalling).
    pub cadence_rpm: f64,
    /// Whether the freewheel is engaged (the rider is driving the wheel).
    pub freewheel_engaged: bool,
    /// Whether the rider back-pedals (asks for braking).
    pub back_pedalling: bool,
    /// The rider hit a limit (force, power or cadence) and could not give what the loop asked.
    pub saturated: bool,
    /// The fatigue state after this step.
    pub fatigue: FatigueSample,
}

/// A speed-tracking cyclist with fatigue.
#[derive(Debug, Clone)]
pub struct Cyclist {
    /// Parameters.
    pub params: RiderParams,
    fatigue: Fatigue,
    integral_m: f64,
    grade: Grade,
}

impl Cyclist {
    /// A rested cyclist; parameters are validated.
    pub fn new(params: RiderParams) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(Self {
            params,
            fatigue: Fatigue::rested(params.fatigue),
            integral_m: 0.0,
            grade: Grade::default(),
        })
    }

    /// Wheel cadence in rpm for a ground speed on a wheel of radius `r`.
    pub fn cadence_for_speed_rpm(&self, speed_mps: f64, wheel_radius_m: f64) -> f64 {
        speed_mps / wheel_radius_m * 60.0 / (2.0 * PI) / self.params.gear_ratio
    }

    /// One step of `dt_s` seconds on the bike `vehicle`.
    pub fn step(&mut self, input: &CyclistInput, vehicle: &Vehicle, dt_s: f64) -> CyclistOutput {
        let p = self.params;
        let m = vehicle.params.mass_kg;
        let r = vehicle.params.wheel_radius_m;
        let v = if input.speed_mps.is_finite() {
            input.speed_mps.max(0.0)
        } else {
            0.0
        };
        let v_ref = if input.speed_ref_mps.is_finite() {
            input.speed_ref_mps.max(0.0)
        } else {
            0.0
        };
        let a_ref = if input.accel_ref_mps2.is_finite() {
            input.accel_ref_mps2
        } else {
            0.0
        };
        let slope = if input.slope_rad.is_finite() {
            input.slope_rad
        } else {
            0.0
        };
        let t_m = if input.motor_torque_nm.is_finite() {
            input.motor_torque_nm
        } else {
            0.0
        };
        let mut out = CyclistOutput::default();

        if v_ref <= 0.01 && v <= 0.01 {
            // Standing: hold the bike with the brake, no pedalling, reset the loop.
            self.integral_m = 0.0;
            out.brake_demand_nm = -p.max_brake_decel_mps2 * m * r;
            out.fatigue = self.fatigue.step(0.0, 0.0, dt_s);
            return out;
        }

        let error = v_ref - v;
        let a_des =
            a_ref + p.speed_gain_per_s * error + p.speed_integral_gain_per_s2 * self.integral_m;
        self.grade = self.grade.update(slope);
        let torque_demand = r * (m * a_des + vehicle.road_load_on(v, &self.grade));
        let wheel_cadence = self.cadence_for_speed_rpm(v, r);
        let omega_wheel = v / r;

        let mut saturated = false;
        if torque_demand > 0.0 {
            let mut t_c = torque_demand - t_m;
            if t_m > 0.0 {
                t_c = t_c.max(p.min_assisted_crank_torque_nm / p.gear_ratio);
            }
            if t_c > 0.0 && wheel_cadence <= p.max_cadence_rpm {
                // Force limit from fatigue: crank torque ≤ F_max·l.
                let f_max = self.fatigue.f_max_n();
                let t_force = f_max * p.crank_length_m / p.gear_ratio;
                let t_power = if omega_wheel > 0.0 {
                    p.max_power_w / omega_wheel
                } else {
                    f64::INFINITY
                };
                let limit = t_force.min(t_power);
                if t_c > limit {
                    t_c = limit;
                    saturated = true;
                }
                out.pedal_torque_nm = t_c;
                out.crank_torque_nm = t_c * p.gear_ratio;
                out.pedal_force_n = out.crank_torque_nm / p.crank_length_m;
                out.cadence_rpm = wheel_cadence;
                out.freewheel_engaged = true;
            } else if t_c > 0.0 {
                saturated = true; // spun out
            }
        } else if torque_demand < -p.coast_band_mps2 * m * r {
            out.brake_demand_nm = torque_demand.max(-p.max_brake_decel_mps2 * m * r);
            out.back_pedalling = true;
            out.cadence_rpm = BACK_PEDAL_CADENCE_RPM;
        }
        out.saturated = saturated;

        // Integrate the speed error unless the rider is at a limit in the
        // direction of the error (anti-windup), and keep it bounded.
        if !(saturated && error > 0.0) {
            self.integral_m = clamp(self.integral_m + error * dt_s, -20.0, 20.0);
        }
        out.fatigue = self
            .fatigue
            .step(out.pedal_force_n, out.cadence_rpm.max(0.0), dt_s);
        out
    }
}

/// Running mean and variance (Welford), used for var(T_c) and the RMS error.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunningStats {
    n: u64,
    mean: f64,
    m2: f64,
}

impl RunningStats {
    /// Add a sample.
    pub fn push(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }
    /// Number of samples.
    pub fn count(&self) -> u64 {
        self.n
    }
    /// Mean (0 when empty).
    pub fn mean(&self) -> f64 {
        self.mean
    }
    /// Population variance (0 when empty).
    pub fn variance(&self) -> f64 {
        if self.n == 0 {
            0.0
        } else {
            self.m2 / self.n as f64
        }
    }
    /// Root mean square of the samples.
    pub fn rms(&self) -> f64 {
        sqrt(self.variance() + self.mean * self.mean)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::VehicleParams;

    fn vehicle() -> Vehicle {
        Vehicle {
            params: VehicleParams::default(),
        }
    }

    #[test]
    fn pedals_or_brakes_never_both() {
        let mut c = Cyclist::new(RiderParams::for_type(RiderType::Fit)).unwrap();
        let veh = vehicle();
        for (v_ref, v) in [(5.0, 3.0), (3.0, 5.0), (5.0, 5.0), (0.0, 4.0)] {
            let o = c.step(
                &CyclistInput {
                    speed_ref_mps: v_ref,
                    speed_mps: v,
                    ..Default::default()
                },
                &veh,
                0.01,
            );
            assert!(
                o.pedal_torque_nm == 0.0 || o.brake_demand_nm == 0.0,
                "{o:?}"
            );
            assert_eq!(o.freewheel_engaged, o.pedal_torque_nm > 0.0);
        }
    }

    #[test]
    fn assistance_lightens_the_pedals() {
        let veh = vehicle();
        let input = CyclistInput {
            speed_ref_mps: 5.0,
            accel_ref_mps2: 0.5,
            speed_mps: 5.0,
            ..Default::default()
        };
        let mut a = Cyclist::new(RiderParams::for_type(RiderType::Fit)).unwrap();
        let mut b = a.clone();
        let plain = a.step(&input, &veh, 0.01);
        let assisted = b.step(
            &CyclistInput {
                motor_torque_nm: 10.0,
                ..input
            },
            &veh,
            0.01,
        );
        assert!((plain.pedal_torque_nm - assisted.pedal_torque_nm - 10.0).abs() < 1e-9);
    }

    #[test]
    fn cadence_follows_the_wheel_through_the_gear() {
        let c = Cyclist::new(RiderParams::for_type(RiderType::Fit)).unwrap();
        // 20 km/h on a 0.35 m wheel: 151.6 rpm at the wheel, 72.18 rpm at the cranks.
        let cad = c.cadence_for_speed_rpm(20.0 / 3.6, 0.35);
        assert!((cad - 72.18).abs() < 0.01, "{cad}");
    }

    #[test]
    fn running_stats_match_the_textbook() {
        let mut s = RunningStats::default();
        for x in [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0] {
            s.push(x);
        }
        assert_eq!(s.mean(), 5.0);
        assert_eq!(s.variance(), 4.0);
    }
}
