//! One π_s step (series paper, Section 5: p̂₁ PI + the Hamiltonian
//! minimisation of π_2) on a stream of varied motor powers and SoC errors,
//! and the server-side set-point of a ride (Section 5.3's reference
//! generation and the fit of Eq. (10)), which fleetd computes per reservation.

use criterion::{Criterion, black_box, criterion_group, criterion_main};
use ems_core::series::SeriesParams;
use ems_core::series::causal::{CausalConfig, CausalPolicy, DEFAULT_OMEGA_C_RAD_PER_S};
use ems_core::series::hamiltonian::fit_phi;
use ems_core::series::policy::SeriesSensors;
use ems_core::series::setpoint::{SeriesSetpointInput, compute_series_setpoint};

fn inputs() -> Vec<SeriesSensors> {
    (0..4096)
        .map(|k| {
            let t = k as f64;
            SeriesSensors {
                soc: 0.72 + 0.01 * (t / 300.0).sin(),
                motor_power_w: 150.0 + 300.0 * (t / 37.0).sin(),
                hr_bpm: 90.0,
                distance_m: 4.0 * t,
                soc_ref: 0.72,
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let p = SeriesParams::default();
    let phi = fit_phi(&p, 0.6, (0.0, 300.0), 11, (0.0, 5.0), 11);
    let cfg = CausalConfig::new(
        &p,
        &phi,
        75.0,
        1500.0,
        0.75,
        0.71,
        DEFAULT_OMEGA_C_RAD_PER_S,
    )
    .unwrap();
    let mut pol = CausalPolicy::new(p, cfg);
    let xs = inputs();
    let mut k = 0usize;
    c.bench_function("series_causal_step", |b| {
        b.iter(|| {
            let s = &xs[k % xs.len()];
            k += 1;
            black_box(pol.step(black_box(s), black_box(1.0)))
        })
    });
}

/// A 20-minute ride of 6 km without a route (flat plan, 240 cells of 25 m),
/// and a 5 km route with its grades every 50 m (100 cells).
fn bench_setpoint(c: &mut Criterion) {
    let p = SeriesParams::default();
    let flat = SeriesSetpointInput {
        params: p,
        soc: 0.6,
        power_goal_w: -6.9,
        duration_s: 1200.0,
        distance_m: 6000.0,
        slope_rad: &[],
        step_m: 0.0,
    };
    c.bench_function("series_setpoint_flat_6km", |b| {
        b.iter(|| black_box(compute_series_setpoint(black_box(&flat))))
    });
    let slopes: Vec<f64> = (0..100).map(|i| 0.04 * (i as f64 / 8.0).sin()).collect();
    let hilly = SeriesSetpointInput {
        distance_m: 5000.0,
        slope_rad: &slopes,
        step_m: 50.0,
        ..flat
    };
    c.bench_function("series_setpoint_route_5km", |b| {
        b.iter(|| black_box(compute_series_setpoint(black_box(&hilly))))
    });
}

criterion_group!(benches, bench, bench_setpoint);
criterion_main!(benches);
