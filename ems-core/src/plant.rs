//! The bike as a plant: vehicle dynamics + hub motor and driver + battery +
//! electrical loads, integrated with a fixed step (default 100 Hz).
//!
//! One [`Plant::step`] takes the rider's pedal torque and braking demand and
//! the controller's motor-current command, applies the driver's limits and
//! the battery's state, splits braking between regeneration and the friction
//! brake, and integrates. It never allocates and never produces NaN from
//! finite inputs (a non-finite input is replaced by its safe value and
//! flagged).

use crate::battery::Battery;
use crate::controller::Sensors;
use crate::error::ParamError;
use crate::motor::{Motor, MotorLimits};
use crate::params::BikeParams;
use crate::vehicle::{Grade, Vehicle};

/// Default integration rate, Hz (DESIGN.md: single-ride experiments at 100 Hz).
pub const DEFAULT_RATE_HZ: f64 = 100.0;

/// Inputs of one plant step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantInput {
    /// Rider's pedal torque at the wheel T_c, N·m (≥ 0).
    pub pedal_torque_nm: f64,
    /// Rider's total braking demand at the wheel, N·m (≤ 0). Regeneration
    /// counts towards it; the friction brake supplies the rest (the rider
    /// squeezes the lever just as much as the motor leaves to do).
    pub brake_demand_nm: f64,
    /// Controller's motor current command, A.
    pub motor_current_a: f64,
    /// Road slope, rad (positive uphill).
    pub slope_rad: f64,
    /// Pedalling cadence the rider produces, rpm (passed to the sensors).
    pub cadence_rpm: f64,
    /// Whether the bike is rented (riding load) or idle (idle load).
    pub riding: bool,
}

/// Flags raised during a step: limits and saturations, reported not hidden.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PlantFlags {
    /// Which motor limits acted.
    pub motor: MotorLimits,
    /// The battery ran empty (assistance cut).
    pub battery_empty: bool,
    /// The battery is full (charge cut).
    pub battery_full: bool,
    /// A non-finite rider or slope input was replaced by zero.
    pub invalid_input: bool,
    /// The bike is at rest.
    pub at_rest: bool,
}

/// Outputs of one plant step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlantOutput {
    /// Speed at the end of the step, m/s.
    pub speed_mps: f64,
    /// Mean acceleration over the step, m/s².
    pub acceleration_mps2: f64,
    /// Motor current applied after the limits, A.
    pub motor_current_a: f64,
    /// Motor torque at the wheel, N·m.
    pub motor_torque_nm: f64,
    /// Mechanical motor power at the wheel, W.
    pub motor_power_w: f64,
    /// Friction brake torque applied, N·m (≤ 0).
    pub friction_brake_nm: f64,
    /// Pedal torque applied, N·m.
    pub pedal_torque_nm: f64,
    /// Battery power including loads, W (positive discharging).
    pub battery_power_w: f64,
    /// Battery current including loads, A.
    pub battery_current_a: f64,
    /// State of charge after the step.
    pub soc: f64,
    /// Distance covered in this step, m.
    pub distance_m: f64,
    /// What was limited or saturated.
    pub flags: PlantFlags,
}

/// The integrated plant.
#[derive(Debug, Clone)]
pub struct Plant {
    /// Full parameter set.
    pub params: BikeParams,
    /// Longitudinal model.
    pub vehicle: Vehicle,
    /// Motor and driver.
    pub motor: Motor,
    /// Battery.
    pub battery: Battery,
    speed_mps: f64,
    last: PlantOutput,
    last_slope_rad: f64,
    last_cadence_rpm: f64,
    grade: Grade,
}

impl Plant {
    /// A plant at rest with the battery at `soc`. Parameters are validated.
    pub fn new(params: BikeParams, soc: f64) -> Result<Self, ParamError> {
        params.validate()?;
        crate::error::check_range("plant.soc", soc, 0.0, 1.0)?;
        Ok(Self {
            params,
            vehicle: Vehicle {
                params: params.vehicle,
            },
            motor: Motor::new(params.motor, params.vehicle.wheel_radius_m),
            battery: Battery::new(params.battery, soc),
            speed_mps: 0.0,
            last: PlantOutput {
                soc,
                ..PlantOutput::default()
            },
            last_slope_rad: 0.0,
            last_cadence_rpm: 0.0,
            grade: Grade::default(),
        })
    }

    /// Current speed, m/s.
    pub fn speed_mps(&self) -> f64 {
        self.speed_mps
    }

    /// Current state of charge.
    pub fn soc(&self) -> f64 {
        self.battery.soc()
    }

    /// The output of the last step.
    pub fn last(&self) -> &PlantOutput {
        &self.last
    }

    /// What the bike's sensors read now (ideal sensors; fault injection is
    /// the caller's business).
    pub fn sensors(&self) -> Sensors {
        Sensors {
            speed_mps: self.speed_mps,
            cadence_rpm: self.last_cadence_rpm,
            slope_rad: self.last_slope_rad,
            soc: self.battery.soc(),
            battery_current_a: self.last.battery_current_a,
            battery_power_w: self.last.battery_power_w,
        }
    }

    /// Advance the plant by `dt_s` seconds.
    pub fn step(&mut self, input: &PlantInput, dt_s: f64) -> PlantOutput {
        let mut flags = PlantFlags::default();
        let finite_or_zero = |x: f64, flags: &mut PlantFlags| {
            if x.is_finite() {
                x
            } else {
                flags.invalid_input = true;
                0.0
            }
        };
        let pedal = finite_or_zero(input.pedal_torque_nm, &mut flags).max(0.0);
        let brake_demand = finite_or_zero(input.brake_demand_nm, &mut flags).min(0.0);
        let slope = finite_or_zero(input.slope_rad, &mut flags);
        let v = self.speed_mps;

        // Driver and EPAC limits, then the battery's state.
        let (mut current, motor_flags) = self.motor.limit_current(input.motor_current_a, v);
        flags.motor = motor_flags;
        if current > 0.0 && self.battery.soc() <= 0.0 {
            current = 0.0;
            flags.battery_empty = true;
        }
        if current < 0.0 && self.battery.soc() >= 1.0 {
            current = 0.0;
            flags.battery_full = true;
        }
        // A motor at rest cannot regenerate (no back-EMF) and must not drive backwards.
        if v <= 0.0 && current < 0.0 {
            current = 0.0;
        }
        let motor_torque = self.motor.torque_nm(current);

        // Braking split: regeneration counts towards the rider's demand.
        let regen_torque = motor_torque.min(0.0);
        let friction = if brake_demand < 0.0 {
            (brake_demand - regen_torque).min(0.0)
        } else {
            0.0
        };

        self.grade = self.grade.update(slope);
        let step = self
            .vehicle
            .step_on(v, &self.grade, pedal + motor_torque, friction, dt_s);
        flags.at_rest = step.at_rest;

        // Energy over the step at the mean speed (trapezoid on speed).
        let v_mean = 0.5 * (v + step.speed_mps);
        let load_w = if input.riding {
            self.params.loads.riding_w
        } else {
            self.params.loads.idle_w
        };
        let motor_batt_w = self.motor.battery_power_w(current, v_mean);
        let batt = self.battery.step(motor_batt_w + load_w, dt_s);
        flags.battery_empty |= batt.empty;
        flags.battery_full |= batt.full;

        self.speed_mps = step.speed_mps;
        self.last_slope_rad = slope;
        self.last_cadence_rpm = if input.cadence_rpm.is_finite() {
            input.cadence_rpm
        } else {
            0.0
        };
        self.last = PlantOutput {
            speed_mps: step.speed_mps,
            acceleration_mps2: step.acceleration_mps2,
            motor_current_a: current,
            motor_torque_nm: motor_torque,
            motor_power_w: motor_torque * v_mean / self.params.vehicle.wheel_radius_m,
            friction_brake_nm: friction,
            pedal_torque_nm: pedal,
            battery_power_w: batt.power_w,
            battery_current_a: batt.current_a,
            soc: batt.soc,
            distance_m: v_mean * dt_s,
            flags,
        };
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::kmh_to_mps;

    #[test]
    fn idle_bike_drains_0_3_w() {
        let mut p = Plant::new(BikeParams::default(), 0.6).unwrap();
        let input = PlantInput::default();
        for _ in 0..3600 {
            p.step(&input, 1.0);
        }
        // 0.3 Wh out of 160 Wh in one hour.
        assert!((p.soc() - (0.6 - 0.3 / 160.0)).abs() < 1e-9, "{}", p.soc());
    }

    #[test]
    fn motor_cannot_assist_from_an_empty_battery() {
        let mut p = Plant::new(BikeParams::default(), 0.0).unwrap();
        let out = p.step(
            &PlantInput {
                motor_current_a: 10.0,
                riding: true,
                ..PlantInput::default()
            },
            0.01,
        );
        assert_eq!(out.motor_current_a, 0.0);
        assert!(out.flags.battery_empty);
        assert_eq!(out.soc, 0.0);
    }

    #[test]
    fn regeneration_counts_towards_the_braking_demand() {
        let mut p = Plant::new(BikeParams::default(), 0.6).unwrap();
        p.speed_mps = kmh_to_mps(20.0);
        let out = p.step(
            &PlantInput {
                brake_demand_nm: -20.0,
                motor_current_a: -5.0,
                riding: true,
                ..PlantInput::default()
            },
            0.01,
        );
        assert!((out.motor_torque_nm + 6.0).abs() < 1e-12);
        assert!((out.friction_brake_nm + 14.0).abs() < 1e-12);
        assert!(out.battery_power_w < 0.0, "regeneration charges: {out:?}");
    }
}
