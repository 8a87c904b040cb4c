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

/// A plain cadence-sensor pedelec ("eco" mode of a commercial e-bike): a
/// fixed assistance current while the rider pedals below the cut-off speed,
/// no regeneration. It does not sustain charge; the fleet comparison runs it
/// to show what the EMS is for.
#[derive(Debug, Clone, Copy)]
pub struct ConventionalAssist {
    /// Assistance current while pedalling, A.
    pub current_a: f64,
    /// Below this SoC the bike gives no assistance (the sharing box's reserve).
    pub reserve_soc: f64,
    /// Speed above which assistance stops, m/s.
    pub cutoff_mps: f64,
}

impl ConventionalAssist {
    /// 3 A (≈60 W at the wheel at 20 km/h) on the given bike.
    pub fn new(params: crate::params::BikeParams) -> Self {
        Self {
            current_a: 3.0,
            reserve_soc: params.battery.reserve_soc,
            cutoff_mps: params.motor.assist_cutoff_mps,
        }
    }
}

impl MotorController for ConventionalAssist {
    fn step(&mut self, s: &Sensors, _dt_s: f64) -> MotorCommand {
        let pedalling = s.cadence_rpm > 0.0;
        let allowed = s.soc > self.reserve_soc && s.speed_mps < self.cutoff_mps;
        MotorCommand {
            current_a: if pedalling && allowed {
                self.current_a
            } else {
                0.0
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conventional_assist_helps_only_a_pedalling_rider_with_charge_left() {
        let mut c = ConventionalAssist::new(crate::params::BikeParams::default());
        let mut s = Sensors {
            speed_mps: 4.0,
            cadence_rpm: 60.0,
            soc: 0.5,
            ..Sensors::default()
        };
        assert_eq!(c.step(&s, 0.1).current_a, 3.0);
        s.cadence_rpm = -30.0;
        assert_eq!(c.step(&s, 0.1).current_a, 0.0);
        s.cadence_rpm = 60.0;
        s.soc = 0.02;
        assert_eq!(c.step(&s, 0.1).current_a, 0.0);
        s.soc = f64::NAN;
        assert_eq!(c.step(&s, 0.1).current_a, 0.0);
    }
}
