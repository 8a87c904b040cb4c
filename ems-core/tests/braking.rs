//! Braking as DESIGN.md settles it: the rider back-pedals, the bike turns that
//! into regeneration up to the motor's limits and the rider adds the friction
//! brake for the rest; a muscular bike brakes on friction alone.

use ems_core::controller::{MotorCommand, MotorController, NoAssist, Sensors};
use ems_core::params::BikeParams;
use ems_core::plant::Plant;
use ems_core::ride::{Reference, ride_step};
use ems_core::rider::{Cyclist, RiderParams, RiderType};

/// A minimal regenerative brake: full regeneration current while the rider
/// back-pedals (negative cadence). Stands in for the EMS braking manoeuvre.
struct RegenOnBackPedal;
impl MotorController for RegenOnBackPedal {
    fn step(&mut self, s: &Sensors, _dt_s: f64) -> MotorCommand {
        MotorCommand {
            current_a: if s.cadence_rpm < 0.0 { -15.0 } else { 0.0 },
        }
    }
}

struct Stop {
    distance_m: f64,
    friction_j: f64,
    regen_j: f64,
    battery_j: f64,
    back_pedalled: bool,
}

/// From 20 km/h on flat, follow a reference that ramps down at `decel` m/s².
fn stop_from_20_kmh(decel: f64, controller: &mut dyn MotorController) -> Stop {
    let dt = 0.01;
    let mut plant = Plant::new(BikeParams::default(), 0.6).unwrap();
    let mut rider = Cyclist::new(RiderParams::for_type(RiderType::Fit)).unwrap();
    let v0 = 20.0 / 3.6;
    // Bring the bike to speed with the pedals.
    for _ in 0..3000 {
        let cruise = Reference {
            speed_mps: v0,
            ..Default::default()
        };
        ride_step(&mut rider, &mut plant, cruise, MotorCommand::default(), dt);
    }
    assert!(
        (plant.speed_mps() - v0).abs() < 0.05,
        "{}",
        plant.speed_mps()
    );
    let mut out = Stop {
        distance_m: 0.0,
        friction_j: 0.0,
        regen_j: 0.0,
        battery_j: 0.0,
        back_pedalled: false,
    };
    let mut t = 0.0;
    while plant.speed_mps() > 0.0 && t < 60.0 {
        t += dt;
        let v_ref = (v0 - decel * t).max(0.0);
        let a_ref = if v_ref > 0.0 { -decel } else { 0.0 };
        let cmd = controller.step(&plant.sensors(), dt);
        let stop = Reference {
            speed_mps: v_ref,
            accel_mps2: a_ref,
            slope_rad: 0.0,
        };
        let (r, o) = ride_step(&mut rider, &mut plant, stop, cmd, dt);
        assert_eq!(r.pedal_torque_nm, 0.0, "nobody pedals while stopping");
        out.back_pedalled |= r.back_pedalling;
        let omega = o.distance_m / dt / 0.35;
        out.distance_m += o.distance_m;
        out.friction_j -= o.friction_brake_nm * omega * dt;
        out.regen_j -= o.motor_torque_nm.min(0.0) * omega * dt;
        out.battery_j += (o.battery_power_w - 2.5) * dt;
    }
    out
}

#[test]
fn muscular_bike_brakes_on_friction_only_and_stops_where_expected() {
    let s = stop_from_20_kmh(1.0, &mut NoAssist);
    // v²/(2a) = 15.4 m; the rider's loop adds a little.
    let expected = (20.0f64 / 3.6).powi(2) / 2.0;
    assert!(
        (s.distance_m - expected).abs() < 0.1 * expected,
        "{} vs {expected}",
        s.distance_m
    );
    assert!(s.back_pedalled);
    assert_eq!(s.regen_j, 0.0);
    assert!(s.friction_j > 1000.0);
}

#[test]
fn soft_stop_is_mostly_regenerative_and_charges_the_battery() {
    let s = stop_from_20_kmh(0.6, &mut RegenOnBackPedal);
    // 15 A is 18 N·m, 51 N, 0.51 m/s² on 100 kg: a soft stop is almost all regeneration.
    assert!(
        s.regen_j > 3.0 * s.friction_j,
        "regen {} friction {}",
        s.regen_j,
        s.friction_j
    );
    assert!(
        s.battery_j < 0.0,
        "the stop put energy back: {}",
        s.battery_j
    );
    let expected = (20.0f64 / 3.6).powi(2) / (2.0 * 0.6);
    assert!(
        (s.distance_m - expected).abs() < 0.1 * expected,
        "{} vs {expected}",
        s.distance_m
    );
}

#[test]
fn hard_stop_adds_the_friction_brake_to_regeneration() {
    let s = stop_from_20_kmh(2.5, &mut RegenOnBackPedal);
    assert!(s.regen_j > 0.0);
    assert!(
        s.friction_j > s.regen_j,
        "regen {} friction {}",
        s.regen_j,
        s.friction_j
    );
    let expected = (20.0f64 / 3.6).powi(2) / (2.0 * 2.5);
    assert!(
        (s.distance_m - expected).abs() < 0.15 * expected,
        "{} vs {expected}",
        s.distance_m
    );
}
