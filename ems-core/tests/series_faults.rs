//! Property tests for the series-bike per-step policies (π_b, π_2, π_s):
//! NaN, ±∞, spikes in SoC, P_m, HR, distance and the SoC reference, and bad
//! dt, never give a non-finite command or one outside the power limits, and
//! the flags name the bad input. That the steps allocate nothing is checked
//! in `no_alloc.rs`, beside the EMS's steps.

use ems_core::series::SeriesParams;
use ems_core::series::baseline::{BaselineConfig, BaselinePolicy};
use ems_core::series::causal::{CausalConfig, CausalPolicy};
use ems_core::series::hamiltonian::{HamiltonianPolicy, PhiFit, fit_phi_urban};
use ems_core::series::policy::{SeriesSensors, SplitCommand, StepFlags};
use proptest::prelude::*;

fn maybe_bad(good: impl Strategy<Value = f64>) -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => good,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => -1e7..1e7f64,
    ]
}

fn step_input() -> impl Strategy<Value = (SeriesSensors, f64)> {
    (
        maybe_bad(0.0..1.0f64),
        maybe_bad(-1500.0..1500.0f64),
        maybe_bad(50.0..200.0f64),
        maybe_bad(0.0..20_000.0f64),
        maybe_bad(0.1..0.95f64),
        prop_oneof![6 => Just(1.0), 1 => Just(0.0), 1 => Just(-1.0), 1 => Just(f64::NAN), 1 => Just(f64::INFINITY), 1 => 0.0..30.0f64],
    )
        .prop_map(|(soc, pm, hr, d, soc_ref, dt)| {
            (
                SeriesSensors {
                    soc,
                    motor_power_w: pm,
                    hr_bpm: hr,
                    distance_m: d,
                    soc_ref,
                },
                dt,
            )
        })
}

fn phi() -> PhiFit {
    fit_phi_urban(&SeriesParams::default(), 0.6)
}

fn check(p: &SeriesParams, c: &SplitCommand, f: &StepFlags, s: &SeriesSensors, dt: f64) {
    for v in [
        c.gen_power_w,
        c.battery_power_w,
        c.motor_power_w,
        c.friction_w,
        c.shortfall_w,
    ] {
        assert!(v.is_finite(), "{c:?}");
    }
    assert!(
        c.gen_power_w >= p.gen_power_min_w && c.gen_power_w <= p.gen_power_max_w,
        "{c:?}"
    );
    assert!(
        c.battery_power_w >= p.battery_power_min_w - 1e-9
            && c.battery_power_w <= p.battery_power_max_w + 1e-9,
        "{c:?}"
    );
    assert!((c.gen_power_w + c.battery_power_w - c.motor_power_w).abs() < 1e-6);
    assert_eq!(f.bad_dt, !(dt.is_finite() && dt > 0.0 && dt < 3600.0));
    if !s.soc.is_finite() {
        assert!(f.bad_soc);
    }
    if !s.motor_power_w.is_finite() {
        assert!(f.bad_motor_power);
    }
    if !s.hr_bpm.is_finite() {
        assert!(f.bad_hr);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn bad_input_never_gives_a_bad_command(inputs in proptest::collection::vec(step_input(), 1..150)) {
        let p = SeriesParams::default();
        let mut b = BaselinePolicy::new(p, BaselineConfig::new(0.75, 0.65, 10_000.0).unwrap());
        let mut h = HamiltonianPolicy::new(p, 1.5);
        let cfg = CausalConfig::new(&p, &phi(), 60.0, 1500.0, 0.75, 0.71, 0.005).unwrap();
        let mut c = CausalPolicy::new(p, cfg);
        for (s, dt) in &inputs {
            let ob = b.step(s, *dt);
            check(&p, &ob.command, &ob.flags, s, *dt);
            prop_assert!(ob.integral_w.is_finite() && ob.proportional_w.is_finite());
            let oh = h.step(s, *dt);
            check(&p, &oh.command, &oh.flags, s, *dt);
            let oc = c.step(s, *dt);
            check(&p, &oc.command, &oc.flags, s, *dt);
            prop_assert!(oc.p1_hat.is_finite() && (0.0..=cfg.p1_max).contains(&oc.p1_hat));
            prop_assert!(oc.integral.is_finite());
        }
    }
}

#[test]
fn a_bad_step_holds_the_integrators() {
    let p = SeriesParams::default();
    let cfg = CausalConfig::new(&p, &phi(), 60.0, 1500.0, 0.75, 0.71, 0.005).unwrap();
    let mut c = CausalPolicy::new(p, cfg);
    let s = SeriesSensors {
        soc: 0.70,
        motor_power_w: 100.0,
        hr_bpm: 90.0,
        distance_m: 0.0,
        soc_ref: 0.72,
    };
    let before = c.step(&s, 1.0).integral;
    for dt in [f64::NAN, 0.0, -1.0, f64::INFINITY] {
        let o = c.step(&s, dt);
        assert!(o.flags.bad_dt && o.integrator_frozen);
        assert_eq!(o.integral, c.step(&s, f64::NAN).integral);
    }
    assert!(c.step(&s, 1.0).integral > before);
    // A NaN SoC holds the last good one: the same command as with that SoC.
    let mut c2 = CausalPolicy::new(p, cfg);
    let good = c2.step(&s, 0.0).command;
    let held = c2.step(&SeriesSensors { soc: f64::NAN, ..s }, 0.0);
    assert!(held.flags.bad_soc);
    assert_eq!(held.command, good);
}
