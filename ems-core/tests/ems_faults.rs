//! Property tests: sensor faults (NaN speed, slope spikes, SoC jumps, dropped
//! samples, garbage everywhere) never produce a motor command outside the
//! driver's limits, an assisting command above the rules, or a NaN.

mod common;

use ems_core::controller::{MotorController, Sensors};
use ems_core::ems::{Ems, SetpointInput, compute_setpoint};

use ems_core::params::BikeParams;
use proptest::prelude::*;

fn ems(soc: f64) -> Ems {
    let sp = compute_setpoint(&SetpointInput::new(common::profile(), soc)).unwrap();
    Ems::from_setpoint(&sp, BikeParams::default()).unwrap()
}

/// A value that is sometimes garbage.
fn maybe_bad(good: impl Strategy<Value = f64>) -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => good,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => -1e6..1e6f64,
    ]
}

fn sensors() -> impl Strategy<Value = (Sensors, f64)> {
    (
        maybe_bad(0.0..12.0f64),
        maybe_bad(-80.0..150.0f64),
        maybe_bad(-0.2..0.2f64),
        maybe_bad(0.0..1.0f64),
        maybe_bad(-20.0..20.0f64),
        maybe_bad(-400.0..700.0f64),
        prop_oneof![6 => Just(0.01), 1 => Just(0.0), 1 => Just(0.5), 1 => 0.0..5.0f64, 1 => Just(f64::NAN), 1 => Just(-0.01)],
    )
        .prop_map(|(v, c, th, soc, i, p, dt)| {
            (
                Sensors {
                    speed_mps: v,
                    cadence_rpm: c,
                    slope_rad: th,
                    soc,
                    battery_current_a: i,
                    battery_power_w: p,
                },
                dt,
            )
        })
}

fn check(ems: &mut Ems, s: &Sensors, dt: f64) {
    let limit = BikeParams::default().motor.current_limit_a;
    let st = *ems.step_status(s, dt);
    let i = st.command.current_a;
    assert!(i.is_finite(), "NaN command for {s:?} dt {dt}");
    assert!(i.abs() <= limit, "{i} A beyond the limit");
    // Assistance only at a plausible speed below the cut-off and within 250 W.
    if i > 0.0 {
        let v = st.sensors.speed_mps;
        assert!(v < 25.0 / 3.6, "assisting at {v} m/s");
        assert!(i * 1.2 * v / 0.35 <= 250.0 + 1e-6, "assisting beyond 250 W");
        assert!(
            st.assist.classifier.pedalling,
            "assisting without pedalling"
        );
    }
    for u in st.power.u {
        assert!(u.is_finite());
    }
    assert!(st.soc.power_ref_w.is_finite());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn random_garbage_never_leaves_the_limits(seq in proptest::collection::vec(sensors(), 1..400)) {
        let mut e = ems(0.6);
        for (s, dt) in &seq {
            check(&mut e, s, *dt);
        }
        let sum = e.summary();
        prop_assert!(sum.u1_variance.is_finite());
        if let Some(p) = sum.psi_j { p.validate().unwrap(); }
    }

    #[test]
    fn faults_injected_into_a_plausible_ride_stay_safe(
        seed_speed in 1.0..9.0f64,
        nan_every in 3usize..50,
        spike_rad in -3.0..3.0f64,
        soc_jump in -0.6..0.4f64,
        drop_every in 5usize..80,
    ) {
        let mut e = ems(0.6);
        for k in 0..3000usize {
            let v = seed_speed + (k as f64 * 0.01).sin();
            let mut s = Sensors {
                speed_mps: v,
                cadence_rpm: v / (2.0 * std::f64::consts::PI * 0.35) * 60.0 / 2.1,
                slope_rad: 0.03 * (k as f64 * 0.002).sin(),
                soc: 0.6,
                battery_current_a: 1.0,
                battery_power_w: 36.0,
            };
            if k % nan_every == 0 { s.speed_mps = f64::NAN; }
            if k % 97 == 0 { s.slope_rad = spike_rad; }
            if k > 1500 { s.soc = (0.6 + soc_jump).clamp(0.0, 1.0); }
            let dt = if k % drop_every == 0 { 0.25 } else { 0.01 };
            check(&mut e, &s, dt);
        }
    }
}

#[test]
fn a_lost_speed_sensor_stops_the_motor() {
    let mut e = ems(0.6);
    let v = 1.5;
    let s = Sensors {
        speed_mps: v,
        cadence_rpm: v / (2.0 * std::f64::consts::PI * 0.35) * 60.0 / 2.1,
        slope_rad: 0.0,
        soc: 0.6,
        battery_current_a: 0.0,
        battery_power_w: 0.0,
    };
    for _ in 0..100 {
        e.step(&s, 0.01);
    }
    assert!(
        e.status().command.current_a > 0.0,
        "start assistance expected"
    );
    let bad = Sensors {
        speed_mps: f64::NAN,
        ..s
    };
    for _ in 0..100 {
        e.step(&bad, 0.01);
    }
    assert_eq!(e.status().command.current_a, 0.0);
    assert!(e.status().sensors.flags.speed_lost);
    assert!(e.status().degraded_steps >= 100);
}
