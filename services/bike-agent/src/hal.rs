//! The hardware the controller runtime talks to, as traits, and a simulated
//! bike that implements them with the ems-core plant, cyclist and trip.
//!
//! A real bike implements [`SensorBus`] over its speed sensor, cadence
//! sensor, IMU and BMS, [`MotorDriver`] over the motor controller's current
//! set-point, and [`ControlClock`] over a hardware timer. The simulated bike
//! implements the clock by advancing its physics one step.
//!
//! A series-hybrid (chainless) bike has other sensors and actuators:
//! [`SeriesSensorBus`] and [`GeneratorDriver`]; its simulation is
//! [`crate::series_bike::SimulatedSeriesBike`].

use ems_core::battery::Battery;
use ems_core::controller::{MotorCommand, Sensors};
use ems_core::error::ParamError;
use ems_core::params::BikeParams;
use ems_core::ride::{RideConfig, RideSim, RideSummary};
use ems_core::series::system::SeriesRideSensors;

/// Reads the bike's sensors.
pub trait SensorBus {
    /// The latest sample of every sensor.
    fn read(&mut self) -> Sensors;
}

/// Commands the motor driver.
pub trait MotorDriver {
    /// Apply a current set-point until the next command.
    fn apply(&mut self, command: MotorCommand);
}

/// Reads a series-hybrid bike's sensors: the BMS's SoC, the traction motor
/// power the speed regulator asks for, the heart-rate monitor, the odometer.
pub trait SeriesSensorBus {
    /// The latest sample of every sensor.
    fn read_series(&mut self) -> SeriesRideSensors;
}

/// Commands a series-hybrid bike's pedal generator: the electrical power
/// P_g asked of the cyclist (shown on the display and regulated by the
/// generator's ECU, series paper Section 2); the battery makes up the rest.
pub trait GeneratorDriver {
    /// Apply a generated-power set-point, W, until the next command.
    fn apply_gen_power(&mut self, gen_power_w: f64);
}

/// Paces the control loop.
pub trait ControlClock {
    /// Block until the next control tick; false when the ride is over (the
    /// rider locked the bike).
    fn wait_tick(&mut self) -> bool;
    /// The control period, s.
    fn period_s(&self) -> f64;
}

/// A bike whose physics is simulated: rides on [`RideSim`], idles on a
/// Coulomb-counting battery draining the idle load.
#[derive(Debug, Clone)]
pub struct SimulatedBike {
    params: BikeParams,
    battery: Battery,
    ride: Option<RideSim>,
    command: MotorCommand,
}

impl SimulatedBike {
    /// A parked bike at `soc`.
    pub fn new(params: BikeParams, soc: f64) -> Result<Self, ParamError> {
        params.validate()?;
        ems_core::error::check_range("bike.soc", soc, 0.0, 1.0)?;
        Ok(Self {
            params,
            battery: Battery::new(params.battery, soc),
            ride: None,
            command: MotorCommand::default(),
        })
    }

    /// State of charge now.
    pub fn soc(&self) -> f64 {
        match &self.ride {
            Some(r) => r.plant().soc(),
            None => self.battery.soc(),
        }
    }

    /// The bike's parameters.
    pub fn params(&self) -> &BikeParams {
        &self.params
    }

    /// Start a ride: `cfg.bike` and `cfg.soc_start` are taken from this bike.
    pub fn start_ride(&mut self, mut cfg: RideConfig) -> Result<(), ParamError> {
        cfg.bike = self.params;
        cfg.soc_start = self.battery.soc();
        self.ride = Some(RideSim::new(&cfg)?);
        self.command = MotorCommand::default();
        Ok(())
    }

    /// Whether a ride is under way.
    pub fn riding(&self) -> bool {
        self.ride.is_some()
    }

    /// End the ride (the rider locked the bike) and return its totals.
    pub fn finish_ride(&mut self) -> Option<RideSummary> {
        let ride = self.ride.take()?;
        let summary = ride.summary();
        self.battery = Battery::new(self.params.battery, summary.soc_end);
        Some(summary)
    }

    /// Stand idle for `dt_s` seconds, drawing the idle load.
    pub fn idle(&mut self, dt_s: f64) {
        if self.ride.is_none() && dt_s > 0.0 {
            self.battery.step(self.params.loads.idle_w, dt_s);
        }
    }
}

impl SensorBus for SimulatedBike {
    fn read(&mut self) -> Sensors {
        match &self.ride {
            Some(r) => r.sensors(),
            None => Sensors {
                soc: self.battery.soc(),
                ..Sensors::default()
            },
        }
    }
}

impl MotorDriver for SimulatedBike {
    fn apply(&mut self, command: MotorCommand) {
        self.command = command;
    }
}

impl ControlClock for SimulatedBike {
    fn wait_tick(&mut self) -> bool {
        let Some(ride) = self.ride.as_mut() else {
            return false;
        };
        // The step's record is not kept: copying it at every tick cost more
        // than the rest of the bike's bookkeeping, and nothing reads it (the
        // ride's totals are in the summary, the controller's in its status).
        let _ = ride.step(self.command);
        !ride.is_finished()
    }

    fn period_s(&self) -> f64 {
        self.ride.as_ref().map(|r| r.dt_s()).unwrap_or(0.1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ems_core::rider::RiderType;

    #[test]
    fn idle_drains_the_idle_load() {
        let mut b = SimulatedBike::new(BikeParams::default(), 0.6).unwrap();
        b.idle(86_400.0);
        // 0.3 W for a day: 7.2 Wh of 160 Wh = 4.5 % of charge.
        assert!((b.soc() - (0.6 - 0.045)).abs() < 1e-9, "{}", b.soc());
    }

    #[test]
    fn a_ride_starts_from_the_bikes_charge_and_leaves_it_there() {
        let mut b = SimulatedBike::new(BikeParams::default(), 0.7).unwrap();
        b.start_ride(RideConfig::new(RiderType::Fit, 120.0, 1))
            .unwrap();
        let mut n = 0;
        while b.wait_tick() {
            n += 1;
        }
        let s = b.finish_ride().unwrap();
        assert_eq!(s.soc_start, 0.7);
        assert!(n > 1000);
        assert_eq!(b.soc(), s.soc_end);
        assert!(!b.riding());
    }
}
