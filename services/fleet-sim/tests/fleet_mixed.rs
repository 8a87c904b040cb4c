//! A mixed fleet (`--series-share`): parallel and series-hybrid bikes
//! through one real fleetd, each registered, ridden and locked as its type.

mod common;

use serde_json::Value;

fn fleet(args: &[&str]) -> Value {
    common::fleet_sim_json(&[&["fleet"], args, &["--json"]].concat())
}

fn n(v: &Value, path: &[&str]) -> u64 {
    let mut x = v;
    for k in path {
        x = &x[k];
    }
    x.as_u64().unwrap_or_else(|| panic!("{path:?}: {v}"))
}

fn f(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for k in path {
        x = &x[k];
    }
    x.as_f64().unwrap_or_else(|| panic!("{path:?}: {v}"))
}

/// Half the bikes are series bikes. Both types ride; fleetd completes every
/// rental, and updates a rider's profile for exactly the parallel rides (a
/// series lock report carries no ψ: a series bike ridden as a parallel one
/// would send one, and fleetd would count it). The series bikes' charge
/// stays sane, and the per-type figures add up to the fleet's.
#[test]
fn a_half_series_fleet_rides_both_types_and_fleetd_applies_every_lock_report() {
    let v = fleet(&[
        "--bikes",
        "8",
        "--days",
        "2",
        "--seed",
        "5",
        "--series-share",
        "0.5",
    ]);
    let rides = n(&v, &["rides"]);
    let (par, ser) = (&v["by_bike_type"]["parallel"], &v["by_bike_type"]["series"]);
    assert_eq!((n(par, &["bikes"]), n(ser, &["bikes"])), (4, 4), "{v}");
    assert!(n(par, &["rides"]) > 5 && n(ser, &["rides"]) > 5, "{v}");
    assert_eq!(n(par, &["rides"]) + n(ser, &["rides"]), rides, "{v}");
    assert_eq!(n(&v, &["rentals_completed"]), rides, "{v}");
    assert_eq!(n(&v, &["lock_reports_applied"]), n(par, &["rides"]), "{v}");
    for key in ["lock_reports_pending", "errors", "server_5xx"] {
        assert_eq!(n(&v, &[key]), 0, "{key}: {v}");
    }
    // The series bikes' charge: π_s sustains it, no bike near empty.
    assert_eq!(n(ser, &["bikes_ever_below_5pct"]), 0, "{v}");
    let soc_min = f(ser, &["soc_min"]);
    assert!((0.05..=1.0).contains(&soc_min), "{v}");
    let end = f(ser, &["fleet_mean_soc_end"]);
    assert!((end - 0.6).abs() < 0.1, "series mean SoC at the end {end}");
    assert_eq!(f(ser, &["fleet_mean_soc_start"]), 0.6);
    // The types make up the fleet.
    for key in [
        "bikes_below_5pct",
        "bikes_below_20pct",
        "bikes_ever_below_5pct",
        "bikes_ever_below_20pct",
    ] {
        assert_eq!(n(par, &[key]) + n(ser, &[key]), n(&v, &[key]), "{key}");
    }
    let mean = (f(par, &["fleet_mean_soc_end"]) + f(ser, &["fleet_mean_soc_end"])) / 2.0;
    assert!((mean - f(&v, &["fleet_mean_soc_end"])).abs() < 1e-12, "{v}");
    let lowest = f(par, &["soc_min"]).min(f(ser, &["soc_min"]));
    assert_eq!(lowest, f(&v, &["soc_min"]), "{v}");
}

/// Every bike a series bike: no parallel rides, so no profile updates, and
/// every rental completed all the same.
#[test]
fn an_all_series_fleet_runs_and_fleetd_completes_its_rentals() {
    let v = fleet(&[
        "--bikes",
        "6",
        "--days",
        "2",
        "--seed",
        "3",
        "--series-share",
        "1",
    ]);
    let rides = n(&v, &["rides"]);
    let (par, ser) = (&v["by_bike_type"]["parallel"], &v["by_bike_type"]["series"]);
    assert_eq!((n(par, &["bikes"]), n(par, &["rides"])), (0, 0), "{v}");
    assert!(
        par["fleet_mean_soc_end"].is_null(),
        "no bikes, no mean: {v}"
    );
    assert_eq!(n(ser, &["bikes"]), 6, "{v}");
    assert!(rides > 10, "{v}");
    assert_eq!(n(ser, &["rides"]), rides, "{v}");
    assert_eq!(n(&v, &["rentals_completed"]), rides, "{v}");
    assert_eq!(n(&v, &["lock_reports_applied"]), 0, "{v}");
    assert_eq!(n(&v, &["errors"]), 0, "{v}");
    assert_eq!(n(&v, &["bikes_ever_below_5pct"]), 0, "{v}");
    assert_eq!(v["fleet_mean_soc_end"], ser["fleet_mean_soc_end"], "{v}");
}

/// The summary a person reads says that an all-series fleet has no parallel
/// bikes, rather than printing NaN for their mean and minimum SoC.
#[test]
fn the_summary_of_an_all_series_fleet_has_no_nan() {
    let out = common::fleet_sim(&[
        "fleet",
        "--bikes",
        "3",
        "--days",
        "1",
        "--seed",
        "3",
        "--series-share",
        "1",
    ]);
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("parallel: no bikes"), "{text}");
    assert!(text.contains("series: 3 bikes"), "{text}");
    assert!(!text.contains("NaN"), "{text}");
}

/// Without series bikes the per-type split is the fleet itself: the
/// parallel figures are the fleet's and the series ones empty.
#[test]
fn a_zero_series_share_is_an_all_parallel_fleet() {
    let v = fleet(&["--bikes", "6", "--days", "1", "--seed", "4"]);
    let (par, ser) = (&v["by_bike_type"]["parallel"], &v["by_bike_type"]["series"]);
    assert_eq!(n(ser, &["bikes"]), 0, "{v}");
    assert_eq!(n(par, &["bikes"]), 6, "{v}");
    for key in [
        "rides",
        "fleet_mean_soc_start",
        "fleet_mean_soc_end",
        "soc_min",
        "bikes_below_20pct",
        "bikes_ever_below_5pct",
    ] {
        assert_eq!(par[key], v[key], "{key}: {v}");
    }
    assert_eq!(n(&v, &["lock_reports_applied"]), n(&v, &["rides"]), "{v}");
}

/// A share that is not a fraction is refused before anything runs, with a
/// message that names the flag.
#[test]
fn a_series_share_outside_zero_to_one_or_not_a_number_is_refused() {
    for bad in ["1.5", "-0.1", "NaN"] {
        let out = common::fleet_sim(&[
            "fleet",
            "--bikes",
            "2",
            "--days",
            "1",
            "--series-share",
            bad,
            "--json",
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{bad} accepted: {err}");
        assert!(out.stdout.is_empty(), "no report for {bad}");
        assert!(
            err.contains("--series-share") && err.contains("[0, 1]"),
            "{bad}: {err}"
        );
    }
}

/// The fleet's SoC plot has a line per bike type for a mixed fleet, and
/// stays the single fleet line for an all-parallel one.
#[test]
fn a_mixed_fleets_soc_plot_has_a_line_per_bike_type() {
    let plot = |share: &str| {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().to_str().unwrap();
        fleet(&[
            "--bikes",
            "4",
            "--days",
            "1",
            "--seed",
            "2",
            "--series-share",
            share,
            "--out",
            out,
        ]);
        std::fs::read_to_string(dir.path().join("fleet_soc.svg")).unwrap()
    };
    let mixed = plot("0.5");
    assert!(
        mixed.contains("parallel bikes") && mixed.contains("series bikes"),
        "{mixed}"
    );
    let parallel = plot("0");
    assert!(parallel.starts_with("<svg") && parallel.contains("<polyline"));
    assert!(!parallel.contains("series bikes"), "{parallel}");
}
