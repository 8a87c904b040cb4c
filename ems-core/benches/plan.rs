//! Benchmarks of the ride planner on the validation route at 15 km/h: the whole A*
//! plan (coarse and fine price searches, distance correction, 100 Hz re-simulation)
//! against the distance (0.5 / 1 / 2 / 5 / 10 km), the priced heuristic's build, and
//! the best constant voltage. The exact direct method takes seconds to minutes per
//! ride; its times are in docs/VALIDATION.md (Table 4), not here.
//!
//! `cargo bench -p ems-core --bench plan` (10 samples each; the 10 km plan takes
//! seconds per sample).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use ems_core::plan::exact::best_constant;
use ems_core::plan::profile::validation_route;
use ems_core::plan::{BikeModel, Cancel, Search, default_settings, plan_profile};

const V_MPS: f64 = 15.0 / 3.6;

fn bench(c: &mut Criterion) {
    let m = BikeModel::paper();
    let settings = default_settings(&m);
    let mut g = c.benchmark_group("plan");
    g.sample_size(10);
    // The whole plan, as `plan()` and `fleet-sim plan` run it: how the cost grows with
    // the distance.
    for &d in &[500.0, 1000.0, 2000.0, 5000.0, 10_000.0] {
        let route = validation_route(d + 50.0);
        g.bench_with_input(BenchmarkId::new("astar", d), &d, |b, &d| {
            b.iter(|| {
                plan_profile(&m, &route, d / V_MPS, 15.0, &settings, false, Cancel::NEVER).unwrap()
            })
        });
    }
    for &d in &[1000.0, 10_000.0] {
        let route = validation_route(d + 50.0);
        let search = Search::new(&m, &route, d / V_MPS, d, settings);
        g.bench_with_input(BenchmarkId::new("priced_heuristic", d), &d, |b, _| {
            b.iter(|| search.priced_heuristic(40.0))
        });
        g.bench_with_input(BenchmarkId::new("best_constant", d), &d, |b, &d| {
            b.iter(|| best_constant(&m, &route, d / V_MPS, d, Cancel::NEVER))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
