//! Benchmarks of the foundation: one plant + rider + trip step, and a whole
//! 20-minute ride at 100 Hz on the muscular bike (results in docs/BENCHMARKS.md).

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use ems_core::controller::{MotorController, NoAssist};
use ems_core::ride::{RideConfig, RideSim, simulate_ride};
use ems_core::rider::RiderType;

fn one_step(c: &mut Criterion) {
    let cfg = RideConfig::new(RiderType::Fit, 86_400.0, 1);
    let mut sim = RideSim::new(&cfg).unwrap();
    let mut ctl = NoAssist;
    let dt = sim.dt_s();
    c.bench_function("plant+rider+trip step (100 Hz)", |b| {
        b.iter(|| {
            if sim.is_finished() {
                // A day-long trip outlasts most runs; start another if not.
                sim = RideSim::new(&cfg).unwrap();
            }
            let cmd = ctl.step(&sim.sensors(), dt);
            black_box(sim.step(cmd))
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
