//! Benchmarks of the ride planner: heuristic precomputation, the A* plan (priced
//! searches with the λ bisection), the exact direct method and the best constant
//! voltage, on the validation route at 15 km/h.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use ems_core::plan::exact::{ExactSettings, best_constant, solve_exact};
use ems_core::plan::heuristic::{BoundSettings, Heuristic};
use ems_core::plan::profile::validation_route;
use ems_core::plan::{AstarSettings, BikeModel, Control, plan_profile};

const V_MPS: f64 = 15.0 / 3.6;

fn bench(c: &mut Criterion) {
    let m = BikeModel::paper();
    let mut g = c.benchmark_group("plan");
    g.sample_size(10);
    for &d in &[1000.0, 10_000.0] {
        let route = validation_route(d + 50.0);
        g.bench_with_input(BenchmarkId::new("heuristic_build", d), &d, |b, &d| {
            b.iter(|| {
                Heuristic::new(
                    &m,
                    &route,
                    d / V_MPS,
                    d,
                    25.0,
                    &BoundSettings::default(),
                    true,
                )
            })
        });
        g.bench_with_input(BenchmarkId::new("best_constant", d), &d, |b, &d| {
            b.iter(|| best_constant(&m, &route, d / V_MPS, d))
        });
    }
    // The whole plan: λ bisection of priced A* searches, distance correction and the
    // 100 Hz re-simulation (cost against distance: 250 m, 1 km, 3 km, 10 km).
    for &d in &[250.0, 1000.0, 3000.0, 10_000.0] {
        let route = validation_route(d + 50.0);
        g.bench_with_input(BenchmarkId::new("astar", d), &d, |b, &d| {
            b.iter(|| {
                plan_profile(
                    &m,
                    &route,
                    d / V_MPS,
                    15.0,
                    &AstarSettings::default(),
                    false,
                )
            })
        });
    }
    for &d in &[250.0, 1000.0] {
        let route = validation_route(d + 50.0);
        let t = d / V_MPS;
        let (uc, _) = best_constant(&m, &route, t, d).unwrap();
        g.bench_with_input(BenchmarkId::new("exact", d), &d, |b, &d| {
            b.iter(|| {
                solve_exact(
                    &m,
                    &route,
                    t,
                    d,
                    &Control::constant(uc, t),
                    &ExactSettings::default(),
                )
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
