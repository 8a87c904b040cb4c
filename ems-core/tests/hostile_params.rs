//! Hostile parameters for the public constructors that take them: the trip
//! generator's style, the planner's profile builder, search settings and bike
//! model. Each is either refused with an error or gives a usable object; none
//! panics, hangs or allocates from an absurd length.

use ems_core::plan::{
    AstarSettings, BikeModel, Cancel, PlanError, Profile, default_settings, plan_profile,
};
use ems_core::rider::RiderType;
use ems_core::trip::{TripConfig, TripSampler};
use proptest::prelude::*;

/// A value that is sometimes garbage.
fn maybe_bad(good: impl Strategy<Value = f64>) -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => good,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
        1 => -1e6..1e6f64,
    ]
}

/// A value that is now and then garbage (ten of them in a style: most styles
/// must still be valid, or the ride below would rarely run).
fn rarely_bad(good: impl Strategy<Value = f64>) -> impl Strategy<Value = f64> {
    prop_oneof![30 => good, 1 => maybe_bad(-1e6..1e6f64)]
}

/// An ordered range, now and then garbage (unordered, non-finite, zero).
fn pair(good: core::ops::Range<f64>) -> impl Strategy<Value = (f64, f64)> {
    prop_oneof![
        12 => (good.clone(), good.clone()).prop_map(|(a, b)| (a.min(b), a.max(b))),
        1 => (maybe_bad(good.clone()), maybe_bad(good)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// Any style the sampler accepts rides: no panic in `advance` (a per-step
    /// path), finite non-negative speeds, and the trip ends.
    #[test]
    fn a_trip_style_is_refused_or_rides_safely(
        soft_start in pair(1.0..4.0),
        cruise in pair(3.0..8.0),
        sprint in rarely_bad(0.2..1.5f64),
        brake in rarely_bad(0.5..3.0f64),
        constant in pair(5.0..60.0),
        stop in pair(2.0..30.0),
        seed in 0u64..1000,
    ) {
        let mut cfg = TripConfig::new(RiderType::Fit, 300.0, seed);
        cfg.style.soft_start_mps = soft_start;
        cfg.style.cruise_mps = cruise;
        cfg.style.soft_sprint_mps2 = sprint;
        cfg.style.soft_brake_mps2 = brake;
        cfg.style.constant_s = constant;
        cfg.style.stop_s = stop;
        let Ok(mut s) = TripSampler::new(&cfg) else {
            return Ok(());
        };
        let mut finished = false;
        // 300 s requested; allow a long last manoeuvre and the final braking.
        for _ in 0..(3 * 3600 * 10) {
            let x = s.advance(0.1);
            prop_assert!(x.speed_ref_mps.is_finite() && x.speed_ref_mps >= 0.0, "{x:?}");
            prop_assert!(x.speed_ref_mps < 20.0, "{x:?}");
            if x.finished {
                finished = true;
                break;
            }
        }
        prop_assert!(finished, "a 300 s trip did not end within 3 h: {:?}", cfg.style);
    }
}

#[test]
fn a_style_with_an_infinite_range_is_refused_not_a_panic_mid_ride() {
    // Accepted before, then `advance` panicked inside `rand` at the first sprint.
    let mut cfg = TripConfig::new(RiderType::Fit, 600.0, 3);
    cfg.style.cruise_mps = (4.0, f64::INFINITY);
    let Err(e) = TripSampler::new(&cfg) else {
        panic!("refused")
    };
    assert!(e.to_string().contains("trip.style.cruise_mps"), "{e}");
    // A braking that never stops the bike: the trip never ended.
    let mut cfg = TripConfig::new(RiderType::Fit, 600.0, 3);
    cfg.style.soft_brake_mps2 = 0.0;
    let Err(e) = TripSampler::new(&cfg) else {
        panic!("refused")
    };
    assert!(e.to_string().contains("trip.style.soft_brake_mps2"), "{e}");
    // The defaults of every rider type still pass.
    for r in [RiderType::Sedentary, RiderType::Fit, RiderType::Athletic] {
        TripSampler::new(&TripConfig::new(r, 600.0, 1)).unwrap();
    }
}

#[test]
fn profile_from_fn_refuses_absurd_lengths_and_steps_before_allocating() {
    // 1e9 points were allocated (8 GB) before `Profile::new` counted them; a zero
    // step asked for usize::MAX of them (capacity overflow panic).
    for (len, step) in [
        (1e9, 1.0),
        (10.0, 0.0),
        (10.0, 1e-300),
        (f64::INFINITY, 1.0),
        (10.0, f64::NAN),
        (f64::NAN, 1.0),
        (10.0, -1.0),
        (-10.0, 1.0),
    ] {
        let r = std::panic::catch_unwind(|| Profile::from_fn(len, step, |_| 0.0));
        assert!(
            matches!(r, Ok(Err(_))),
            "from_fn({len}, {step}) must be an error"
        );
    }
    assert_eq!(Profile::from_fn(1000.0, 1.0, |_| 0.0).unwrap().len(), 1001);
    assert_eq!(
        Profile::from_fn(10.5, 1.0, |_| 0.0).unwrap().length_m(),
        10.5
    );
}

/// A field's name and how to spoil it.
type Case<T> = (&'static str, fn(&mut T));

fn flat() -> Profile {
    Profile::new(vec![0.0, 2000.0], vec![0.0, 0.0]).unwrap()
}

fn plan_with(model: &BikeModel, s: &AstarSettings) -> Result<f64, PlanError> {
    plan_profile(model, &flat(), 120.0, 15.0, s, false, Cancel::NEVER).map(|r| r.energy_wh)
}

#[test]
fn meaningless_search_settings_are_refused() {
    let m = BikeModel::paper();
    let good = default_settings(&m);
    // Each of these was accepted: a zero voltage quantum was reported as "the bike
    // cannot average 15 km/h", a NaN speed cell as a node budget exhausted, a NaN
    // coarse factor planned as if it were 1; an infinite top speed or a NaN layer
    // step made the search run for minutes (or overflow an index).
    let cases: [Case<AstarSettings>; 12] = [
        ("du_v", |s| s.du_v = 0.0),
        ("dx2_rad_s", |s| s.dx2_rad_s = f64::NAN),
        ("coarse_factor", |s| s.coarse_factor = f64::NAN),
        ("max_step_s", |s| s.max_step_s = 0.0),
        ("time_tol_s", |s| s.time_tol_s = f64::NAN),
        ("weight", |s| s.weight = f64::NAN),
        ("band_rad_s", |s| s.band_rad_s = f64::NAN),
        ("max_nodes", |s| s.max_nodes = 0),
        ("bound.chunk_m", |s| s.bound.chunk_m = f64::NAN),
        ("max_speed_rad_s", |s| s.max_speed_rad_s = f64::INFINITY),
        ("ds_m", |s| s.ds_m = f64::NAN),
        ("ds_m", |s| s.ds_m = 1e-3),
    ];
    for (field, set) in cases {
        let mut s = good;
        set(&mut s);
        match plan_with(&m, &s) {
            Err(PlanError::Settings(msg)) => assert!(msg.contains(field), "{field}: {msg}"),
            other => panic!("{field}: expected a settings error, got {other:?}"),
        }
    }
    assert!(plan_with(&m, &good).is_ok());
}

#[test]
fn a_bike_model_with_infinite_constants_is_refused() {
    // An infinite mass or voltage planned on and answered "the bike covers only
    // 0.0 m": an answer about a bike that cannot exist.
    let s = default_settings(&BikeModel::paper());
    let cases: [Case<BikeModel>; 5] = [
        ("mass_kg", |m| m.mass_kg = f64::INFINITY),
        ("inertia_kg_m2", |m| m.inertia_kg_m2 = f64::INFINITY),
        ("max_voltage_v", |m| m.max_voltage_v = f64::INFINITY),
        ("speed_const", |m| m.speed_const_v_s_per_rad = f64::INFINITY),
        ("coil_resistance", |m| m.coil_resistance_ohm = f64::INFINITY),
    ];
    for (field, set) in cases {
        let mut m = BikeModel::paper();
        set(&mut m);
        match plan_with(&m, &s) {
            Err(PlanError::Bike(msg)) => assert!(msg.contains(field), "{field}: {msg}"),
            other => panic!("{field}: expected a bike error, got {other:?}"),
        }
    }
    // The paper's bike has no current, power or cut-off limit: infinite limits stay valid.
    BikeModel::paper().validate().unwrap();
}

/// The whole segment list of a trip is built only for a trip that ends: an
/// infinite or absurd duration grew the list without end.
#[test]
fn the_segment_list_of_a_trip_without_end_is_refused() {
    let mut cfg = TripConfig::new(RiderType::Fit, 300.0, 1);
    for bad in [f64::INFINITY, 1e300, f64::NAN, 0.0] {
        cfg.duration_s = bad;
        assert!(
            ems_core::trip::generate_segments(&cfg).is_err(),
            "duration {bad}"
        );
    }
    cfg.duration_s = 300.0;
    let segs = ems_core::trip::generate_segments(&cfg).unwrap();
    let last = segs.last().unwrap();
    assert!(last.start_s + last.duration_s >= 299.0, "{last:?}");
}
