//! The interface between the bike's sensors, a motor controller and the motor driver.
//!
//! The bike has no pedal-torque sensor (CS paper, Section II): a controller
//! sees wheel speed, pedalling cadence, the IMU's slope estimate and the
//! BMS's state of charge and battery current. It answers with a motor
//! current set-point. [`NoAssist`] is the muscular bike.

use serde::{Deserialize, Serialize};

/// One sample of the bike's sensors, as the controller sees them. Any field
/// may be corrupted (NaN, spikes, dropped samples): controllers must cope.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Sensors {
    /// Wheel (and hub motor) speed expressed as ground speed, m/s.
    pub speed_mps: f64,
    /// Pedalling cadence, rpm; negative while the rider back-pedals, 0 when the cranks stand still.
    pub cadence_rpm: f64,
    /// Estimated road slope, rad (positive uphill).
    pub slope_rad: f64,
    /// State of charge estimated by the BMS, fraction 0..1.
    pub soc: f64,
    /// Battery current, A (positive discharging).
    pub battery_current_a: f64,
    /// Battery power, W (positive discharging).
    pub battery_power_w: f64,
}

/// What a controller asks of the motor driver.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MotorCommand {
    /// Motor (phase) current set-point, A: positive assists, negative regenerates.
    pub current_a: f64,
}

/// A motor controller: called once per control step with the latest sensors.
///
/// `step` must not allocate and must not panic whatever the sensor values.
pub trait MotorController {
    /// Compute the motor command for this step of `dt_s` seconds.
    fn step(&mut self, sensors: &Sensors, dt_s: f64) -> MotorCommand;
}

/// The muscular bike: the motor never acts (the loads still drain the battery).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoAssist;

impl MotorController for NoAssist {
    fn step(&mut self, _sensors: &Sensors, _dt_s: f64) -> MotorCommand {
        MotorCommand { current_a: 0.0 }
    }
}
