//! Benchmarks of the foundation: one plant + rider + trip step, and a whole
//! 20-minute ride at 100 Hz on the muscular bike (results in docs/BENCHMARKS.md).

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use ems_core::controller::{MotorController, NoAssist};
use ems_core::params::BikeParams;
use ems_core::plant::{Plant, PlantInput};
use ems_core::ride::{RideConfig, simulate_ride};
use ems_core::rider::{Cyclist, CyclistInput, RiderParams, RiderType};
use ems_core::trip::{TripConfig, TripSampler};

fn one_step(c: &mut Criterion) {
    let dt = 0.01;
    let mut trip = TripSampler::new(&TripConfig::new(RiderType::Fit, 86_400.0, 1)).unwrap();
    let mut rider = Cyclist::new(RiderParams::for_type(RiderType::Fit)).unwrap();
    let mut plant = Plant::new(BikeParams::default(), 0.6).unwrap();
    let mut ctl = NoAssist;
    c.bench_function("plant+rider+trip step (100 Hz)", |b| {
        b.iter(|| {
            let s = trip.advance(dt);
            let cmd = ctl.step(&plant.sensors(), dt);
            let r = rider.step(
                &CyclistInput {
                    speed_ref_mps: s.speed_ref_mps,
                    accel_ref_mps2: s.accel_ref_mps2,
                    slope_rad: s.slope_rad,
                    speed_mps: plant.speed_mps(),
                    motor_torque_nm: plant.last().motor_torque_nm,
                },
                &plant.vehicle,
                dt,
            );
            black_box(plant.step(
                &PlantInput {
                    pedal_torque_nm: r.pedal_torque_nm,
                    brake_demand_nm: r.brake_demand_nm,
                    motor_current_a: cmd.current_a,
                    slope_rad: s.slope_rad,
                    cadence_rpm: r.cadence_rpm,
                    riding: true,
                },
                dt,
            ))
        })
    });
}

fn whole_ride(c: &mut Criterion) {
    let mut group = c.benchmark_group("20-minute ride");
    group.sample_size(20);
    for rate in [100.0, 10.0] {
        group.bench_function(format!("{rate} Hz, muscular bike"), |b| {
            let mut seed = 0;
            b.iter(|| {
                seed += 1;
                let mut cfg = RideConfig::new(RiderType::Fit, 1200.0, seed);
                cfg.rate_hz = rate;
                black_box(simulate_ride(&cfg, &mut NoAssist, |_| {}).unwrap())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, one_step, whole_ride);
criterion_main!(benches);
