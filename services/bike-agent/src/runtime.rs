//! The controller runtime: read sensors, run the controller, command the
//! motor, wait for the next tick, until the ride ends.
//!
//! The loop is the same for a real bike (timer-paced) and the simulated one
//! (physics-paced); nothing in it needs the network, so an unreachable
//! server changes nothing for the rider.

use crate::hal::{ControlClock, GeneratorDriver, MotorDriver, SensorBus, SeriesSensorBus};
use ems_core::controller::MotorController;
use ems_core::series::system::SeriesEms;

/// What the runtime counted over a ride.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RuntimeStats {
    /// Control ticks run.
    pub ticks: u64,
    /// Ticks whose command was not finite (replaced by zero current).
    pub invalid_commands: u64,
}

/// Run `controller` on `bike` until the ride ends.
pub fn run_ride<C, B>(controller: &mut C, bike: &mut B) -> RuntimeStats
where
    C: MotorController + ?Sized,
    B: SensorBus + MotorDriver + ControlClock,
{
    let mut stats = RuntimeStats::default();
    let dt = bike.period_s();
    loop {
        let sensors = bike.read();
        let mut command = controller.step(&sensors, dt);
        if !command.current_a.is_finite() {
            // The driver would refuse it too; count it so it shows in telemetry.
            command.current_a = 0.0;
            stats.invalid_commands += 1;
        }
        bike.apply(command);
        stats.ticks += 1;
        if !bike.wait_tick() {
            break;
        }
    }
    stats
}

/// Run the series bike's EMS on `bike` until the ride ends: read the
/// sensors, ask π_s for the power split, set the generator's P_g (the battery
/// makes up the rest of the motor's power), wait for the next tick.
pub fn run_series_ride<B>(ems: &mut SeriesEms, bike: &mut B) -> RuntimeStats
where
    B: SeriesSensorBus + GeneratorDriver + ControlClock,
{
    let mut stats = RuntimeStats::default();
    let dt = bike.period_s();
    loop {
        let sensors = bike.read_series();
        let mut gen_power_w = ems.step(&sensors, dt).command.gen_power_w;
        if !gen_power_w.is_finite() {
            // π_s never gives one; counted in case it does.
            gen_power_w = 0.0;
            stats.invalid_commands += 1;
        }
        bike.apply_gen_power(gen_power_w);
        stats.ticks += 1;
        if !bike.wait_tick() {
            break;
        }
    }
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hal::SimulatedBike;
    use ems_core::controller::{MotorCommand, NoAssist, Sensors};
    use ems_core::params::BikeParams;
    use ems_core::ride::{RideConfig, simulate_ride};
    use ems_core::rider::RiderType;

    /// A controller that assists with 3 A while the rider pedals.
    struct Steady;
    impl MotorController for Steady {
        fn step(&mut self, s: &Sensors, _dt: f64) -> MotorCommand {
            MotorCommand {
                current_a: if s.cadence_rpm > 0.0 { 3.0 } else { 0.0 },
            }
        }
    }

    #[test]
    fn the_runtime_gives_the_same_ride_as_the_library_loop() {
        let cfg = RideConfig::new(RiderType::Athletic, 300.0, 9);
        for controller in [&mut Steady as &mut dyn MotorController, &mut NoAssist] {
            let mut bike = SimulatedBike::new(BikeParams::default(), 0.6).unwrap();
            bike.start_ride(cfg).unwrap();
            let stats = run_ride(controller, &mut bike);
            let via_runtime = bike.finish_ride().unwrap();
            let direct = simulate_ride(&cfg, controller, |_| {}).unwrap();
            assert_eq!(via_runtime, direct);
            assert_eq!(stats.ticks, direct.steps);
        }
    }
}
