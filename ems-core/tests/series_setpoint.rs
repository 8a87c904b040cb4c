//! The series bike's set-point (server side) and the EMS the bike builds from
//! it: the wire form, the charge it asks of a ride, the route-based
//! reference, and a ride on a synthetic track that ends at its target.

use ems_core::series::SeriesParams;
use ems_core::series::setpoint::{
    REFERENCE_KNOTS, SERIES_SETPOINT_VERSION, SeriesSetpoint, SeriesSetpointInput,
    compute_series_setpoint,
};
use ems_core::series::sim::simulate;
use ems_core::series::system::{SeriesEms, SeriesRideSensors};
use ems_core::series::track::{TrackId, synthetic};

fn flat_input(p: &SeriesParams, soc: f64, goal_w: f64) -> SeriesSetpointInput<'static> {
    SeriesSetpointInput {
        params: *p,
        soc,
        power_goal_w: goal_w,
        duration_s: 1200.0,
        distance_m: 5000.0,
        slope_rad: &[],
        step_m: 0.0,
    }
}

#[test]
fn a_series_setpoint_survives_json_and_refuses_what_a_bike_cannot_run() {
    let p = SeriesParams::default();
    let sp = compute_series_setpoint(&flat_input(&p, 0.6, -5.0)).unwrap();
    assert_eq!(sp.version, SERIES_SETPOINT_VERSION);
    assert!(!sp.elevation_known);
    let json = serde_json::to_string(&sp).unwrap();
    let back: SeriesSetpoint = serde_json::from_str(&json).unwrap();
    assert_eq!(back, sp);
    back.validate().unwrap();

    let newer = SeriesSetpoint { version: 2, ..sp };
    assert!(newer.validate().is_err());
    let mut nan = sp;
    nan.soc_reference[7] = f64::NAN;
    assert!(nan.validate().is_err());
    let mut shifted = sp;
    shifted.soc_reference[0] = 0.01;
    assert!(shifted.validate().is_err());
    let no_time = SeriesSetpoint {
        expected_duration_s: 0.0,
        ..sp
    };
    assert!(no_time.validate().is_err());
    // An unknown member is refused, not ignored (a newer server's meaning).
    let extra = json.replacen('{', r#"{"kind":"parallel","#, 1);
    assert!(serde_json::from_str::<SeriesSetpoint>(&extra).is_err());
    // So is a set-point the bike would build nothing sane from.
    assert!(SeriesEms::from_setpoint(p, &nan, 0.6).is_err());
    assert!(SeriesEms::from_setpoint(p, &sp, f64::NAN).is_err());
    assert!(SeriesEms::from_setpoint(p, &sp, 1.2).is_err());
}

#[test]
fn bad_inputs_to_the_server_side_computation_are_refused_by_name() {
    let p = SeriesParams::default();
    let cases: [(SeriesSetpointInput<'_>, &str); 5] = [
        (flat_input(&p, f64::NAN, -5.0), "series_setpoint.soc"),
        (flat_input(&p, 0.6, 5000.0), "series_setpoint.power_goal_w"),
        (
            SeriesSetpointInput {
                duration_s: 0.0,
                ..flat_input(&p, 0.6, -5.0)
            },
            "series_setpoint.duration_s",
        ),
        (
            SeriesSetpointInput {
                slope_rad: &[0.0, 1.2, 0.0],
                step_m: 100.0,
                ..flat_input(&p, 0.6, -5.0)
            },
            "series_setpoint.slope_rad",
        ),
        (
            SeriesSetpointInput {
                slope_rad: &[0.0, 0.01],
                step_m: f64::INFINITY,
                ..flat_input(&p, 0.6, -5.0)
            },
            "series_setpoint.step_m",
        ),
    ];
    for (input, field) in cases {
        let e = compute_series_setpoint(&input).unwrap_err();
        assert!(e.to_string().starts_with(field), "{e} (want {field})");
    }
}

/// ΔSoC = −P̄_goal·T̂/(Q_b·v_oc): a charging goal asks the ride for charge,
/// a discharging one lets it use some, on a flat route as a ramp in distance.
#[test]
fn the_charge_asked_of_a_ride_follows_the_fleet_goal() {
    let p = SeriesParams::default();
    for goal_w in [-5.0, -20.0, 30.0] {
        let sp = compute_series_setpoint(&flat_input(&p, 0.6, goal_w)).unwrap();
        let want = -goal_w * 1200.0 / (p.capacity_c() * p.ocv_v(0.6));
        let got = sp.soc_change();
        assert!(
            (got - want).abs() < 0.02 * want.abs(),
            "goal {goal_w} W: ΔSoC {got} want {want}"
        );
        // Flat: between the start (whose acceleration the battery pays, so a
        // charging reference first dips) and the final stop (whose braking it
        // harvests), the reference moves one way, the goal's, at a steady
        // rate: the cruise is the same all along.
        let steps: Vec<f64> = sp.soc_reference.windows(2).map(|w| w[1] - w[0]).collect();
        let cruise = &steps[2..REFERENCE_KNOTS - 3];
        for (i, d) in cruise.iter().enumerate() {
            assert!(d * want > 0.0, "knot {}: step {d}, goal {goal_w} W", i + 2);
            assert!(
                (d - cruise[0]).abs() < 0.05 * cruise[0].abs(),
                "knot {}: {d}",
                i + 2
            );
        }
    }
    // The target stays inside the battery's bounds.
    let full = compute_series_setpoint(&SeriesSetpointInput {
        duration_s: 7200.0,
        ..flat_input(&p, 0.88, -200.0)
    })
    .unwrap();
    assert!(0.88 + full.soc_change() <= p.soc_max + 1e-9);
}

/// With the route's grades known, the reference spends charge where the
/// climb is (the paper's Section 5.3: hilly routes need it); without them it
/// is a ramp that ignores the climb.
#[test]
fn a_climb_is_paid_from_the_battery_where_it_is() {
    let p = SeriesParams::default();
    // 5 km: 2 km flat, 1 km at 5 %, 2 km flat, in 100 m cells.
    let mut slopes = vec![0.0; 50];
    for s in &mut slopes[20..30] {
        *s = 0.05f64.atan();
    }
    let input = SeriesSetpointInput {
        slope_rad: &slopes,
        step_m: 100.0,
        ..flat_input(&p, 0.7, 10.0)
    };
    let known = compute_series_setpoint(&input).unwrap();
    let flat = compute_series_setpoint(&flat_input(&p, 0.7, 10.0)).unwrap();
    assert!(known.elevation_known && !flat.elevation_known);
    // Knots are 5000/31 ≈ 161 m apart: knots 13..18 span the climb (2.1–2.9 km).
    let per_knot = |sp: &SeriesSetpoint, a: usize, b: usize| {
        (sp.soc_reference[b] - sp.soc_reference[a]) / (b - a) as f64
    };
    let climb = per_knot(&known, 13, 18);
    let before = per_knot(&known, 2, 11);
    assert!(
        climb < 3.0 * before.min(0.0) && climb < -1e-4,
        "climb {climb} per knot, flat before {before}"
    );
    let flat_climb = per_knot(&flat, 13, 18);
    assert!(
        climb < 2.0 * flat_climb,
        "{climb} vs flat plan {flat_climb}"
    );
    // The same charge over the whole ride either way (the same goal).
    assert!((known.soc_change() - flat.soc_change()).abs() < 2e-3);
}

/// The EMS a bike builds from its set-point ends a ride on a hilly synthetic
/// track (T2 of Table 2) within a point of its target, from whatever SoC it
/// is unlocked at: the reference is relative to the SoC at unlock.
#[test]
fn the_ems_built_from_a_setpoint_ends_the_ride_at_its_target() {
    let p = SeriesParams::default();
    let t = synthetic(TrackId::T2, 7);
    let distance_m = *t.distance_m().last().unwrap();
    // The goal that asks T2 for −4 points of charge from 0.75 (Table 4's 71 %).
    let goal_w = 0.04 * p.capacity_c() * p.ocv_v(0.75) / t.duration_s();
    let sp = compute_series_setpoint(&SeriesSetpointInput {
        params: p,
        soc: 0.75,
        power_goal_w: goal_w,
        duration_s: t.duration_s(),
        distance_m,
        slope_rad: &t.route_slope_rad,
        step_m: t.route_step_m,
    })
    .unwrap();
    assert!((sp.soc_change() + 0.04).abs() < 1e-3, "{}", sp.soc_change());
    for soc0 in [0.75, 0.70] {
        let mut ems = SeriesEms::from_setpoint(p, &sp, soc0).unwrap();
        let target = ems.soc_target();
        assert!((target - (soc0 - 0.04)).abs() < 1e-3);
        let r = simulate(&p, &t, soc0, &|_| f64::NAN, &mut ems);
        let end = r.final_soc();
        assert!(
            (end - target).abs() < 0.01,
            "from {soc0}: ended {end}, target {target}"
        );
        assert!(!ems.status().flags.degraded(), "{:?}", ems.status().flags);
    }
}

#[test]
fn a_lost_distance_holds_the_reference_and_a_long_ride_keeps_its_target() {
    let p = SeriesParams::default();
    let sp = compute_series_setpoint(&flat_input(&p, 0.6, -10.0)).unwrap();
    let mut ems = SeriesEms::from_setpoint(p, &sp, 0.6).unwrap();
    let at = |d: f64| SeriesRideSensors {
        soc: 0.6,
        motor_power_w: 80.0,
        hr_bpm: 90.0,
        distance_m: d,
    };
    let good = ems.step(&at(2000.0), 1.0).command;
    let lost = *ems.step(&at(f64::NAN), 1.0);
    assert!(
        lost.flags.bad_soc_ref || lost.flags.bad_distance,
        "{:?}",
        lost.flags
    );
    assert!(lost.command.gen_power_w.is_finite());
    assert!((lost.command.gen_power_w - good.gen_power_w).abs() < 50.0);
    // Beyond d̂ the reference is the target, held.
    assert_eq!(ems.soc_reference(9000.0), ems.soc_reference(50_000.0));
    assert!((ems.soc_reference(50_000.0) - ems.soc_target()).abs() < 1e-9);
    assert!((ems.soc_reference(0.0) - 0.6).abs() < 1e-12);
}
