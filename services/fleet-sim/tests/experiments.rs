//! The EMS experiments' command-line contracts (issue "The charge-sustaining
//! EMS", Deliver 5): each prints exactly one JSON object with `--json`, with
//! the fields docs/VALIDATION.md quotes, on small runs of the real binary.

mod common;

use common::{fleet_sim, fleet_sim_json};
use serde_json::Value;

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

const TYPES: [&str; 3] = ["sedentary", "fit", "athletic"];

#[test]
fn rentals_reports_every_rental_overall_and_per_rider_type() {
    let v = fleet_sim_json(&[
        "rentals",
        "--rentals",
        "3",
        "--riders-per-type",
        "2",
        "--seed",
        "4",
        "--json",
    ]);
    let check_rows = |rows: &Value| {
        let rows = rows.as_array().expect("per_rental is a list");
        assert_eq!(rows.len(), 3);
        for (k, row) in rows.iter().enumerate() {
            assert_eq!(row["rental"].as_u64(), Some(k as u64 + 1), "1-based");
            let abs = num(row, "soc_error_abs");
            let mean = num(row, "soc_error_mean");
            let std = num(row, "soc_error_std");
            assert!((0.0..0.2).contains(&abs), "{row}");
            // The mean of |e| bounds the |mean of e|.
            assert!(mean.abs() <= abs + 1e-12, "{row}");
            assert!(std >= 0.0 && num(row, "u1_variance") >= 0.0, "{row}");
        }
    };
    check_rows(&v["per_rental"]);
    for t in TYPES {
        check_rows(&v["by_rider_type"][t]["per_rental"]);
    }
    assert_eq!(v["profiling"], Value::Bool(true));
    let first = num(&v, "soc_error_abs_rental_1");
    assert_eq!(num(&v, "soc_error_target"), (0.2 * first).max(0.001));
    assert!(num(&v, "u1_variance_slope_per_rental").is_finite());
    // Fewer than 9 rentals: the late window is empty and says so.
    assert!(v["soc_error_abs_rentals_9_11"].is_null());
}

#[test]
fn rentals_without_profiling_keeps_the_first_rental_and_changes_the_rest() {
    let args = |extra: &[&'static str]| {
        let mut a = vec![
            "rentals",
            "--rentals",
            "2",
            "--riders-per-type",
            "1",
            "--seed",
            "4",
            "--json",
        ];
        a.extend_from_slice(extra);
        fleet_sim_json(&a)
    };
    let with = args(&[]);
    let without = args(&["--no-profiling"]);
    assert_eq!(without["profiling"], Value::Bool(false));
    // Rental 1 starts from the same neutral profile either way.
    assert_eq!(with["per_rental"][0], without["per_rental"][0]);
    assert_ne!(with["per_rental"][1], without["per_rental"][1]);
}

#[test]
fn effort_compares_the_same_trips_on_both_bikes_with_a_ledger() {
    let v = fleet_sim_json(&["effort", "--trips", "2", "--seed", "3", "--json"]);
    assert_eq!(v["trips"].as_u64(), Some(6), "2 per rider type");
    let check = |v: &Value| {
        for key in [
            "median_torque_variance_change",
            "median_sof_index_change",
            "median_sof_index_consistent_change",
            "median_pedal_energy_change",
            "mean_soc_gain_per_trip",
        ] {
            let x = num(v, key);
            assert!(x.is_finite() && x.abs() < 10.0, "{key} = {x}");
        }
        let ledger = v["energy_ledger"].as_object().expect("a ledger");
        for m in ["start", "cruise", "braking", "downhill", "uphill"] {
            let row = &ledger[m];
            let (assisted, harvested) = (
                num(row, "assisted_wh_per_trip"),
                num(row, "harvested_wh_per_trip"),
            );
            assert!(assisted >= 0.0 && harvested >= 0.0, "{m}: {row}");
            // Net battery energy of the manoeuvre = assisted − harvested side.
            assert!(num(row, "battery_wh_per_trip").is_finite(), "{m}");
        }
    };
    check(&v);
    for t in TYPES {
        check(&v["by_rider_type"][t]);
    }
    // The EMS bike harvests at stops what the muscular bike's friction brake burns.
    assert!(
        num(&v, "friction_brake_wh_per_trip_ems") < num(&v, "friction_brake_wh_per_trip_muscular")
    );
}

#[test]
fn effort_pays_back_the_idle_load_it_is_given() {
    let run = |idle: &'static str| {
        fleet_sim_json(&[
            "effort",
            "--trips",
            "2",
            "--seed",
            "3",
            "--idle-load-w",
            idle,
            "--json",
        ])
    };
    let (none, design) = (run("0"), run("0.3"));
    assert_eq!(num(&none, "idle_load_w"), 0.0);
    assert_eq!(num(&none, "power_goal_w"), 0.0, "no idle drain, no goal");
    // DESIGN.md: 0.3 W idle at three 20-minute rides a day is a −6.9 W goal.
    assert!(
        (num(&design, "power_goal_w") + 6.9).abs() < 0.05,
        "{design}"
    );
    // The same trips charge more when the fleet asks for more.
    assert!(
        num(&design, "mean_soc_gain_per_trip") > num(&none, "mean_soc_gain_per_trip") + 0.005,
        "{none} {design}"
    );
    // The muscular side does not depend on the goal.
    assert_eq!(
        none["friction_brake_wh_per_trip_muscular"],
        design["friction_brake_wh_per_trip_muscular"]
    );
}

#[test]
fn effort_rides_its_set_points_within_the_bounds_it_is_given() {
    let run = |bounds: Option<&'static str>| {
        let mut args = vec!["effort", "--trips", "2", "--seed", "3", "--json"];
        args.extend(bounds);
        fleet_sim_json(&args)
    };
    // u1 pinned at 0: no cruise regeneration, and no cruise assistance either.
    let pinned = r#"--bounds={"lower":[0,0.5,0.2,2.2222222222222223],"upper":[0,1.5,0.6,5.555555555555555]}"#;
    let (design, no_cruise) = (run(None), run(Some(pinned)));
    assert_eq!(design["bounds"]["lower"][0], -1.0, "the comfort bounds");
    assert_eq!(no_cruise["bounds"]["upper"][0], 0.0);
    // The cruise curve scaled by u1 = 0 moves no energy; what is left is the tail
    // of the other manoeuvres' current, slew-limited into the cruise state.
    let cruise_wh = |v: &Value| num(&v["energy_ledger"]["cruise"], "motor_mech_wh_per_trip");
    assert!(
        cruise_wh(&no_cruise).abs() < 0.02 * cruise_wh(&design).abs(),
        "{design} {no_cruise}"
    );
    assert!(
        num(&no_cruise, "mean_soc_gain_per_trip") < num(&design, "mean_soc_gain_per_trip"),
        "{design} {no_cruise}"
    );
}

#[test]
fn rentals_at_another_loop_speed_ride_the_same_trips_with_other_gains() {
    let run = |speed: &'static str| {
        fleet_sim_json(&[
            "rentals",
            "--rentals",
            "1",
            "--riders-per-type",
            "1",
            "--seed",
            "4",
            "--loop-speed",
            speed,
            "--json",
        ])
    };
    let (design, fast) = (run("1"), run("4"));
    assert_eq!(num(&design, "loop_speed"), 1.0);
    assert_eq!(num(&fast, "loop_speed"), 4.0);
    assert_ne!(design["per_rental"][0], fast["per_rental"][0]);
    // u follows the ride more closely when the loops are faster.
    assert!(
        num(&fast["per_rental"][0], "u1_variance") > num(&design["per_rental"][0], "u1_variance"),
        "{design} {fast}"
    );
}

#[test]
fn days_reports_start_final_and_minimum_charge_with_and_without_poisson() {
    for extra in [None, Some("--poisson")] {
        let mut args = vec!["days", "--days", "3", "--seed", "2", "--json"];
        args.extend(extra);
        let v = fleet_sim_json(&args);
        assert_eq!(v["poisson"], Value::Bool(extra.is_some()));
        assert_eq!(num(&v, "soc_start"), 0.6);
        let (fin, min) = (num(&v, "soc_final"), num(&v, "soc_min"));
        assert!(min <= fin && min <= 0.6 && min > 0.0, "{v}");
        assert!(
            (num(&v, "soc_change_points") - 100.0 * (fin - 0.6)).abs() < 1e-9,
            "{v}"
        );
        if extra.is_none() {
            assert_eq!(v["rides"].as_u64(), Some(9), "3 rides a day");
        }
    }
}

#[test]
fn steep_rides_the_same_trip_with_and_without_a_learnt_profile() {
    let v = fleet_sim_json(&["steep", "--rentals-before", "2", "--json"]);
    assert!(num(&v, "max_slope_deg") > 3.0, "a steep trip: {v}");
    let (with, without) = (&v["with_profiling"], &v["without_profiling"]);
    for r in [with, without] {
        assert!(num(r, "soc_error_abs") >= 0.0 && num(r, "soc_tracking_rms") >= 0.0);
        assert_eq!(r["initial_u"].as_array().map(Vec::len), Some(4));
    }
    assert_ne!(
        with["profile"], without["profile"],
        "the profile was learnt"
    );
}

#[test]
fn experiments_refuse_bad_sizes_with_a_clear_message() {
    for args in [
        &["rentals", "--rentals", "0", "--riders-per-type", "1"][..],
        &["effort", "--trips", "0"][..],
        &["days", "--days", "0"][..],
        &["days", "--soc-start", "1.5"][..],
        &["days", "--rides-per-day", "NaN"][..],
        &["effort", "--duration-s=-5"][..],
        &["effort", "--idle-load-w", "NaN"][..],
        &["rentals", "--loop-speed", "0"][..],
        &["rentals", "--loop-speed", "40"][..],
        &[
            "rentals",
            r#"--bounds={"lower":[1,0.5,0.2,3],"upper":[0,1.5,0.6,5]}"#,
        ][..],
        &["rentals", "--bounds", "[1, 2]"][..],
        &["effort", "--bounds", "{}"][..],
        // Parses, but the fade ends before it starts (CurveParams::validate).
        &[
            "effort",
            r#"--curves={"start_efficiency":0.5,"start_min_current_a":4.0,"braking_share":1.0,"regen_min_speed_mps":1.5,"downhill_share":1.0,"downhill_pedalling_share":0.0,"cruise_accel_fade_mps2":[0.4,0.15],"cruise_speed_mps":[0.0,2.2,2.7,4.1,5.5,6.9],"cruise_current_a":[0.0,0.0,-0.6,-1.0,-1.3,-1.6]}"#,
        ][..],
    ] {
        let out = fleet_sim(args);
        assert!(!out.status.success(), "{args:?} was accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        let flag = args
            .iter()
            .find(|a| a.starts_with("--"))
            .unwrap()
            .split('=')
            .next()
            .unwrap();
        assert!(
            err.contains(flag),
            "{args:?}: the message does not name {flag}: {err}"
        );
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}
