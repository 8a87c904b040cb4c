//! The `fleet-sim ride` contract, driven through the real binary.

mod common;

use common::{fleet_sim, fleet_sim_json};
use serde_json::Value;

fn ride_json(extra: &[&str]) -> Value {
    let mut args = vec!["ride", "--rider", "fit", "--duration-s", "300", "--json"];
    args.extend_from_slice(extra);
    if !extra.contains(&"--assist") {
        args.extend_from_slice(&["--assist", "none"]);
    }
    if !extra.contains(&"--seed") {
        args.extend_from_slice(&["--seed", "7"]);
    }
    fleet_sim_json(&args)
}

#[test]
fn ride_prints_one_json_object_with_the_contract_fields() {
    let v = ride_json(&[]);
    for key in [
        "duration_s",
        "distance_m",
        "mean_speed_kmh",
        "pedal_energy_j",
        "battery_energy_j",
        "soc_start",
        "soc_end",
        "sof_index",
        "sof_index_consistent",
        "torque_variance",
        "steps",
    ] {
        assert!(v[key].is_number(), "missing {key}: {v}");
    }
    let duration = v["duration_s"].as_f64().unwrap();
    let distance = v["distance_m"].as_f64().unwrap();
    assert!(duration >= 300.0);
    assert!((v["mean_speed_kmh"].as_f64().unwrap() - distance / duration * 3.6).abs() < 1e-9);
    // The muscular bike: the battery only feeds the 2.5 W loads.
    let battery = v["battery_energy_j"].as_f64().unwrap();
    assert!(
        (battery - 2.5 * duration).abs() < 1e-3 * battery,
        "{battery}"
    );
    assert!(v["soc_end"].as_f64().unwrap() < v["soc_start"].as_f64().unwrap());
    assert_eq!(
        v["steps"].as_u64().unwrap() as f64,
        (duration * 100.0).round()
    );
}

#[test]
fn same_seed_gives_the_same_ride() {
    assert_eq!(ride_json(&[]), ride_json(&[]));
    assert_ne!(
        ride_json(&[])["distance_m"],
        ride_json(&["--seed", "8"])["distance_m"]
    );
}

#[test]
fn rate_and_soc_flags_are_honoured() {
    let v = ride_json(&["--rate-hz", "10", "--soc-start", "0.9"]);
    assert_eq!(v["soc_start"], 0.9);
    let duration = v["duration_s"].as_f64().unwrap();
    assert_eq!(
        v["steps"].as_u64().unwrap() as f64,
        (duration * 10.0).round()
    );
}

#[test]
fn bad_flags_exit_non_zero_with_a_clear_message() {
    for (args, needle) in [
        (vec!["ride", "--rider", "tourist"], "tourist"),
        (vec!["ride", "--duration-s=-5"], "--duration-s"),
        (vec!["ride", "--duration-s", "NaN"], "--duration-s"),
        (vec!["ride", "--soc-start", "1.5"], "--soc-start"),
        (vec!["ride", "--rate-hz", "0"], "--rate-hz"),
        (vec!["ride", "--assist", "turbo"], "turbo"),
        (vec!["ride", "--seed", "x"], "--seed"),
        (vec!["ride", "--no-such-flag"], "--no-such-flag"),
    ] {
        let out = fleet_sim(&args);
        assert!(!out.status.success(), "{args:?} should fail");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(out.stdout.is_empty(), "{args:?} printed to stdout");
    }
}

#[test]
fn parameter_file_errors_name_the_field() {
    let dir = std::env::temp_dir().join(format!("fleet-sim-params-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = toml_params();
    let cases = [
        (
            "missing.toml",
            good.replace("mass_kg = 100.0\n", ""),
            "mass_kg",
        ),
        (
            "negative.toml",
            good.replace("capacity_wh = 160.0", "capacity_wh = -1.0"),
            "battery.capacity_wh",
        ),
        (
            "nan.toml",
            good.replace("rolling_coeff = 0.0036", "rolling_coeff = nan"),
            "vehicle.rolling_coeff",
        ),
    ];
    for (name, text, field) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let out = fleet_sim(&[
            "ride",
            "--duration-s",
            "60",
            "--params",
            path.to_str().unwrap(),
            "--json",
        ]);
        assert!(!out.status.success());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(field), "{name}: {stderr}");
    }
    let path = dir.join("good.toml");
    std::fs::write(&path, &good).unwrap();
    let out = fleet_sim(&[
        "ride",
        "--duration-s",
        "60",
        "--params",
        path.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn toml_params() -> String {
    "[vehicle]\nmass_kg = 100.0\nwheel_radius_m = 0.35\nrolling_coeff = 0.0036\ndrag_area_m2 = 0.36\nair_density_kg_per_m3 = 1.18\nfriction_n_s_per_m = 0.1\n\n\
     [motor]\ntorque_constant_nm_per_a = 1.2\ncurrent_limit_a = 15.0\nrated_power_w = 250.0\nassist_cutoff_mps = 6.944444444444445\nwinding_resistance_ohm = 0.6\niron_loss_w_s_per_rad = 0.6\ngear_efficiency = 1.0\n\n\
     [battery]\ncapacity_wh = 160.0\nnominal_voltage_v = 36.0\nregen_taper_start_soc = 0.9\nregen_taper_end_soc = 0.95\nreserve_soc = 0.03\n\n\
     [loads]\nriding_w = 2.5\nidle_w = 0.3\n"
        .to_string()
}

#[test]
fn out_dir_gets_the_time_series_and_the_plots() {
    let dir = std::env::temp_dir().join(format!("fleet-sim-out-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let v = ride_json(&["--out", dir.to_str().unwrap()]);
    let csv = std::fs::read_to_string(dir.join("ride.csv")).unwrap();
    let mut lines = csv.lines();
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("t_s,speed_ref_kmh,speed_kmh,slope_deg")
    );
    // Decimated to 10 Hz.
    let rows = lines.count() as f64;
    assert!(
        (rows - v["duration_s"].as_f64().unwrap() * 10.0).abs() < 3.0,
        "{rows}"
    );
    for svg in ["ride.svg", "ride_energy.svg"] {
        let text = std::fs::read_to_string(dir.join(svg)).unwrap();
        assert!(
            text.starts_with("<svg") && text.contains("<polyline"),
            "{svg}"
        );
    }
}

#[test]
fn the_ems_charges_the_battery_where_a_conventional_assist_drains_it() {
    let none = ride_json(&[]);
    let ems = ride_json(&["--assist", "ems"]);
    let conventional = ride_json(&["--assist", "conventional"]);
    let soc_gain = |v: &Value| v["soc_end"].as_f64().unwrap() - v["soc_start"].as_f64().unwrap();
    assert!(soc_gain(&ems) > 0.0, "EMS: {}", soc_gain(&ems));
    assert!(
        soc_gain(&conventional) < soc_gain(&none),
        "conventional drains more than the loads"
    );
    assert_eq!(ems["assist"], "ems");
    assert!(
        ems["setpoint"]["initial_u"].is_array(),
        "the set-point is reported"
    );
    assert!(ems["ems"]["psi_j"].is_object(), "ψ_j is reported");
    // Same trip: the reference is the same, so the distances stay close.
    let (d0, d1) = (
        none["distance_m"].as_f64().unwrap(),
        ems["distance_m"].as_f64().unwrap(),
    );
    assert!((d0 - d1).abs() < 0.03 * d0, "{d0} vs {d1}");
}
