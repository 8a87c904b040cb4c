//! `fleet-sim series` from the outside: one JSON object on stdout, the paper's
//! ordering of the policies, the plots and CSV of `--out`, clear refusals.
//!
//! Runs on T4 (900 samples, flat) and T2 (1500 samples): the whole file takes
//! a few seconds in the test profile (T2 with its three default targets and
//! π_1's default 4 × 200 iterations ≈ 1 s; the `--out` and table tests use
//! `--opt-inner 20`, which only makes π_1 less converged).

mod common;

use common::{fleet_sim, fleet_sim_json};
use serde_json::Value;

const POLICY_FIELDS: [&str; 13] = [
    "phi_pct",
    "hr_peak_bpm",
    "gamma_soc_pct",
    "final_soc",
    "cost",
    "generated_energy_wh",
    "cyclist_energy_wh",
    "battery_energy_wh",
    "battery_regen_wh",
    "friction_brake_energy_wh",
    "shortfall_energy_wh",
    "motor_energy_wh",
    "soc_min_reached",
];

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

#[test]
fn t4_prints_one_json_object_with_the_contract_fields() {
    let v = fleet_sim_json(&["series", "--track", "T4", "--elevation", "both", "--json"]);
    assert_eq!(v["command"], "series");
    assert_eq!(v["track"]["id"], "T4");
    for key in [
        "length_km",
        "duration_min",
        "avg_speed_kmh",
        "max_speed_kmh",
        "max_uphill_pct",
        "max_downhill_pct",
        "altitude_variation_m",
    ] {
        let ours = num(&v["track"]["stats"], key);
        let table = num(&v["track"]["table2"], key);
        assert!(ours.is_finite() && table.is_finite(), "{key}");
    }
    // Table 2: 3.3 km in 15 min, flat.
    assert!((num(&v["track"]["stats"], "length_km") - 3.3).abs() < 0.05);
    assert!((num(&v["track"]["stats"], "duration_min") - 15.0).abs() < 0.2);
    assert_eq!(num(&v["track"]["table2"], "length_km"), 3.3);
    let np = num(&v["feasible_targets"], "soc_no_pedalling");
    let cs = num(&v["feasible_targets"], "charge_sustaining");
    assert_eq!(cs, 0.75);
    // Section 7: the battery alone depletes a few % on T4.
    assert!(np < cs - 0.02 && np > cs - 0.15, "{np}");
    // Default on T4: one target, 60 % of the no-pedalling depletion.
    let targets = v["targets"].as_array().unwrap();
    assert_eq!(targets.len(), 1);
    let target = targets[0].as_f64().unwrap();
    assert!((target - (cs - 0.6 * (cs - np))).abs() < 6e-4, "{target}");
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 1);
    let r = &results[0];
    assert_eq!(r["target"].as_f64().unwrap(), target);
    assert_eq!(r["feasible"], true);
    let pol = &r["policies"];
    for name in [
        "pi_1",
        "pi_2",
        "pi_s",
        "pi_s_flat",
        "pi_b",
        "pi_b_route",
        "pi_b_flat",
    ] {
        for key in POLICY_FIELDS {
            let x = num(&pol[name], key);
            assert!(x.is_finite(), "{name}.{key} = {x}");
        }
        // SoC(T) near the target for every policy on this flat track.
        let soc_t = num(&pol[name], "final_soc");
        assert!((soc_t - target).abs() < 0.01, "{name}: {soc_t}");
        // The energy balance: what the motor got came from the battery and the generator.
        let bal = num(&pol[name], "battery_energy_wh") + num(&pol[name], "generated_energy_wh")
            - num(&pol[name], "motor_energy_wh");
        assert!(bal.abs() < 1e-6, "{name}: {bal}");
    }
    assert_eq!(num(&pol["pi_b"], "phi_pct"), 100.0);
    assert_eq!(v["files"].as_array().unwrap().len(), 0);
    assert!(v["out"].is_null());
}

#[test]
fn t2_policies_keep_the_papers_order() {
    // The defaults: the three scenarios of Table 4 (no pedalling, midpoint, SoC(0)).
    let v = fleet_sim_json(&["series", "--track", "T2", "--elevation", "both", "--json"]);
    let np = num(&v["feasible_targets"], "soc_no_pedalling");
    let targets: Vec<f64> = v["targets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert_eq!(targets.len(), 3, "{targets:?}");
    assert!(
        targets[0] >= np && targets[0] < np + 1e-3,
        "{targets:?} {np}"
    );
    assert!(
        (targets[1] - 0.5 * (targets[0] + 0.75)).abs() < 6e-4,
        "{targets:?}"
    );
    assert_eq!(targets[2], 0.75);
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 3);
    for (r, &target) in results.iter().zip(&targets) {
        assert_eq!(r["target"].as_f64().unwrap(), target);
        let pol = &r["policies"];
        let phi = |n: &str| num(&pol[n], "phi_pct");
        let (p1, p2, ps, pb) = (phi("pi_1"), phi("pi_2"), phi("pi_s"), phi("pi_b"));
        println!("T2 {target}: Φ π_1 {p1:.1}, π_2 {p2:.1}, π_s {ps:.1}, π_b {pb:.1}");
        // Exactly 100 for the reference of Eq. (17).
        assert_eq!(pb, 100.0, "{target}");
        // Table 4: π_1 ≤ π_s ≤ π_b.
        assert!(p1 <= ps, "{target}: π_1 {p1} > π_s {ps}");
        assert!(ps <= pb, "{target}: π_s {ps} > π_b {pb}");
        // π_1 starts from π_2's best constant co-state and only improves on it.
        assert!(p1 <= p2 * 1.001, "{target}: π_1 {p1} > π_2 {p2}");
        // Measured ≈ 13–15 %: far below π_b on a hilly track (Table 4: 23 %).
        assert!(ps < 50.0, "{target}: π_s {ps}");
        // The acausal policies meet the target (terminal constraint, bisection).
        assert!(
            (num(&pol["pi_1"], "final_soc") - target).abs() < 2e-3,
            "{target}"
        );
        assert!(
            (num(&pol["pi_2"], "final_soc") - target).abs() < 1e-3,
            "{target}"
        );
        // Section 6.3, Table 6: on the same (route) reference π_s's power
        // split still costs less than π_b's (measured 5.0 / 8.8 / 12.9 against
        // 9.6 / 17.5 / 30.4).
        let pbr = phi("pi_b_route");
        assert!(
            ps < pbr,
            "{target}: π_s {ps} ≥ π_b on the route reference {pbr}"
        );
        assert_eq!(pol["pi_b_route"]["reference"], "route, elevation known");
        // And the route reference alone is much of the gain over the ramp.
        assert!(pbr < 50.0, "{target}: π_b on the route reference {pbr}");
        // Peaks: π_b's is the highest (Table 4: 238 against 174 bpm at 71 %).
        assert!(num(&pol["pi_s"], "hr_peak_bpm") < num(&pol["pi_b"], "hr_peak_bpm"));
        // Tables 5-6: the reference built with the elevation beats the flat one
        // on a hilly track (measured 13-15 % against 20-32 %).
        let pf = phi("pi_s_flat");
        assert!(ps < pf, "{target}: π_s {ps} ≥ π_s_flat {pf}");
        assert!(p1 <= pf, "{target}: π_1 {p1} > π_s_flat {pf}");
    }
}

#[test]
fn out_writes_one_svg_and_one_csv_per_target() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("plots");
    let v = fleet_sim_json(&[
        "series",
        "--track",
        "T4",
        "--targets",
        "0.72,0.74",
        "--opt-inner",
        "20",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let files: Vec<&str> = v["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    assert_eq!(
        files,
        [
            "series_T4_soc0.720.svg",
            "series_T4_soc0.720.csv",
            "series_T4_soc0.740.svg",
            "series_T4_soc0.740.csv"
        ]
    );
    // The default reference: elevation known only.
    let mut names: Vec<&str> = v["results"][0]["policies"]
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.as_str())
        .collect();
    names.sort();
    assert_eq!(names, ["pi_1", "pi_2", "pi_b", "pi_b_route", "pi_s"]);
    let samples = v["track"]["samples"].as_u64().unwrap() as usize;
    for f in &files {
        let text = std::fs::read_to_string(out.join(f)).unwrap();
        if f.ends_with(".svg") {
            assert!(text.contains("<svg"), "{f}");
            for label in [
                "speed [km/h]",
                "elevation [m]",
                "P_b",
                "heart rate",
                "SoC [%]",
            ] {
                assert!(text.contains(label), "{f} lacks {label}");
            }
            for name in ["pi_1", "pi_2", "pi_s", "pi_b"] {
                assert!(text.contains(name), "{f} lacks {name}");
            }
        } else {
            let mut lines = text.lines();
            let header: Vec<&str> = lines.next().unwrap().split(',').collect();
            for col in [
                "t_s",
                "speed_kmh",
                "elevation_m",
                "soc_ref_known",
                "soc_ref_ramp",
                "soc_pi_1",
                "hr_bpm_pi_s",
                "battery_w_pi_b",
                "gen_w_pi_2",
            ] {
                assert!(header.contains(&col), "{f} lacks {col}: {header:?}");
            }
            let rows: Vec<&str> = lines.collect();
            assert_eq!(rows.len(), samples + 1, "{f}");
            assert!(rows.iter().all(|r| r.split(',').count() == header.len()));
            // The first row starts at SoC(0) for every policy.
            let first: Vec<&str> = rows[0].split(',').collect();
            let k = header.iter().position(|c| *c == "soc_pi_b").unwrap();
            assert_eq!(first[k].parse::<f64>().unwrap(), 0.75);
        }
    }
}

#[test]
fn without_json_prints_a_short_table() {
    let out = fleet_sim(&[
        "series",
        "--track",
        "t4",
        "--targets",
        "0.73",
        "--opt-inner",
        "20",
        "--elevation",
        "flat",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    for needle in [
        "track T4",
        "feasible targets",
        "SoC°(T) = 73.0 %",
        "pi_1",
        "pi_s",
        "pi_b",
    ] {
        assert!(text.contains(needle), "{needle}: {text}");
    }
    assert!(serde_json::from_str::<Value>(&text).is_err());
}

fn refused(args: &[&str], needle: &str) {
    let mut all = vec!["series"];
    all.extend_from_slice(args);
    let out = fleet_sim(&all);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{args:?} was accepted");
    assert!(out.stdout.is_empty(), "{args:?}: stdout not empty");
    assert!(err.contains(needle), "{args:?}: stderr: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    // Refused before any computation: the track is never synthesised.
    assert!(!err.contains("synthesising"), "{args:?}: {err}");
}

#[test]
fn refuses_bad_input_before_computing() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let under_file = file.join("sub");
    let under = under_file.to_str().unwrap();
    refused(&["--track", "T5", "--json"], "unknown track `T5`");
    refused(&["--json"], "--track");
    refused(&["--track", "T4", "--targets", "1.5"], "outside 0..1");
    refused(&["--track", "T4", "--targets", "-0.1"], "outside 0..1");
    refused(&["--track", "T4", "--targets", "0.7,nan"], "outside 0..1");
    refused(
        &["--track", "T4", "--targets", "0.1"],
        "below the battery's lower SoC bound 0.2",
    );
    refused(
        &["--track", "T4", "--targets", "0.95"],
        "above the battery's upper SoC bound 0.9",
    );
    refused(&["--track", "T4", "--targets", ""], "empty entry");
    refused(&["--track", "T4", "--targets", "0.7,,0.6"], "empty entry");
    refused(
        &["--track", "T4", "--targets", "0.7,abc"],
        "`abc` is not a number",
    );
    refused(
        &["--track", "T4", "--targets", "0.7,0.7002"],
        "the same target",
    );
    refused(
        &["--track", "T4", "--soc-start", "0.95"],
        "--soc-start 0.95 is above",
    );
    refused(
        &["--track", "T4", "--soc-start", "0.1"],
        "--soc-start 0.1 is below",
    );
    refused(&["--track", "T4", "--soc-start", "inf"], "outside 0..1");
    refused(&["--track", "T4", "--soc-start", "-0.1"], "outside 0..1");
    refused(&["--track", "T4", "--out", under], "--out: cannot create");
    refused(
        &["--track", "T4", "--opt-outer", "0"],
        "--opt-outer must be 1 to 20",
    );
    refused(
        &["--track", "T4", "--opt-inner", "100000"],
        "--opt-inner must be 1 to 10000",
    );
    refused(
        &["--track", "T4", "--elevation", "hilly"],
        "invalid value 'hilly'",
    );
    assert!(!under_file.exists());
}
