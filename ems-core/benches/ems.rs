//! One full EMS step (sensor conditioning, SoC loop, power loop, assistance,
//! profiling) on a recorded-like input stream.

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use ems_core::controller::{MotorController, Sensors};
use ems_core::ems::profile::Profile;
use ems_core::ems::{Ems, SetpointInput, compute_setpoint};

use ems_core::params::BikeParams;
use ems_core::rider::RiderType;

fn inputs() -> Vec<Sensors> {
    (0..4096)
        .map(|k| {
            let t = k as f64 * 0.01;
            let v = 0.5 + 6.0 * (t * 0.05).sin().abs();
            let phase = k % 1000;
            Sensors {
                speed_mps: v,
                cadence_rpm: if phase < 80 {
                    -30.0
                } else {
                    v / (2.0 * std::f64::consts::PI * 0.35) * 60.0 / 2.1
                },
                slope_rad: 0.05 * (t * 0.03).sin(),
                soc: 0.6,
                battery_current_a: 1.0,
                battery_power_w: 40.0 * (t * 0.2).cos(),
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let sp = compute_setpoint(&SetpointInput::new(
        Profile::default_for(RiderType::Fit),
        0.6,
    ))
    .unwrap();
    let mut ems = Ems::from_setpoint(&sp, BikeParams::default()).unwrap();
    let xs = inputs();
    let mut k = 0usize;
    c.bench_function("ems_step", |b| {
        b.iter(|| {
            let s = &xs[k & 4095];
            k += 1;
            black_box(ems.step(black_box(s), 0.01))
        })
    });
    c.bench_function("compute_setpoint", |b| {
        b.iter(|| {
            compute_setpoint(black_box(&SetpointInput::new(
                Profile::default_for(RiderType::Fit),
                0.6,
            )))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
